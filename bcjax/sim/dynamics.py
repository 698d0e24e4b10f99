"""Simulation of the Panda in MJX: rollouts under commands, and closed-loop execution of a path.

``rollout`` steps the MJX model (rigid-body dynamics, joint damping and
armature) under a joint controller tracking q_cmd (bcjax.sim.controller: by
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
import os
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import ArrayLike, Float
from mujoco import mjx

from bcjax._util.errors import InvalidArgumentError
from bcjax.robot.chain import N_JOINTS, Robot, check_last_dim
from bcjax.robot.kinematics import fk
from bcjax.sim import fuse
from bcjax.sim.controller import (
    check_controller,
    desired_velocity,
    impedance_model,
    impedance_torque,
    inertia_feedforward,
)
from bcjax.sim.options import FEEDBACK_GAIN, FEEDBACK_LEAD

#: Simulations are padded to a multiple of this many steps, so that paths of
#: similar length share one compiled function.
SIM_BUCKET = 1024


class Rollout(NamedTuple):
    """A simulated trajectory: qpos (..., T, 7) [rad] and qvel (..., T, 7) [rad/s] after each step."""

    qpos: jax.Array
    qvel: jax.Array


def sim_model(robot: Robot, controller: str = "impedance") -> mjx.Model:
    """The MJX model used for rollouts: the Panda with constraints disabled, set up for ``controller``.

    ``"impedance"``: torque motors plus gravity compensation (bcjax.sim.controller.impedance_model);
    ``"servo"``: the MJCF's position servos as written.
    """
    check_controller(controller)
    # Computed now where the robot is a constant, also under jit, so that the fused step
    # (bcjax.sim.fuse.scalarise) sees the model as constants and folds them at trace time.
    with jax.ensure_compile_time_eval():
        opt = robot.mx.opt
        m = robot.mx.replace(opt=opt.replace(disableflags=opt.disableflags | mjx.DisableBit.CONSTRAINT))
        return impedance_model(m) if controller == "impedance" else m


#: ``BCJAX_FUSE=1`` in the environment runs each control period as scalar arithmetic (bcjax.sim.fuse.scalarise)
#: under jax.checkpoint: several times the forward and gradient steps/s, the same trajectories up to float32
#: rounding, and longer first calls (trace and compile); `python -m bcjax.bench rollout` times both, its
#: ``impedance_fused_*`` rows (bench/cpu.md, bench/<device>.md). Opt-in for those first calls, which short
#: runs (an eval of a few paths) do not win back.
FUSE_ENV = "BCJAX_FUSE"


def fused_step() -> bool:
    """Whether rollouts run MJX's step through bcjax.sim.fuse.scalarise: with ``BCJAX_FUSE=1``.

    Read when a program is traced: set it before the process's first rollout (a compiled program, such as
    train's cached chunk, keeps the step it was traced with)."""
    value = os.environ.get(FUSE_ENV, "0")
    if value not in ("0", "1", ""):
        raise InvalidArgumentError(f"{FUSE_ENV} must be 0 or 1, got {value!r}")
    return value == "1"


class PlantState(NamedTuple):
    """The simulated arm between control periods: qpos (7,) [rad], qvel (7,) [rad/s], and the mass
    matrix (7, 7) [kg m^2] of the last mjx.step (its state before integrating; zero at the start)."""

    qpos: jax.Array
    qvel: jax.Array
    mass: jax.Array


def plant_start(q0, qd0) -> PlantState:
    """The state at q0, qd0 (7,) before any step: the mass matrix is zero, as in mjx.make_data.

    Every part is written as a function of q0 (plus ``0 * q0``), so that under jax.vmap and
    differentiation the scan's whole carry is batched and has a tangent from the start, as the
    body makes it; otherwise the scan traces its body a second time to find that out, which
    lengthens the first call of a rollout and of its gradient.
    """
    zero = 0.0 * q0
    return PlantState(q0, qd0 + zero, jnp.zeros((N_JOINTS, N_JOINTS), q0.dtype) + zero[..., None])


