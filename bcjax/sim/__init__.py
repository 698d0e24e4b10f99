"""Simulation: MJX rollouts (dynamics), the controller, the diffusion-SDE regulariser (sde), online adaptation.

Names load on first use (bcjax._util.lazy): importing the package starts no JAX.
"""

from bcjax._util.lazy import attach as _attach

#: Public name -> the module that defines it.
_LAZY = {
    "CONTROLLERS": "bcjax.sim.options",
    "FUSE_ENV": "bcjax.sim.dynamics",
    "Rollout": "bcjax.sim.dynamics",
    "rollout": "bcjax.sim.dynamics",
    "simulate": "bcjax.sim.dynamics",
    "simulate_feedback": "bcjax.sim.dynamics",
    "SDEConfig": "bcjax.sim.options",
    "sde_loss": "bcjax.sim.sde",
}
__getattr__, __dir__ = _attach(__name__, _LAZY)

__all__ = ["CONTROLLERS", "FUSE_ENV", "Rollout", "SDEConfig", "rollout", "sde_loss", "simulate", "simulate_feedback"]
