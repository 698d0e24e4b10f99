"""The diffusion-SDE term: noisy, vectorised MJX rollouts under the policy.

The simulated Panda state X_t = (qpos, qvel) follows

    dX_t = mu(X_t, t) dt + sigma dW_t,

where the drift mu is MuJoCo's rigid-body dynamics under the joint controller
(``SDEConfig.controller``: gravity-compensated impedance by default) commanded to q_cmd = pi(s), and the diffusion enters the joint velocities
(one Euler-Maruyama step per ``mjx.step``: ``bcjax.sim.rollout``). The loss

    L(X, pi(s)) = mean_{k, t >= (1 - tail) T} |fk(q_t^k) - s|^2     [m^2]

is the task-space error of where the simulated hand is over the last part of
the horizon, averaged over K noise samples. Gradients flow through mjx.step.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from bcjax.robot.chain import Robot, check_last_dim
from bcjax.robot.kinematics import fk
from bcjax.sim.dynamics import Rollout, rollout  # noqa: F401  (rollout is the SDE's simulator; re-exported)
from bcjax.sim.options import SDEConfig  # its home needs no JAX (the CLIs' flags); re-exported


def settle_error(robot: Robot, traj: Rollout, x_target: jax.Array, tail: float) -> jax.Array:
    """Squared task-space error [m^2] over the last ``tail`` of each rollout: (...)."""
    t = traj.qpos.shape[-2]
    t0 = min(t - 1, int(round((1.0 - tail) * t)))
    x = fk(robot, traj.qpos[..., t0:, :])
    return jnp.mean(jnp.sum((x - x_target[..., None, :]) ** 2, -1), -1)


def sde_loss(
    robot: Robot, q_cmd: jax.Array, x_target: jax.Array, key: jax.Array, cfg: SDEConfig = SDEConfig()
) -> jax.Array:
    """L(X_t, pi(s)): mean squared task-space error of noisy rollouts [m^2].

    Args:
        robot: From ``load_panda``.
        q_cmd: Commanded joint angles pi(s), shape (B, 7) [rad].
        x_target: The targets s, shape (B, 3) [m].
        key: PRNG key for the K noise samples per target.
        cfg: Rollout options.

    Returns:
        Scalar loss [m^2], averaged over targets, noise samples and the tail.
    """
    check_last_dim("x_target", x_target, 3)
    cmd = jnp.broadcast_to(q_cmd[None], (cfg.samples,) + q_cmd.shape)
    q0 = robot.q_rest if cfg.start == "ready" else None  # SDEConfig admits only 'command' and 'ready'
    traj = rollout(robot, cmd, key, sigma=cfg.sigma, horizon=cfg.horizon, q0=q0, controller=cfg.controller)
    return jnp.mean(settle_error(robot, traj, x_target[None], cfg.tail))
