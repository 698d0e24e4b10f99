"""Simulation of the Panda in MJX: rollouts under commands, and closed-loop execution of a path.

``rollout`` steps the MJX model (rigid-body dynamics, joint damping and
armature) under a joint controller tracking q_cmd (bcjax.controller: by
default the real Franka's gravity-compensated joint impedance law with
friction compensation and an inertial feedforward; ``controller="servo"``:
the MJCF's uncompensated position servos) with optional Euler-Maruyama
noise on the joint velocities after each ``mjx.step``:

    qvel <- qvel + sigma * sqrt(dt) * N(0, I_7)        [sigma in rad/s/sqrt(s)].

Constraints (the joint-limit rows, the model's only constraints: contacts are
off) are disabled, because reverse-mode differentiation through MJX's
constraint solver fails when it runs more than one iteration; commands come
from the policy, clipped into the limits by construction.

``simulate`` runs a timed path of commands closed loop: commands interpolated
onto the simulation grid, the final one held to settle, the state sampled
back at the path's timestamps. ``simulate_feedback`` closes the loop through
the policy as well: the measured hand position corrects the target the
policy is given.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import ArrayLike, Float
from mujoco import mjx

from bcjax.controller import (check_controller, desired_velocity, impedance_model, impedance_torque,
                              inertia_feedforward)
from bcjax.robot import N_JOINTS, Robot, check_last_dim

#: Simulations are padded to a multiple of this many steps, so that paths of
#: similar length share one compiled function.
SIM_BUCKET = 1024


class Rollout(NamedTuple):
    """A simulated trajectory: qpos (..., T, 7) [rad] and qvel (..., T, 7) [rad/s] after each step."""

    qpos: jax.Array
    qvel: jax.Array


def sim_model(robot: Robot, controller: str = "impedance") -> mjx.Model:
    """The MJX model used for rollouts: the Panda with constraints disabled, set up for ``controller``.

    ``"impedance"``: torque motors plus gravity compensation (bcjax.controller.impedance_model);
    ``"servo"``: the MJCF's position servos as written.
    """
    check_controller(controller)
    opt = robot.mx.opt
    m = robot.mx.replace(opt=opt.replace(disableflags=opt.disableflags | mjx.DisableBit.CONSTRAINT))
    return impedance_model(m) if controller == "impedance" else m


def _rollout_one(m: mjx.Model, q_cmd, qd_cmd, qdd_cmd, q0, qd0, key, sigma, controller: str) -> Rollout:
    """One rollout: q_cmd, qd_cmd, qdd_cmd (T, 7) desired angles, velocities, accelerations (None: no
    inertial feedforward); q0, qd0 (7,) the start."""
    d = mjx.make_data(m)
    d = d.replace(qpos=q0, qvel=qd0)
    scale = sigma * jnp.sqrt(m.opt.timestep)
    keys = jax.random.split(key, q_cmd.shape[0])

    def step(d, inp):
        q_d, qd_d, qdd_d, k = inp
        if controller == "impedance":
            u = impedance_torque(d.qpos, d.qvel, q_d, qd_d, m.dof_damping)
            if qdd_cmd is not None:
                # M(q) qdd_d with the mass matrix of the previous step's state (2 ms old; zero at
                # the first step, where make_data has none).
                u = u + inertia_feedforward(mjx.full_m(m, d), qdd_d)
        else:
            u = q_d
        d = mjx.step(m, d.replace(ctrl=u))
        d = d.replace(qvel=d.qvel + scale * jax.random.normal(k, d.qvel.shape, d.qvel.dtype))
        return d, (d.qpos, d.qvel)

    _, (qpos, qvel) = jax.lax.scan(step, d, (q_cmd, qd_cmd, qdd_cmd if qdd_cmd is not None else qd_cmd, keys))
    return Rollout(qpos, qvel)


def rollout(
    robot: Robot,
    q_cmd: Float[ArrayLike, "*batch 7"] | Float[ArrayLike, "*batch T 7"],
    key: jax.Array,
    *,
    sigma: float = 0.0,
    horizon: int | None = None,
    q0: Float[ArrayLike, "*batch 7"] | None = None,
    controller: str = "impedance",
    qd_cmd: Float[ArrayLike, "*batch T 7"] | None = None,
    inertia_ff: bool = True,
    qd0: Float[ArrayLike, "*batch 7"] | None = None,
) -> Rollout:
    """Simulate the Panda's joint controller tracking commands, with SDE noise.

    Pure and jit-friendly (``sigma`` may be traced; ``horizon`` and ``controller`` are static).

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
        controller: ``"impedance"`` (default): the real Franka's gravity-compensated joint
            impedance law (bcjax.controller); ``"servo"``: the MJCF's uncompensated position
            servos.
        qd_cmd: Desired joint velocities [rad/s] of the impedance law, shape of the command
            sequence; finite differences of the commands if None (zero for a held command).
            Unused by the servo.
        inertia_ff: Impedance only: add the inertial feedforward M(q) qdd_d, qdd_d the finite
            differences of qd_cmd (bcjax.controller). It is zero for held commands.
        qd0: Start joint velocities (..., 7) or (7,) [rad/s]; zero (at rest) if None.

    Returns:
        Rollout with qpos, qvel of shape (..., T, 7) after each step.
    """
    check_last_dim("q_cmd", q_cmd, N_JOINTS)
    check_controller(controller)
    q_cmd = jnp.clip(jnp.asarray(q_cmd, jnp.float32), robot.q_min, robot.q_max)
    if horizon is not None:
        q_cmd = jnp.broadcast_to(q_cmd[..., None, :], q_cmd.shape[:-1] + (horizon, N_JOINTS))
    elif q_cmd.ndim < 2:
        raise ValueError("a held command (..., 7) needs a horizon; pass horizon=T or a (..., T, 7) sequence")
    batch, t = q_cmd.shape[:-2], q_cmd.shape[-2]
    m = sim_model(robot, controller)
    if qd_cmd is None:
        qd_cmd = jnp.zeros_like(q_cmd) if horizon is not None else desired_velocity(q_cmd, m.opt.timestep)
    else:
        check_last_dim("qd_cmd", qd_cmd, N_JOINTS)
        qd_cmd = jnp.broadcast_to(jnp.asarray(qd_cmd, jnp.float32), q_cmd.shape)
    q0 = q_cmd[..., 0, :] if q0 is None else jnp.broadcast_to(jnp.asarray(q0, jnp.float32), batch + (N_JOINTS,))
    qd0 = jnp.zeros_like(q0) if qd0 is None else jnp.broadcast_to(jnp.asarray(qd0, jnp.float32), q0.shape)
    ff = controller == "impedance" and inertia_ff and horizon is None  # a held command has qdd_d = 0
    qdd_cmd = desired_velocity(qd_cmd, m.opt.timestep) if ff else jnp.zeros_like(q_cmd)
    flat = [a.reshape((-1, t, N_JOINTS)) for a in (q_cmd, qd_cmd, qdd_cmd)]
    keys = jax.random.split(key, flat[0].shape[0])
    out = jax.vmap(lambda c, v, a, s, sd, k: _rollout_one(m, c, v, a if ff else None, s, sd, k, sigma, controller))(
        *flat, q0.reshape(-1, N_JOINTS), qd0.reshape(-1, N_JOINTS), keys)
    return Rollout(*(a.reshape(batch + (t, N_JOINTS)) for a in out))


def command_sequence(t: np.ndarray, q: np.ndarray, dt: float, settle: float) -> tuple[np.ndarray, np.ndarray]:
    """Commands on the simulation grid: q (T, 7) at t (T,) -> (t_sim (N,), q_cmd (N, 7)).

    Linear interpolation of q at t_sim = t[0] + k dt; after t[-1] the last
    command is held for at least ``settle`` seconds (N padded up to a
    multiple of SIM_BUCKET).
    """
    n = int(math.ceil((t[-1] - t[0] + settle) / dt)) + 1
    n = -(-n // SIM_BUCKET) * SIM_BUCKET
    t_sim = t[0] + dt * np.arange(n)
    q_cmd = np.stack([np.interp(t_sim, t, q[:, j]) for j in range(q.shape[1])], axis=-1)
    return t_sim, q_cmd


def _simulate(robot, q_cmd, key, sigma, q0, qd0, controller, inertia_ff):
    return rollout(robot, q_cmd, key, sigma=sigma, q0=q0, qd0=qd0, controller=controller, inertia_ff=inertia_ff).qpos


_simulate_jit = jax.jit(_simulate, static_argnames=("controller", "inertia_ff"))
STARTS = ("moving", "rest")


def simulate(robot: Robot, t: np.ndarray, q_pred: np.ndarray, key: jax.Array, sigma: float = 0.0,
             settle: float = 0.2, *, controller: str = "impedance", inertia_ff: bool = True,
             start: str = "moving") -> tuple[np.ndarray, dict]:
    """Closed loop: the MJX Panda's joint controller tracks q_pred at the path's timing.

    Args:
        robot: From ``load_panda``.
        t: Path timestamps, shape (T,) [s].
        q_pred: Commands at t, shape (T, 7) [rad].
        key: PRNG key of the SDE noise.
        sigma: Noise on joint velocities [rad/s/sqrt(s)].
        settle: Extra time holding the last command [s].
        controller: ``"impedance"`` (default) or ``"servo"``, as in ``rollout``; the
            impedance law's desired velocities are the finite differences of the
            interpolated commands.
        inertia_ff: Impedance only: the inertial feedforward of ``rollout``.
        start: ``"moving"`` (default): at q_pred[0] with the path's initial joint velocity (the
            path joined at its own speed, as a loop run again); ``"rest"``: at rest, so the arm
            first has to catch up with a path that starts at full speed.

    Returns:
        ``(q_sim, info)``: the simulated qpos at t (T, 7) [rad], starting at
        rest at q_pred[0]; info holds the grid (t_sim, qpos_sim (N, 7) after
        each step) and the settled qpos at the end of the simulation.
    """
    check_controller(controller)
    if start not in STARTS:
        raise ValueError(f"start must be one of {STARTS}, got {start!r}")
    dt = float(robot.mj_model.opt.timestep)
    t_sim, q_cmd = command_sequence(t, q_pred, dt, settle)
    qd0 = (q_cmd[1] - q_cmd[0]) / dt if start == "moving" else np.zeros(N_JOINTS)
    qpos = np.asarray(_simulate_jit(robot, jnp.asarray(q_cmd, jnp.float32), key, jnp.float32(sigma),
                                    jnp.asarray(q_pred[0], jnp.float32), jnp.asarray(qd0, jnp.float32),
                                    controller, inertia_ff), np.float64)
    # qpos[k] is the state after step k, at time t_sim[k] + dt; the start is at rest at q_pred[0].
    times = np.concatenate([[t_sim[0]], t_sim + dt])
    states = np.concatenate([q_pred[:1], qpos])
    q_sim = np.stack([np.interp(t, times, states[:, j]) for j in range(N_JOINTS)], axis=-1)
    return q_sim, {"t_sim": times, "qpos_sim": states, "q_settled": qpos[-1]}
