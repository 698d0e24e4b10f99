"""The rollout target: bcjax.sim.rollout forward and through the SDE gradient, against CPU MuJoCo."""

from __future__ import annotations

import contextlib
import os
from typing import Any

import mujoco
import jax
import jax.numpy as jnp
import numpy as np

from bcjax.robot import N_JOINTS, Q_READY, default_robot, fk
from bcjax.sde import SDEConfig, sde_loss
from bcjax.sim import rollout
from bcjax.bench import report, timing
from bcjax.bench.config import Config


def ready_commands(robot, key, batch: int) -> jax.Array:
    """Held commands near the ready pose: Q_READY + N(0, 0.1^2) rad per joint, clipped into the limits."""
    q = jnp.asarray(Q_READY, jnp.float32) + 0.1 * jax.random.normal(key, (batch, N_JOINTS))
    return jax.block_until_ready(jnp.clip(q, robot.q_min, robot.q_max))


def _mj_cpu_model(robot):
    """A copy of the CPU MuJoCo model with constraints disabled, as bcjax.sde.sim_model does for MJX."""
    import copy

    m = copy.deepcopy(robot.mj_model)
    m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    return m


def bench_rollout(cfg: Config) -> dict:
    """SDE rollouts: bcjax.sde.rollout forward, the gradient of sde_loss, and CPU MuJoCo."""
    robot = default_robot()
    cpu = report.platform() == "cpu"
    batch = report.size(cfg.batch, cpu=256, gpu=65_536)
    horizon = int(cfg.horizon)
    steps = batch * horizon
    k_cmd, k_noise = jax.random.split(jax.random.PRNGKey(cfg.seed))
    q_cmd = ready_commands(robot, k_cmd, batch)
    x_target = jax.block_until_ready(fk(robot, q_cmd))
    goals = {"cpu": (150e3, 15e3), "gpu": (50e6, 12e6)}["cpu" if cpu else "gpu"]
    res: dict[str, Any] = {
        **report.common(), "batch": batch, "horizon": horizon, "sigma": 0.5, "repeats": cfg.repeats,
        "setting": "held commands Q_READY + N(0, 0.1^2) rad, start at rest at the command, constraints disabled "
        "(bcjax.sim.sim_model); forward: jit(bcjax.rollout(robot, q, key, sigma=0.5, horizon, controller)).qpos; "
        "grad: jit(grad(sde_loss w.r.t. the commands)) with SDEConfig(samples=1, horizon, controller), target fk(q). "
        "steps_per_s / grad_steps_per_s: the MJCF's position servos (controller='servo', the peers' model); "
        "impedance_*: the default gravity-compensated joint impedance",
        "goal_steps_per_s": goals[0], "goal_grad_steps_per_s": goals[1],
    }

    sigma = jnp.float32(0.5)
    for ctrl, pre in (("servo", ""), ("impedance", "impedance_")):
        report.log(f"rollout: bcjax.rollout forward ({ctrl}), batch {batch}, horizon {horizon}")
        fwd_c = jax.jit(lambda q, k, s, c=ctrl: rollout(robot, q, k, sigma=s, horizon=horizon, controller=c).qpos)
        sec, comp, _ = timing.time_jax(fwd_c, (q_cmd, k_noise, sigma), cfg.repeats)
        res.update({f"{pre}steps_per_s": steps / sec, f"{pre}compile_s": comp})
        report.log(f"rollout: grad of bcjax.sde.sde_loss ({ctrl}), batch {batch}, horizon {horizon}")
        scfg = SDEConfig(samples=1, horizon=horizon, sigma=0.5, controller=ctrl)
        grad = jax.jit(jax.grad(lambda q, k, c=scfg: sde_loss(robot, q, x_target, k, c)))
        sec, comp, g = timing.time_jax(grad, (q_cmd, k_noise), cfg.repeats)
        res.update({f"{pre}grad_steps_per_s": steps / sec, f"{pre}grad_compile_s": comp,
                    f"{pre}grad_finite": bool(np.isfinite(np.asarray(g)).all())})
        if ctrl == "servo":
            fwd = fwd_c
    res["impedance_cost_vs_servo"] = res["steps_per_s"] / res["impedance_steps_per_s"]
    res.update(meets_goal_steps=res["steps_per_s"] >= goals[0], meets_goal_grad_steps=res["grad_steps_per_s"] >= goals[1])

    # Peers: CPU MuJoCo on the same model (float64, no noise: the noise is one vector add per step).
    m = _mj_cpu_model(robot)
    d = mujoco.MjData(m)
    n_traj = min(cfg.mj_step_traj, batch)
    cmd = np.asarray(q_cmd, np.float64)
    report.log(f"rollout: Python mujoco.mj_step loop, {n_traj} trajectories x {horizon} steps")

    def mj_loop():
        for i in range(n_traj):
            mujoco.mj_resetData(m, d)
            d.qpos[:N_JOINTS] = cmd[i]
            d.ctrl[:] = cmd[i]
            for _ in range(horizon):
                mujoco.mj_step(m, d)

    mj_loop()
    sec = timing.median_time(mj_loop, min(cfg.repeats, 3))
    res.update(mujoco_version=mujoco.__version__, mujoco_cpu_traj=n_traj, mujoco_cpu_steps_per_s=n_traj * horizon / sec)

    try:
        from mujoco import rollout as mj_rollout
    except ImportError as e:
        res.update(mujoco_rollout_steps_per_s=None, mujoco_rollout_reason=f"{type(e).__name__}: {e}")
        return res
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    init = np.empty((batch, mujoco.mj_stateSize(m, spec)))
    for i in range(batch):
        mujoco.mj_resetData(m, d)
        d.qpos[:N_JOINTS] = cmd[i]
        mujoco.mj_getState(m, d, init[i], spec)
    ctrl = np.ascontiguousarray(np.broadcast_to(cmd[:, None, :], (batch, horizon, m.nu)))
    by_threads = {}
    state = None
    for nt in sorted({1, os.cpu_count() or 1}):
        report.log(f"rollout: mujoco.rollout, batch {batch}, {nt} threads")
        datas = [mujoco.MjData(m) for _ in range(nt)]
        kw = {"persistent_pool": True} if nt > 1 else {}

        def mj_roll():
            return mj_rollout.rollout(m, datas if nt > 1 else datas[0], init, ctrl, **kw)

        state, _ = mj_roll()  # warm-up
        by_threads[nt] = steps / timing.median_time(mj_roll, min(cfg.repeats, 3))
    with contextlib.suppress(Exception):
        mj_rollout.shutdown_persistent_pool()
    best = max(by_threads, key=by_threads.get)
    # The same trajectories without noise: bcjax (float32 MJX) vs MuJoCo (float64 C), qpos after each step.
    qpos_mj = state[:, :, 1 : 1 + N_JOINTS]  # FULLPHYSICS state: time, qpos, qvel, ...
    qpos_bc = np.asarray(fwd(q_cmd, k_noise, jnp.float32(0.0)))
    res.update(
        mujoco_rollout_steps_per_s=by_threads[best],
        mujoco_rollout_threads=best,
        mujoco_rollout_steps_per_s_by_threads={str(k): v for k, v in by_threads.items()},
        max_abs_diff_vs_mujoco_sigma0_rad=float(np.max(np.abs(qpos_bc - qpos_mj))),
        speedup_vs_mujoco_rollout=res["steps_per_s"] / by_threads[best],
    )
    return res