def plant(m: mjx.Model, controller: str, inertia_ff: bool, fused: bool):
    """One control period of the arm: ``(state, q_d, qd_d, qdd_d, noise (7,)) -> state``.

    The controller's torque (impedance: the law plus, with ``inertia_ff``, M qdd_d with the mass
    matrix of the previous step; servo: ctrl = q_d), one ``mjx.step`` from a fresh mjx.Data at
    the state (constraints are off, so the state is qpos and qvel alone), then the SDE kick
    ``noise`` [rad/s] on qvel. With ``fused`` the period goes through ``bcjax.sim.fuse.scalarise`` and is
    checkpointed: a gradient stores the state alone and recomputes the period's fused arithmetic.
    """
    d0 = mjx.make_data(m)

    def raw(qpos, qvel, ctrl):
        d = mjx.step(m, d0.replace(qpos=qpos, qvel=qvel, ctrl=ctrl))
        return d.qpos, d.qvel, mjx.full_m(m, d)

    def period(s: PlantState, q_d, qd_d, qdd_d, noise) -> PlantState:
        if controller == "impedance":
            u = impedance_torque(s.qpos, s.qvel, q_d, qd_d, m.dof_damping)
            if inertia_ff:
                u = u + inertia_feedforward(s.mass, qdd_d)
        else:
            u = q_d
        qpos, qvel, mass = raw(s.qpos, s.qvel, u)
        return PlantState(qpos, qvel + noise, mass)

    return jax.checkpoint(fuse.scalarise(period)) if fused else period


def step_noise(m: mjx.Model, key, steps: int, sigma):
    """The SDE kicks of one rollout, (steps, 7) [rad/s]: sigma sqrt(dt) N(0, I), one split of key a step."""
    keys = jax.random.split(key, steps)
    return sigma * jnp.sqrt(m.opt.timestep) * jax.vmap(lambda k: jax.random.normal(k, (N_JOINTS,)))(keys)


def _rollout_one(m: mjx.Model, q_cmd, qd_cmd, qdd_cmd, q0, qd0, key, sigma, controller: str) -> Rollout:
    """One rollout: q_cmd, qd_cmd, qdd_cmd (T, 7) desired angles, velocities, accelerations (None: no
    inertial feedforward); q0, qd0 (7,) the start."""
    period = plant(m, controller, qdd_cmd is not None, fused_step())

    def step(s, inp):
        s = period(s, *inp)
        return s, (s.qpos, s.qvel)

    noise = step_noise(m, key, q_cmd.shape[0], sigma)
    xs = (q_cmd, qd_cmd, qdd_cmd if qdd_cmd is not None else qd_cmd, noise)
    _, (qpos, qvel) = jax.lax.scan(step, plant_start(q0, qd0), xs)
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
            impedance law (bcjax.sim.controller); ``"servo"``: the MJCF's uncompensated position
            servos.
        qd_cmd: Desired joint velocities [rad/s] of the impedance law, shape of the command
            sequence; finite differences of the commands if None (zero for a held command).
            Unused by the servo.
        inertia_ff: Impedance only: add the inertial feedforward M(q) qdd_d, qdd_d the finite
            differences of qd_cmd (bcjax.sim.controller). It is zero for held commands.
        qd0: Start joint velocities (..., 7) or (7,) [rad/s]; zero (at rest) if None.

    Returns:
        Rollout with qpos, qvel of shape (..., T, 7) after each step.
    """
    if horizon is not None and (isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 1):
        raise InvalidArgumentError(f"horizon must be a positive number of steps, got {horizon!r}")
    check_last_dim("q_cmd", q_cmd, N_JOINTS)
    check_controller(controller)
    q_cmd = jnp.clip(jnp.asarray(q_cmd, jnp.float32), robot.q_min, robot.q_max)
    if horizon is not None:
        q_cmd = jnp.broadcast_to(q_cmd[..., None, :], q_cmd.shape[:-1] + (horizon, N_JOINTS))
    elif q_cmd.ndim < 2:
        raise InvalidArgumentError("a held command (..., 7) needs a horizon; pass horizon=T or a (..., T, 7) sequence")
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
        *flat, q0.reshape(-1, N_JOINTS), qd0.reshape(-1, N_JOINTS), keys
    )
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


def simulate(
    robot: Robot,
    t: np.ndarray,
    q_pred: np.ndarray,
    key: jax.Array,
    sigma: float = 0.0,
    settle: float = 0.2,
    *,
    controller: str = "impedance",
    inertia_ff: bool = True,
    start: str = "moving",
) -> tuple[np.ndarray, dict]:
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
        q_pred[0] (see ``start``); info holds the grid (t_sim, qpos_sim (N, 7) after
        each step) and the settled qpos at the end of the simulation.
    """
    check_controller(controller)
    if start not in STARTS:
        raise InvalidArgumentError(f"start must be one of {STARTS}, got {start!r}")
    dt = float(robot.mj_model.opt.timestep)
    t_sim, q_cmd = command_sequence(t, q_pred, dt, settle)
    qd0 = (q_cmd[1] - q_cmd[0]) / dt if start == "moving" else np.zeros(N_JOINTS)
    qpos = np.asarray(
        _simulate_jit(
            robot,
            jnp.asarray(q_cmd, jnp.float32),
            key,
            jnp.float32(sigma),
            jnp.asarray(q_pred[0], jnp.float32),
            jnp.asarray(qd0, jnp.float32),
            controller,
            inertia_ff,
        ),
        np.float64,
    )
    # qpos[k] is the state after step k, at time t_sim[k] + dt; the start is at q_pred[0].
    times = np.concatenate([[t_sim[0]], t_sim + dt])
    states = np.concatenate([q_pred[:1], qpos])
    q_sim = np.stack([np.interp(t, times, states[:, j]) for j in range(N_JOINTS)], axis=-1)
    return q_sim, {"t_sim": times, "qpos_sim": states, "q_settled": qpos[-1]}


