"""The rollout target: bcjax.sim.rollout forward and through the SDE gradient, against CPU MuJoCo."""

from __future__ import annotations

import contextlib
import os
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from bcjax._util import timing
from bcjax.bench import report
from bcjax.bench.config import Config
from bcjax.robot.chain import N_JOINTS, PANDA_XML, Q_READY, default_robot
from bcjax.robot.kinematics import fk
from bcjax.sim.controller import DAMPING, STIFFNESS, TAU_MAX
from bcjax.sim.dynamics import FUSE_ENV, rollout
from bcjax.sim.sde import SDEConfig, sde_loss

#: The rollouts start at rest this far from their command [rad] (alternating signs), so that the
#: comparison with CPU MuJoCo exercises the dynamics (a held command at rest under gravity
#: compensation does not move at all).
START_OFFSET = 0.05 * np.array([1.0, -1.0, 1.0, 1.0, -1.0, 1.0, -1.0])


#: (forward, gradient) steps/s goals at the bench's batch: the first stage's on CPU, issue 16's on GPUs (batch 65,536).
GOALS = {"cpu": (150e3, 15e3), "gpu": (80e6, 20e6)}


#: Floating-point primitives counted as one FLOP each in a step's scalar program (``step_flop``); a sqrt,
#: sine or division counts one too, so the count is a lower bound of the work.
_FLOP_PRIMS = {
    "add",
    "sub",
    "mul",
    "div",
    "neg",
    "max",
    "min",
    "abs",
    "sign",
    "sqrt",
    "rsqrt",
    "sin",
    "cos",
    "tan",
    "atan2",
    "exp",
    "log",
    "tanh",
    "logistic",
    "pow",
    "integer_pow",
    "square",
    "select_n",
}


def step_flop(robot, controller: str = "impedance", inertia_ff: bool = True) -> int:
    """FLOP of one control period (controller, mjx.step, noise) as bcjax.sim.fuse.scalarise writes it.

    The arithmetic of its scalar program after constants are folded and exact zeros and ones skipped:
    the work a step needs, whichever way it runs (MJX's step as written issues more, on padded
    matrices). Used for the rollouts' fraction of the FP32 peak.
    """
    from jax.extend import core as jcore

    from bcjax.sim.dynamics import plant, plant_start, sim_model

    m = sim_model(robot, controller)
    period = plant(m, controller, inertia_ff, fused=True)
    z = jnp.zeros(N_JOINTS, jnp.float32)
    jaxpr = jax.make_jaxpr(period)(plant_start(z, z), z, z, z, z).jaxpr

    def count(jx) -> int:
        n = 0
        for e in jx.eqns:
            subs = [v for v in e.params.values() if isinstance(v, (jcore.Jaxpr, jcore.ClosedJaxpr))]
            for sub in subs:
                n += count(sub.jaxpr if isinstance(sub, jcore.ClosedJaxpr) else sub)
            if not subs and e.primitive.name in _FLOP_PRIMS and jnp.issubdtype(e.outvars[0].aval.dtype, jnp.floating):
                n += int(np.prod(e.outvars[0].aval.shape, dtype=np.int64))
        return n

    return count(jaxpr)


def ready_commands(robot, key, batch: int) -> jax.Array:
    """Held commands near the ready pose: Q_READY + N(0, 0.1^2) rad per joint, clipped into the limits."""
    q = jnp.asarray(Q_READY, jnp.float32) + 0.1 * jax.random.normal(key, (batch, N_JOINTS))
    return jax.block_until_ready(jnp.clip(q, robot.q_min, robot.q_max))


def _mj_cpu_model(robot, controller: str):
    """The CPU MuJoCo peer of bcjax.sim.sim_model: constraints disabled, and MuJoCo's own actuators
    running the controller's law for held commands (ctrl = q_d).

    ``servo``: the MJCF's position servos as written. ``impedance``: position actuators with
    kp = K and kv = D - b (b the joint damping, which friction compensation cancels: MuJoCo then
    applies K (q_d - q) - D qd + b qd explicitly and -b qd implicitly, as bcjax's MJX realisation
    does), gravity compensation of every body routed through the actuators, and the joint torque
    (law + gravity) clamped to TAU_MAX: the law of bcjax.sim.controller for qd_d = 0.
    """
    if controller == "impedance":
        # gravcomp is set before compiling: MuJoCo sizes its gravity-compensation pass at compile time.
        spec = mujoco.MjSpec.from_file(str(PANDA_XML))
        for b in spec.bodies[1:]:
            b.gravcomp = 1.0
        for j in spec.joints:
            j.actgravcomp = True
        m = spec.compile()
        m.jnt_actfrclimited[:] = 1
        m.jnt_actfrcrange[:] = np.stack([-TAU_MAX, TAU_MAX], -1)
        m.actuator_gainprm[:] = 0.0
        m.actuator_biasprm[:] = 0.0
        m.actuator_gainprm[:, 0] = STIFFNESS
        m.actuator_biasprm[:, 1] = -STIFFNESS
        m.actuator_biasprm[:, 2] = -(DAMPING - m.dof_damping[:N_JOINTS])
        m.actuator_ctrllimited[:] = 0
        m.actuator_forcelimited[:] = 0
    else:
        import copy

        m = copy.deepcopy(robot.mj_model)
    m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    return m


