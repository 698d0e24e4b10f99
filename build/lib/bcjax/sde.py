"""The diffusion-SDE term: noisy, vectorised MJX rollouts under the policy.

The simulated Panda state X_t = (qpos, qvel) follows

    dX_t = mu(X_t, t) dt + sigma dW_t,

where the drift mu is MuJoCo's rigid-body dynamics (gravity, joint damping
and armature, and the position actuators commanded to q_cmd = pi(s), with
their gains and force limits) and the diffusion enters the joint
velocities. One Euler-Maruyama step is one ``mjx.step`` (semi-implicit Euler,
dt = the model's timestep) followed by

    qvel <- qvel + sigma * sqrt(dt) * N(0, I_7)        [sigma in rad/s/sqrt(s)].

There is no gravity compensation, so the arm settles away from its command;
the noise spreads where it settles. The loss

    L(X, pi(s)) = mean_{k, t >= (1 - tail) T} |fk(q_t^k) - s|^2     [m^2]

is the task-space error of where the simulated hand is over the last part of
the horizon, averaged over K noise samples. Gradients flow through mjx.step.

Constraints (the joint-limit rows, the model's only constraints: contacts are
off) are disabled for the rollout, because reverse-mode differentiation through
MJX's constraint solver fails when it runs more than one iteration; commands
come from the policy, which is clipped into the limits by construction, and
the stiff position servos keep the joints near their commands.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
from mujoco import mjx

from bcjax.robot import N_JOINTS, Robot, check_last_dim, fk


@dataclasses.dataclass(frozen=True)
class SDEConfig:
    """Options of the rollout and its loss.

    Attributes:
        sigma: Diffusion scale on joint velocities [rad/s/sqrt(s)].
        horizon: Number of steps T (each one model timestep, 2 ms by default).
        samples: Noise samples K per target.
        tail: Fraction of the horizon, at its end, averaged by the loss.
        start: 'command' (start at rest at q_cmd) or 'ready' (at rest at the ready pose).
    """

    sigma: float = 0.5
    horizon: int = 50
    samples: int = 4
    tail: float = 0.5
    start: str = "command"


class Rollout(NamedTuple):
    """A simulated trajectory: qpos (..., T, 7) [rad] and qvel (..., T, 7) [rad/s] after each step."""

    qpos: jax.Array
    qvel: jax.Array


def sim_model(robot: Robot) -> mjx.Model:
    """The MJX model used for rollouts: the Panda with constraints disabled."""
    opt = robot.mx.opt
    return robot.mx.replace(opt=opt.replace(disableflags=opt.disableflags | mjx.DisableBit.CONSTRAINT))


def _rollout_one(m: mjx.Model, q_cmd, q0, key, sigma: float, horizon: int) -> Rollout:
    """One rollout: q_cmd (T, 7) commands, q0 (7,) start at rest."""
    d = mjx.make_data(m)
    d = d.replace(qpos=q0, qvel=jnp.zeros_like(q0), ctrl=q_cmd[0])
    scale = sigma * jnp.sqrt(m.opt.timestep)
    keys = jax.random.split(key, horizon)

    def step(d, inp):
        u, k = inp
        d = mjx.step(m, d.replace(ctrl=u))
        d = d.replace(qvel=d.qvel + scale * jax.random.normal(k, d.qvel.shape, d.qvel.dtype))
        return d, (d.qpos, d.qvel)

    _, (qpos, qvel) = jax.lax.scan(step, d, (q_cmd, keys))
    return Rollout(qpos, qvel)


def rollout(
    robot: Robot,
    q_cmd: jax.Array,
    key: jax.Array,
    *,
    sigma: float = 0.0,
    horizon: int | None = None,
    q0: jax.Array | None = None,
) -> Rollout:
    """Simulate the Panda's position servos tracking commands, with SDE noise.

    Pure and jit-friendly (``sigma`` may be traced; ``horizon`` is static).

    Args:
        robot: From ``load_panda``.
        q_cmd: Commands [rad]: (..., 7) held for ``horizon`` steps, or a
            sequence (..., T, 7) with one command per step (then ``horizon``
            must be None or T).
        key: PRNG key; one independent noise path per batch element.
        sigma: Diffusion scale on joint velocities [rad/s/sqrt(s)]; 0 (default) gives a
            deterministic rollout.
        horizon: Steps for a held command (required for (..., 7) commands).
        q0: Start configuration (..., 7) or (7,) at rest [rad]; the first
            command if None.

    Returns:
        Rollout with qpos, qvel of shape (..., T, 7) after each step.
    """
    check_last_dim("q_cmd", q_cmd, N_JOINTS)
    q_cmd = jnp.clip(jnp.asarray(q_cmd, jnp.float32), robot.q_min, robot.q_max)
    if horizon is not None:
        q_cmd = jnp.broadcast_to(q_cmd[..., None, :], q_cmd.shape[:-1] + (horizon, N_JOINTS))
    elif q_cmd.ndim < 2:
        raise ValueError("a held command (..., 7) needs a horizon; pass horizon=T or a (..., T, 7) sequence")
    batch, t = q_cmd.shape[:-2], q_cmd.shape[-2]
    q0 = q_cmd[..., 0, :] if q0 is None else jnp.broadcast_to(jnp.asarray(q0, jnp.float32), batch + (N_JOINTS,))
    flat_cmd = q_cmd.reshape((-1, t, N_JOINTS))
    n = flat_cmd.shape[0]
    keys = jax.random.split(key, n)
    m = sim_model(robot)
    out = jax.vmap(lambda c, s, k: _rollout_one(m, c, s, k, sigma, t))(flat_cmd, q0.reshape(-1, N_JOINTS), keys)
    return Rollout(*(a.reshape(batch + (t, N_JOINTS)) for a in out))


def settle_error(robot: Robot, traj: Rollout, x_target: jax.Array, tail: float) -> jax.Array:
    """Squared task-space error [m^2] over the last ``tail`` of each rollout: (...)."""
    t = traj.qpos.shape[-2]
    t0 = min(t - 1, int(round((1.0 - tail) * t)))
    x = fk(robot, traj.qpos[..., t0:, :])
    return jnp.mean(jnp.sum((x - x_target[..., None, :]) ** 2, -1), -1)


def sde_loss(robot: Robot, q_cmd: jax.Array, x_target: jax.Array, key: jax.Array, cfg: SDEConfig = SDEConfig()) -> jax.Array:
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
    q0 = None
    if cfg.start == "ready":
        q0 = robot.q_rest
    elif cfg.start != "command":
        raise ValueError(f"start must be 'command' or 'ready', got {cfg.start!r}")
    traj = rollout(robot, cmd, key, sigma=cfg.sigma, horizon=cfg.horizon, q0=q0)
    return jnp.mean(settle_error(robot, traj, x_target[None], cfg.tail))