# ---------------------------------------------------------------------------
# Task-space feedback through the policy

# The default gain and look-ahead (FEEDBACK_GAIN, FEEDBACK_LEAD) live with the options (bcjax.sim.options),
# importable without JAX: they are the defaults of python -m bcjax.eval's --gain and --lead.
#: Default bound on each component of the integral correction [m] (anti-windup).
FEEDBACK_MAX_CORRECTION = 0.02
#: Default iterations of the start correction (simulate_feedback).
FEEDBACK_START_ITERS = 10
#: Default bound on each component of the correction's rate [m/s].
FEEDBACK_MAX_RATE = 0.2


def path_grid(t: np.ndarray, x: np.ndarray, dt: float, settle: float) -> tuple[np.ndarray, np.ndarray]:
    """A timed path on the simulation grid: x (T, 3) at t (T,) -> (t_sim (N,), x_sim (N, 3)).

    The same grid and linear interpolation as ``command_sequence`` (the last point held for at
    least ``settle`` seconds, N a multiple of SIM_BUCKET).
    """
    return command_sequence(t, x, dt, settle)


def start_correction(robot: Robot, pi, x0: jax.Array, iters: int, max_corr) -> jax.Array:
    """The correction c (3,) [m] the loop converges to while holding the first point x0 at rest.

    At rest at sigma 0 the impedance controller holds q = pi(x0 + c) exactly, so the measured
    error is x0 - fk(pi(x0 + c)); ``iters`` integral steps of gain 1 per measurement.
    """

    def body(_, c):
        return jnp.clip(c + (x0 - fk(robot, pi(x0 + c))), -max_corr, max_corr)

    return jax.lax.fori_loop(0, iters, body, jnp.zeros_like(x0))


def _feedback_one(
    robot: Robot,
    m: mjx.Model,
    policy_fn,
    params,
    x_grid,
    xd_grid,
    qd0,
    key,
    sigma,
    gain,
    max_corr,
    max_rate,
    inertia_ff: bool,
    start_iters: int,
    lead,
):
    """The feedback loop on one path: x_grid, xd_grid (N, 3) reference and its velocity on the grid."""
    dt = m.opt.timestep
    pi = lambda x: policy_fn(params, x)  # noqa: E731
    q_nom = pi(x_grid)
    qdd_nom = desired_velocity(desired_velocity(q_nom, dt), dt)
    c0 = start_correction(robot, pi, x_grid[0], start_iters, max_corr)
    q0, qd0 = jax.jvp(pi, (x_grid[0] + c0,), (xd_grid[0],)) if qd0 is None else (pi(x_grid[0] + c0), qd0)
    period = plant(m, controller_of(m), inertia_ff, fused_step())
    noise = step_noise(m, jax.random.split(key, 1)[0], x_grid.shape[0], sigma)  # rollout's noise for this key

    def step(carry, inp):
        s, c = carry
        x_r, xd_r, qdd_d, n = inp
        x_m, xd_m = jax.jvp(lambda q: fk(robot, q), (s.qpos,), (s.qvel,))  # measured hand position, velocity
        e = x_r + lead * xd_r - (x_m + lead * xd_m)  # the hand error ``lead`` seconds ahead [m]
        c_rate = jnp.clip(gain * e, -max_rate, max_rate)
        c = jnp.clip(c + dt * c_rate, -max_corr, max_corr)
        # q_d = pi(x_r + c), qd_d its rate along the reference and the correction's own rate.
        q_d, qd_d = jax.jvp(pi, (x_r + c,), (xd_r + c_rate,))
        s = period(s, q_d, qd_d, qdd_d, n)
        return (s, c), (s.qpos, c)

    _, (qpos, corr) = jax.lax.scan(step, (plant_start(q0, qd0), c0), (x_grid, xd_grid, qdd_nom, noise))
    return q0, qpos, corr


