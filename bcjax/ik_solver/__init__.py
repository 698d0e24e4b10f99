"""Inverse kinematics: batched damped least squares on the robot's fk (solve), its fused GPU kernel (fused)."""

from bcjax.ik_solver.solve import (MAX_REFINE, ORIENTATIONS, IKOptions, IKResult, check_refine_steps, ik, ik_jit, options,
                            refine, tool_tilt)

__all__ = ["MAX_REFINE", "ORIENTATIONS", "IKOptions", "IKResult", "check_refine_steps", "ik", "ik_jit", "options",
           "refine", "tool_tilt"]