def bench_rollout(cfg: Config) -> dict:
    """SDE rollouts: bcjax.sim.rollout forward, the gradient of sde_loss, and CPU MuJoCo running the same law."""
    robot = default_robot()
    cpu = report.platform() == "cpu"
    batch = report.size(cfg.batch, cpu=256, gpu=65_536)
    horizon = int(cfg.horizon)
    steps = batch * horizon
    k_cmd, k_noise = jax.random.split(jax.random.PRNGKey(cfg.seed))
    q_cmd = ready_commands(robot, k_cmd, batch)
    q_start = jnp.clip(q_cmd + jnp.asarray(START_OFFSET, jnp.float32), robot.q_min, robot.q_max)
    x_target = jax.block_until_ready(fk(robot, q_cmd))
    goals = GOALS["cpu" if cpu else "gpu"]
    res: dict[str, Any] = {
        **report.common(),
        "batch": batch,
        "horizon": horizon,
        "sigma": 0.5,
        "repeats": cfg.repeats,
        "controllers": list(cfg.controllers),
        "setting": "held commands Q_READY + N(0, 0.1^2) rad, constraints disabled (bcjax.sim.sim_model); forward: "
        "jit(bcjax.rollout(robot, q, key, sigma=0.5, horizon, controller, q0)).qpos from rest at q0 = q + "
        "0.05 rad (alternating signs); "
        "grad: jit(grad(sde_loss w.r.t. the commands)) with SDEConfig(samples=1, horizon, controller), target fk(q). "
        "Unprefixed figures: the MJCF's position servos (controller='servo'); impedance_*: the default "
        "gravity-compensated joint impedance. Peers: CPU MuJoCo (float64, no noise) running the same law with "
        "its own actuators (bench.rollout._mj_cpu_model), a Python mj_step loop and mujoco.rollout",
        "goal_steps_per_s": goals[0],
        "goal_grad_steps_per_s": goals[1],
    }
    sigma0 = {}  # the deterministic rollouts, by controller
    for ctrl in cfg.controllers:
        pre = "" if ctrl == "servo" else f"{ctrl}_"
        with report.environ(FUSE_ENV, "0"):  # MJX's step as written, whatever the caller's environment says
            figs, sigma0[ctrl] = _bcjax_rows(robot, cfg, ctrl, pre, q_cmd, q_start, x_target, k_noise, steps, ctrl)
        res.update(figs)
        peers, qpos_mj = _mujoco_peers(robot, cfg, ctrl, q_cmd, q_start, batch, horizon)
        res.update({f"{pre}{k}": v for k, v in peers.items()})
        qpos_bc = sigma0[ctrl]
        if qpos_mj is not None:
            res[f"{pre}max_abs_diff_vs_mujoco_sigma0_rad"] = float(np.max(np.abs(qpos_bc - qpos_mj)))
            res[f"{pre}speedup_vs_mujoco_rollout"] = res[f"{pre}steps_per_s"] / res[f"{pre}mujoco_rollout_steps_per_s"]
    if cfg.fused and "impedance" in cfg.controllers:
        res.update(_fused_rows(robot, cfg, q_cmd, q_start, x_target, k_noise, steps, res, sigma0["impedance"]))
    if "servo" in cfg.controllers:
        res.update(
            meets_goal_steps=res["steps_per_s"] >= goals[0], meets_goal_grad_steps=res["grad_steps_per_s"] >= goals[1]
        )
    if {"servo", "impedance"} <= set(cfg.controllers):
        res["impedance_cost_vs_servo"] = res["steps_per_s"] / res["impedance_steps_per_s"]
    return res


def _bcjax_rows(robot, cfg: Config, ctrl: str, pre: str, q_cmd, q_start, x_target, k_noise, steps: int, what: str):
    """bcjax.rollout forward and the gradient of sde_loss under ``ctrl``: the figures (keys prefixed ``pre``)
    and the deterministic rollout (batch, horizon, 7) of the same program."""
    horizon = int(cfg.horizon)
    batch = int(q_cmd.shape[0])
    report.log(f"rollout: bcjax.rollout forward ({what}), batch {batch}, horizon {horizon}")
    fwd = jax.jit(lambda q, k, s: rollout(robot, q, k, sigma=s, horizon=horizon, controller=ctrl, q0=q_start).qpos)
    sec, comp, _ = timing.time_jax(fwd, (q_cmd, k_noise, jnp.float32(0.5)), cfg.repeats)
    figs: dict[str, Any] = {f"{pre}steps_per_s": steps / sec, f"{pre}compile_s": comp}
    report.log(f"rollout: grad of bcjax.sim.sde.sde_loss ({what}), batch {batch}, horizon {horizon}")
    scfg = SDEConfig(samples=1, horizon=horizon, sigma=0.5, controller=ctrl)
    grad = jax.jit(jax.grad(lambda q, k: sde_loss(robot, q, x_target, k, scfg)))
    sec, comp, g = timing.time_jax(grad, (q_cmd, k_noise), cfg.repeats)
    figs.update(
        {
            f"{pre}grad_steps_per_s": steps / sec,
            f"{pre}grad_compile_s": comp,
            f"{pre}grad_finite": bool(np.isfinite(np.asarray(g)).all()),
        }
    )
    return figs, np.asarray(fwd(q_cmd, k_noise, jnp.float32(0.0)))


