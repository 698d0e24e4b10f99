"""Simulation: MJX rollouts (dynamics), the controller, the diffusion-SDE regulariser (sde), online adaptation."""

from bcjax.sim.controller import CONTROLLERS
from bcjax.sim.dynamics import FUSE_ENV, Rollout, rollout, simulate, simulate_feedback
from bcjax.sim.sde import SDEConfig, sde_loss

__all__ = ["CONTROLLERS", "FUSE_ENV", "Rollout", "SDEConfig", "rollout", "sde_loss", "simulate", "simulate_feedback"]
