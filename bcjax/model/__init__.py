"""The policy: the paper's network (network), its losses (loss), the Pallas training kernel (kernel), checkpoints."""

from bcjax.model.checkpoint import CheckpointError, Policy, load_policy
from bcjax.model.network import (NET_PRECISIONS, ImitationLearningModel, apply_net, architecture, fit_norm,
                                 identity_norm, init_params, policy)

__all__ = ["NET_PRECISIONS", "CheckpointError", "ImitationLearningModel", "Policy", "apply_net", "architecture",
           "fit_norm", "identity_norm", "init_params", "load_policy", "policy"]
