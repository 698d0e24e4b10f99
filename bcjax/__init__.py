"""bcjax: end-to-end differentiable behavioural cloning for robot arms, in JAX on MuJoCo MJX.

The public names below are imported on first use, so ``import bcjax`` (and a command line's
``--help``) does not start JAX. Importing bcjax turns on the fast XLA CPU path for MJX code (see
``bcjax/_util/xla.py``; opt out with ``BCJAX_KEEP_XLA_FLAGS=1``) and checks that mujoco and
mujoco-mjx are one release (``bcjax/_util/versions.py``).
"""

from typing import TYPE_CHECKING

from bcjax._util import versions as _versions
from bcjax._util import xla as _xla
from bcjax._util.errors import BcjaxError
from bcjax._util.versions import __version__

_xla.apply_fast_cpu_flags()
_versions.check_mujoco_pair()

if TYPE_CHECKING:  # the real names for type checkers and IDEs (at run time: __getattr__ below)
    from bcjax._util.cache import enable_compilation_cache
    from bcjax.data.dataset import Dataset, load_dataset
    from bcjax.ik_solver.solve import IKOptions, IKResult, ik, ik_jit, refine
    from bcjax.model.checkpoint import CheckpointError, Policy, load_policy
    from bcjax.model.network import ImitationLearningModel, policy
    from bcjax.robot.chain import Q_READY, Robot, load_panda
    from bcjax.robot.kinematics import fk, fk_jac, fk_mjx, fk_pose
    from bcjax.sim.dynamics import Rollout, rollout, simulate
    from bcjax.sim.sde import SDEConfig, sde_loss

#: Where each public name lives (imported when first asked for).
_LAZY = {
    "CheckpointError": "bcjax.model.checkpoint",
    "Policy": "bcjax.model.checkpoint",
    "load_policy": "bcjax.model.checkpoint",
    "IKOptions": "bcjax.ik_solver.solve",
    "IKResult": "bcjax.ik_solver.solve",
    "ik": "bcjax.ik_solver.solve",
    "ik_jit": "bcjax.ik_solver.solve",
    "refine": "bcjax.ik_solver.solve",
    "ImitationLearningModel": "bcjax.model.network",
    "policy": "bcjax.model.network",
    "Q_READY": "bcjax.robot.chain",
    "Robot": "bcjax.robot.chain",
    "load_panda": "bcjax.robot.chain",
    "fk": "bcjax.robot.kinematics",
    "fk_jac": "bcjax.robot.kinematics",
    "fk_mjx": "bcjax.robot.kinematics",
    "fk_pose": "bcjax.robot.kinematics",
    "SDEConfig": "bcjax.sim.sde",
    "sde_loss": "bcjax.sim.sde",
    "Rollout": "bcjax.sim.dynamics",
    "rollout": "bcjax.sim.dynamics",
    "simulate": "bcjax.sim.dynamics",
    "Dataset": "bcjax.data.dataset",
    "load_dataset": "bcjax.data.dataset",
    "enable_compilation_cache": "bcjax._util.cache",
}


def __getattr__(name):
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module 'bcjax' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(mod), name)
    globals()[name] = value  # once: later lookups skip this function
    return value


def __dir__():
    return sorted(set(globals()) | set(_LAZY))


__all__ = ["BcjaxError", "__version__", *sorted(_LAZY)]