def controller_of(m: mjx.Model) -> str:
    """'impedance' for a model made by bcjax.sim.controller.impedance_model, else 'servo'."""
    return "impedance" if m.flg_gravcomp and bool(np.all(np.asarray(m.jnt_actgravcomp))) else "servo"


def _feedback(
    robot,
    params,
    x_grid,
    key,
    sigma,
    gain,
    max_corr,
    max_rate,
    policy_fn,
    controller,
    inertia_ff,
    moving,
    start_iters,
    lead,
):
    m = sim_model(robot, controller)
    xd_grid = desired_velocity(x_grid, m.opt.timestep)
    qd0 = None if moving else jnp.zeros(N_JOINTS, x_grid.dtype)
    return _feedback_one(
        robot,
        m,
        policy_fn,
        params,
        x_grid,
        xd_grid,
        qd0,
        key,
        sigma,
        gain,
        max_corr,
        max_rate,
        inertia_ff,
        start_iters,
        lead,
    )


_feedback_jit = jax.jit(_feedback, static_argnames=("policy_fn", "controller", "inertia_ff", "moving"))


def simulate_feedback(
    robot: Robot,
    params,
    t: np.ndarray,
    x_ref: np.ndarray,
    key: jax.Array,
    sigma: float = 0.0,
    gain: float = FEEDBACK_GAIN,
    settle: float = 0.2,
    *,
    policy_fn=None,
    controller: str = "impedance",
    inertia_ff: bool = True,
    start: str = "moving",
    max_correction: float = FEEDBACK_MAX_CORRECTION,
    start_iters: int = FEEDBACK_START_ITERS,
    max_rate: float = FEEDBACK_MAX_RATE,
    lead: float = FEEDBACK_LEAD,
) -> tuple[np.ndarray, dict]:
    """Closed loop with task-space feedback: the measured hand position corrects the policy's target.

    At every simulation step k (the model timestep, 2 ms), with the reference x_r(t_k) and its
    velocity xd_r interpolated onto the grid as in ``simulate``:

        e_k = x_r + lead * xd_r - (x_k + lead * xd_k)       hand error lead seconds ahead [m]
        r_k = clip(gain * e_k, +-max_rate)                     correction rate [m/s]
        c_k = clip(c_{k-1} + dt * r_k, +-max_correction)       integral correction [m]
        q_d = pi(x_r + c_k),  qd_d = dpi/dx (xd_r + r_k)       (jax.jvp of the policy)

    with x_k = fk(q_k) and xd_k = J(q_k) qd_k the measured hand position and velocity, and
    q_d, qd_d go to the joint controller (the impedance law, with the inertial feedforward
    of the uncorrected commands pi(x_r)). The correction's own rate is fed forward, so the
    joint controller follows it without lag and the loop behaves as a first-order integrator
    of time constant 1 / gain. The arm still lags the command by tens of milliseconds, and a
    plain integrator (lead = 0) overshoots a step by about a third and rings; the velocity
    term (lead > 0) damps it, and also answers the noise, which enters as velocity kicks,
    before it has moved the hand. gain = 0 is ``simulate`` of pi(x_r) with the policy in
    the loop.

    The loop starts converged at the first point, as after holding it at rest before the
    path begins: c_0 from ``start_iters`` iterations of the measured error there
    (``start_correction``; 0 starts from c = 0), the arm at pi(x_r(t_0) + c_0).

    Args:
        robot: From ``load_panda``.
        params: Policy parameters (``bcjax.policy``'s first argument).
        t: Path timestamps (T,) [s].
        x_ref: Reference hand-origin path (T, 3) [m].
        key: PRNG key of the SDE noise (the same noise as ``simulate`` with this key).
        sigma: Noise on joint velocities [rad/s/sqrt(s)], >= 0.
        gain: Integral gain [1/s], finite and >= 0.
        settle: Extra time holding the last point [s].
        policy_fn: ``policy_fn(params, x (..., 3)) -> q (..., 7)``; bcjax.policy if None.
        controller, inertia_ff, start: As in ``simulate``.
        max_correction: Bound on each component of the correction [m], > 0.
        start_iters: Iterations of the start correction, >= 0.
        max_rate: Bound on each component of the correction's rate [m/s], > 0: a large error
            (a jump of the reference) is corrected at this speed instead of demanding joint
            accelerations the torque limits cannot give.
        lead: Look-ahead of the measured error [s], finite and >= 0 (0: the plain integrator).

    Returns:
        ``(q_sim, info)``: simulated qpos at t (T, 7) [rad]; info holds t_sim (N + 1,),
        qpos_sim (N + 1, 7) and the correction c on the grid, correction (N + 1, 3) [m].
    """
    from bcjax.model.network import policy as _policy
    from bcjax.model.network import thaw

    check_controller(controller)
    for name, v in (("sigma", sigma), ("gain", gain), ("lead", lead)):
        if not (math.isfinite(float(v)) and float(v) >= 0):
            raise InvalidArgumentError(f"{name} must be finite and >= 0, got {v!r}")
    if not (math.isfinite(float(max_correction)) and max_correction > 0):
        raise InvalidArgumentError(f"max_correction must be finite and > 0 m, got {max_correction!r}")
    if not (math.isfinite(float(max_rate)) and max_rate > 0):
        raise InvalidArgumentError(f"max_rate must be finite and > 0 m/s, got {max_rate!r}")
    if start not in STARTS:
        raise InvalidArgumentError(f"start must be one of {STARTS}, got {start!r}")
    x_ref = np.asarray(x_ref, np.float64)
    check_last_dim("x_ref", x_ref, 3)
    if int(start_iters) != start_iters or start_iters < 0:
        raise InvalidArgumentError(f"start_iters must be an integer >= 0, got {start_iters!r}")
    policy_fn = policy_fn or _policy
    dt = float(robot.mj_model.opt.timestep)
    t_sim, x_grid = path_grid(np.asarray(t, np.float64), x_ref, dt, settle)
    params = thaw(params)  # the policy's norm and limits as arguments: one compile serves every checkpoint
    q_start, qpos, corr = _feedback_jit(
        robot,
        params,
        jnp.asarray(x_grid, jnp.float32),
        key,
        jnp.float32(sigma),
        jnp.float32(gain),
        jnp.float32(max_correction),
        jnp.float32(max_rate),
        policy_fn,
        controller,
        inertia_ff,
        start == "moving",
        jnp.int32(start_iters),
        jnp.float32(lead),
    )
    q_start, qpos, corr = (np.asarray(a, np.float64) for a in (q_start, qpos, corr))
    q_start = q_start[None]
    times = np.concatenate([[t_sim[0]], t_sim + dt])
    states = np.concatenate([q_start, qpos])
    q_sim = np.stack([np.interp(t, times, states[:, j]) for j in range(N_JOINTS)], axis=-1)
    return q_sim, {
        "t_sim": times,
        "qpos_sim": states,
        "q_settled": qpos[-1],
        "correction": np.concatenate([corr[:1], corr]),
    }


def hand_error_mm(robot: Robot, q: np.ndarray, x_ref: np.ndarray) -> np.ndarray:
    """|fk(q) - x_ref| [mm] for q (T, 7) [rad] and x_ref (T, 3) [m]: (T,)."""
    x = np.asarray(_fk_jit(robot, jnp.asarray(q, jnp.float32)), np.float64)
    return np.linalg.norm(x - np.asarray(x_ref, np.float64), axis=-1) * 1e3


def sim_floor_mean_mm(
    robot: Robot,
    t: np.ndarray,
    x_ref: np.ndarray,
    q_ref: np.ndarray,
    key: jax.Array,
    sigma: float,
    settle: float = 0.2,
    **sim_kw,
) -> float:
    """The noise floor: mean closed-loop hand error [mm] of the path run with exact IK commands.

    The same path, the same noise (``key``, ``sigma``) and the same controller as the run it is
    compared with; q_ref (T, 7) [rad] from bcjax.eval.ground_truth. metrics.json's
    ``sim_floor_mean_mm``.
    """
    q_sim, _ = simulate(robot, t, q_ref, key, sigma, settle, **sim_kw)
    return float(hand_error_mm(robot, q_sim, x_ref).mean())


_fk_jit = jax.jit(fk)
