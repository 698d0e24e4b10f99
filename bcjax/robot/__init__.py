"""The robot and its kinematics: the MJCF model, its chain, limits, forward kinematics, workspaces.

Names load on first use (bcjax._util.lazy): importing the package starts no JAX.
"""

from bcjax._util.lazy import attach as _attach

#: Public name -> the module that defines it.
_LAZY = {
    "ASSETS": "bcjax.robot.chain",
    "EE_SITE": "bcjax.robot.chain",
    "N_JOINTS": "bcjax.robot.chain",
    "PANDA_XML": "bcjax.robot.chain",
    "QD_MAX": "bcjax.robot.chain",
    "Q_READY": "bcjax.robot.chain",
    "Robot": "bcjax.robot.chain",
    "check_finite": "bcjax.robot.chain",
    "check_last_dim": "bcjax.robot.chain",
    "default_robot": "bcjax.robot.chain",
    "joint_limits": "bcjax.robot.chain",
    "load_panda": "bcjax.robot.chain",
    "sample_q": "bcjax.robot.chain",
    "PRECISION": "bcjax.robot.kinematics",
    "fk": "bcjax.robot.kinematics",
    "fk_jac": "bcjax.robot.kinematics",
    "fk_jac_pose": "bcjax.robot.kinematics",
    "fk_mjx": "bcjax.robot.kinematics",
    "fk_pose": "bcjax.robot.kinematics",
    "sincos_poly": "bcjax.robot.kinematics",
    "Workspace": "bcjax.robot.workspace",
}
__getattr__, __dir__ = _attach(__name__, _LAZY)

__all__ = [
    "ASSETS",
    "EE_SITE",
    "N_JOINTS",
    "PANDA_XML",
    "PRECISION",
    "QD_MAX",
    "Q_READY",
    "Robot",
    "Workspace",
    "check_finite",
    "check_last_dim",
    "default_robot",
    "fk",
    "fk_jac",
    "fk_jac_pose",
    "fk_mjx",
    "fk_pose",
    "joint_limits",
    "load_panda",
    "sample_q",
    "sincos_poly",
]