def _fused_rows(robot, cfg: Config, q_cmd, q_start, x_target, k_noise, steps: int, res: dict, unfused_sigma0) -> dict:
    """The impedance rollouts again with the fused step (BCJAX_FUSE=1), against the unfused rows ``res`` and
    the unfused deterministic rollout ``unfused_sigma0`` (batch, horizon, 7)."""
    with report.environ(FUSE_ENV, "1"):
        out, qpos = _bcjax_rows(
            robot,
            cfg,
            "impedance",
            "impedance_fused_",
            q_cmd,
            q_start,
            x_target,
            k_noise,
            steps,
            "impedance, fused step",
        )
    out["impedance_fused_max_abs_diff_vs_unfused_sigma0_rad"] = float(np.max(np.abs(qpos - unfused_sigma0)))
    for k in ("steps_per_s", "grad_steps_per_s"):
        out[f"impedance_fused_{k}_vs_unfused"] = out[f"impedance_fused_{k}"] / res[f"impedance_{k}"]
    return out


def _mujoco_peers(robot, cfg: Config, controller: str, q_cmd, q_start, batch: int, horizon: int):
    """CPU MuJoCo on the peer model of ``controller``: a Python mj_step loop and mujoco.rollout (threads).

    Returns (figures, qpos of mujoco.rollout (batch, horizon, 7) or None where it is missing).
    """
    m = _mj_cpu_model(robot, controller)
    d = mujoco.MjData(m)
    n_traj = min(cfg.mj_step_traj, batch)
    cmd, start = np.asarray(q_cmd, np.float64), np.asarray(q_start, np.float64)
    steps = batch * horizon
    report.log(f"rollout: Python mujoco.mj_step loop ({controller}), {n_traj} trajectories x {horizon} steps")

    def mj_loop():
        for i in range(n_traj):
            mujoco.mj_resetData(m, d)
            d.qpos[:N_JOINTS] = start[i]
            d.ctrl[:] = cmd[i]
            for _ in range(horizon):
                mujoco.mj_step(m, d)

    mj_loop()
    sec = timing.median_time(mj_loop, min(cfg.repeats, 3))
    out: dict[str, Any] = {
        "mujoco_version": mujoco.__version__,
        "mujoco_cpu_traj": n_traj,
        "mujoco_cpu_steps_per_s": n_traj * horizon / sec,
    }
    try:
        from mujoco import rollout as mj_rollout
    except ImportError as e:
        out.update(mujoco_rollout_steps_per_s=None, mujoco_rollout_reason=f"{type(e).__name__}: {e}")
        return out, None
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    init = np.empty((batch, mujoco.mj_stateSize(m, spec)))
    for i in range(batch):
        mujoco.mj_resetData(m, d)
        d.qpos[:N_JOINTS] = start[i]
        mujoco.mj_getState(m, d, init[i], spec)
    ctrl = np.ascontiguousarray(np.broadcast_to(cmd[:, None, :], (batch, horizon, m.nu)))
    by_threads = {}
    state = None
    for nt in sorted({1, os.cpu_count() or 1}):
        report.log(f"rollout: mujoco.rollout ({controller}), batch {batch}, {nt} threads")
        datas = [mujoco.MjData(m) for _ in range(nt)]
        kw = {"persistent_pool": True} if nt > 1 else {}

        def mj_roll(datas=datas, nt=nt, kw=kw):  # this iteration's threads, bound now
            return mj_rollout.rollout(m, datas if nt > 1 else datas[0], init, ctrl, **kw)

        state, _ = mj_roll()  # warm-up
        by_threads[nt] = steps / timing.median_time(mj_roll, min(cfg.repeats, 3))
    with contextlib.suppress(Exception):
        mj_rollout.shutdown_persistent_pool()
    best = max(by_threads, key=by_threads.get)
    out.update(
        mujoco_rollout_steps_per_s=by_threads[best],
        mujoco_rollout_threads=best,
        mujoco_rollout_steps_per_s_by_threads={str(k): v for k, v in by_threads.items()},
    )
    return out, state[:, :, 1 : 1 + N_JOINTS]  # FULLPHYSICS state: time, qpos, qvel, ...
