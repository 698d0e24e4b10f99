"""bcjax: end-to-end differentiable behavioural cloning for the Franka Panda.

Importing bcjax turns on the fast XLA CPU path for MJX code (see
``bcjax/_xla.py``; opt out with ``BCJAX_KEEP_XLA_FLAGS=1``).
"""

from bcjax._util import xla as _xla

_xla.apply_fast_cpu_flags()

from bcjax.model.checkpoint import CheckpointError, Policy, load_policy  # noqa: E402
from bcjax.ik.solve import IKOptions, IKResult, ik, ik_jit, refine  # noqa: E402
from bcjax.model.network import ImitationLearningModel, policy  # noqa: E402
from bcjax.robot.chain import Q_READY, Robot, load_panda
from bcjax.robot.kinematics import fk, fk_jac, fk_mjx, fk_pose  # noqa: E402
from bcjax.sim.sde import SDEConfig, sde_loss  # noqa: E402
from bcjax.sim.dynamics import Rollout, rollout, simulate  # noqa: E402

def __getattr__(name):
    # bcjax.data is imported on first use, not here: `python -m bcjax.data` then runs it once
    # (an eager import made runpy warn that the module was already in sys.modules).
    if name in ("Dataset", "load_dataset"):
        import bcjax.data as data

        return getattr(data, name)
    raise AttributeError(f"module 'bcjax' has no attribute {name!r}")


__all__ = [
    "CheckpointError",
    "Dataset",
    "IKOptions",
    "IKResult",
    "ImitationLearningModel",
    "Policy",
    "Q_READY",
    "Robot",
    "Rollout",
    "SDEConfig",
    "fk",
    "fk_jac",
    "fk_mjx",
    "fk_pose",
    "ik",
    "ik_jit",
    "load_dataset",
    "load_panda",
    "load_policy",
    "policy",
    "refine",
    "rollout",
    "sde_loss",
    "simulate",
]
