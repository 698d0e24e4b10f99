"""The robot and its kinematics: the MJCF model, its chain, limits, forward kinematics, workspaces."""

from bcjax.robot.chain import (ASSETS, EE_SITE, N_JOINTS, PANDA_XML, Q_READY, QD_MAX, Robot, check_finite,
                               check_last_dim, default_robot, joint_limits, load_panda, sample_q)
from bcjax.robot.kinematics import PRECISION, fk, fk_jac, fk_jac_pose, fk_mjx, fk_pose, sincos_poly
from bcjax.robot.workspace import Workspace

__all__ = ["ASSETS", "EE_SITE", "N_JOINTS", "PANDA_XML", "PRECISION", "QD_MAX", "Q_READY", "Robot", "Workspace",
           "check_finite", "check_last_dim", "default_robot", "fk", "fk_jac", "fk_jac_pose", "fk_mjx", "fk_pose",
           "joint_limits", "load_panda", "sample_q", "sincos_poly"]
