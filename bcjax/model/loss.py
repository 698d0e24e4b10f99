"""The imitation term -log pi(a* | s) of behavioural cloning, in its four forms.

- ``mse``: mean squared joint error |pi(s) - a*|^2 [rad^2] (the paper's; a Gaussian NLL with a
  fixed std, up to constants);
- ``nll``: Gaussian negative log-likelihood with the network's own log-std head (per joint);
- ``task``: ``mse`` + task_weight * mean |fk(clip(pi(s))) - s|^2 [m^2]: the hand's error in the
  task space, which MSE in joint space weighs only indirectly;
- ``position``: mean |fk(clip(pi(s))) - s|^2 [m^2] alone: the hand's error, with the posture in the
  target's null space left free (the expert's joint angles are not used). Its units are those of the
  SDE term, so lambda is a plain ratio between open-loop and closed-loop squared error.

The SDE term lambda * L, added to these by bcjax.train, is bcjax.sim.sde.sde_loss; ``roughness``
regularises the postures it chooses (TrainConfig.sde_smooth).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from bcjax._util.errors import InvalidArgumentError
from bcjax.model.network import apply_net
from bcjax.robot.chain import Robot
from bcjax.robot.kinematics import fk

SMOOTH_STEP_M = 1e-3  # the target offset of ``roughness`` (TrainConfig.sde_smooth) [m]

#: The imitation terms (bcjax.train.TrainConfig.loss picks one; its default is there).
LOSSES = ("mse", "nll", "task", "position")


def imitation_loss(
    kind: str, robot: Robot, params: dict, x: jax.Array, q: jax.Array, *, task_weight: float, precision: str = "highest"
) -> jax.Array:
    """The imitation term on a batch: scalar.

    Args:
        kind: One of LOSSES.
        robot: From ``load_panda`` (used by ``task``).
        params: Policy parameters (bcjax.model); ``nll`` needs the log-std head.
        x: Targets (B, 3) [m].
        q: Expert joint angles (B, 7) [rad] (unused by ``position``).
        task_weight: Weight of the task-space term [rad^2 / m^2] (``task`` only; its default is
            bcjax.train.TrainConfig's).
        precision: Matmul precision of the network (bcjax.model.apply_net).
    """
    mean, log_std = apply_net(params, x, precision)
    if kind == "nll":
        if log_std is None:
            raise InvalidArgumentError("the nll loss needs a policy with a log-std head (init_params(..., nll=True))")
        z = (q - mean) * jnp.exp(-log_std)
        return jnp.mean(0.5 * z**2 + log_std + 0.5 * jnp.log(2 * jnp.pi))
    if kind not in LOSSES:
        raise InvalidArgumentError(f"loss must be one of {LOSSES}, got {kind!r}")
    if kind == "position":
        return task_error(robot, mean, x)
    mse = jnp.mean((mean - q) ** 2)
    if kind == "task":
        return mse + task_weight * task_error(robot, mean, x)
    return mse


def task_error(robot: Robot, q: jax.Array, x: jax.Array) -> jax.Array:
    """Mean squared hand error |fk(clip(q)) - x|^2 [m^2] of joint angles q (B, 7) for targets x (B, 3)."""
    x_hat = fk(robot, jnp.clip(q, robot.q_min, robot.q_max))
    return jnp.mean(jnp.sum((x_hat - x) ** 2, -1))


def roughness(posture, x: jax.Array, key: jax.Array, step: float = SMOOTH_STEP_M) -> jax.Array:
    """Posture continuity: mean |posture(x + d) - posture(x)|^2 / |d|^2 over random offsets |d| = step.

    A finite-difference estimate of E_u |dq/dx u|^2 for uniform unit directions u, i.e. a third of
    the squared Frobenius norm of the Jacobian dq/dx [rad^2/m^2]; a jump between redundancy
    branches within ``step`` of a target makes it large.

    Args:
        posture: Targets (B, 3) [m] -> joint angles (B, 7) [rad], e.g. a policy (and refine).
        x: Targets (B, 3) [m].
        key: PRNG key of the directions.
        step: Offset length [m].
    """
    d = jax.random.normal(key, x.shape, x.dtype)
    d = step * d / jnp.linalg.norm(d, axis=-1, keepdims=True)
    return jnp.mean(jnp.sum((posture(x + d) - posture(x)) ** 2, axis=-1)) / step**2
