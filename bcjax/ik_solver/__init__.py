"""Inverse kinematics: batched damped least squares on the robot's fk (solve), its fused GPU kernel (fused).

Names load on first use (bcjax._util.lazy): importing the package starts no JAX.
"""

from bcjax._util.lazy import attach as _attach

#: Public name -> the module that defines it.
_LAZY = {
    "IKOptions": "bcjax.ik_solver.solve",
    "IKResult": "bcjax.ik_solver.solve",
    "MAX_REFINE": "bcjax.ik_solver.solve",
    "ORIENTATIONS": "bcjax.ik_solver.solve",
    "check_refine_steps": "bcjax.ik_solver.solve",
    "ik": "bcjax.ik_solver.solve",
    "ik_jit": "bcjax.ik_solver.solve",
    "options": "bcjax.ik_solver.solve",
    "refine": "bcjax.ik_solver.solve",
    "tool_tilt": "bcjax.ik_solver.solve",
}
__getattr__, __dir__ = _attach(__name__, _LAZY)

__all__ = [
    "MAX_REFINE",
    "ORIENTATIONS",
    "IKOptions",
    "IKResult",
    "check_refine_steps",
    "ik",
    "ik_jit",
    "options",
    "refine",
    "tool_tilt",
]
