"""The policy: the paper's network (network), its losses (loss), the Pallas training kernel (kernel), checkpoints.

Names load on first use (bcjax._util.lazy): importing the package starts no JAX.
"""

from bcjax._util.lazy import attach as _attach

#: Public name -> the module that defines it.
_LAZY = {
    "CheckpointError": "bcjax.model.checkpoint",
    "NewerCheckpointError": "bcjax.model.checkpoint",
    "Policy": "bcjax.model.checkpoint",
    "load_policy": "bcjax.model.checkpoint",
    "read_manifest": "bcjax.model.checkpoint",
    "Fixed": "bcjax.model.network",
    "ImitationLearningModel": "bcjax.model.network",
    "NET_PRECISIONS": "bcjax.model.network",
    "apply_net": "bcjax.model.network",
    "architecture": "bcjax.model.network",
    "fit_norm": "bcjax.model.network",
    "freeze": "bcjax.model.network",
    "identity_norm": "bcjax.model.network",
    "init_params": "bcjax.model.network",
    "policy": "bcjax.model.network",
    "thaw": "bcjax.model.network",
}
__getattr__, __dir__ = _attach(__name__, _LAZY)

__all__ = [
    "NET_PRECISIONS",
    "CheckpointError",
    "Fixed",
    "ImitationLearningModel",
    "NewerCheckpointError",
    "Policy",
    "apply_net",
    "architecture",
    "fit_norm",
    "freeze",
    "identity_norm",
    "init_params",
    "load_policy",
    "policy",
    "read_manifest",
    "thaw",
]
