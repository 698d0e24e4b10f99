"""The fk target: bcjax.fk and fk_mjx against pytorch-kinematics and CPU MuJoCo."""

from __future__ import annotations

from typing import Any

import jax
import mujoco
import numpy as np

from bcjax._util import timing
from bcjax.bench import peers, report
from bcjax.bench.config import Config
from bcjax.robot.chain import N_JOINTS, default_robot, sample_q
from bcjax.robot.kinematics import fk, fk_mjx

#: Bytes a pose moves through memory: 7 joint angles in, 3 coordinates out, float32.
POSE_BYTES = 40


def kernel_counts(fn, *args) -> dict:
    """Fusions and dot products in the compiled program of a jitted ``fn`` (one fusion, no dots: fully fused)."""
    text = fn.lower(*args).compile().as_text()
    entry = text[text.rfind("ENTRY") :]
    return {"fk_entry_fusions": entry.count(" fusion("), "fk_dot_ops": text.count(" dot(")}


def bench_fk(cfg: Config) -> dict:
    """Batched FK throughput: bcjax.fk, bcjax.fk_mjx and the peers."""
    robot = default_robot()
    batch = report.size(cfg.batch, cpu=100_000, gpu=1_000_000)
    mjx_batch = min(batch, report.size(cfg.mjx_batch, cpu=100_000, gpu=1_000_000))
    key = jax.random.PRNGKey(cfg.seed)
    q = jax.block_until_ready(sample_q(robot, key, (batch,)))
    res: dict[str, Any] = {**report.common(), "batch": batch, "repeats": cfg.repeats}

    report.log(f"fk: bcjax.fk, batch {batch}")
    fk_jit = jax.jit(fk)
    sec, comp, x = timing.time_jax(fk_jit, (robot, q), cfg.repeats)
    res.update(fk_per_s=batch / sec, compile_s=comp, **kernel_counts(fk_jit, robot, q[:8]))
    res["fk_fraction_of_memory_bound"] = report.fraction_of_bandwidth(res["fk_per_s"], POSE_BYTES)
    # The fixed cost of one call (dispatch, argument handling), which bounds small and mid batches.
    res["fk_call_us_at_batch_8"] = 1e6 * timing.time_jax(fk_jit, (robot, q[:8]), max(cfg.repeats, 50))[0]
    x = np.asarray(x)
    large = cfg.fk_large if cfg.fk_large is not None else (() if report.platform() == "cpu" else (10**7, 5 * 10**7))
    for big in large:
        report.log(f"fk: bcjax.fk, batch {big}")
        try:
            qb = jax.block_until_ready(sample_q(robot, key, (big,)))
            sec_b, _, _ = timing.time_jax(fk_jit, (robot, qb), cfg.repeats)
            res[f"fk_per_s_at_{big}"] = big / sec_b
            res[f"fk_fraction_of_memory_bound_at_{big}"] = report.fraction_of_bandwidth(big / sec_b, POSE_BYTES)
        except Exception as e:  # noqa: BLE001  (only out-of-memory is expected)
            if not timing.is_oom(e):
                raise
            res[f"fk_per_s_at_{big}"] = None
        qb = None

    report.log(f"fk: bcjax.fk_mjx, batch {mjx_batch}")
    sec, comp, x_mjx = timing.time_jax(jax.jit(fk_mjx), (robot, q[:mjx_batch]), cfg.repeats)
    res.update(
        mjx_batch=mjx_batch,
        fk_mjx_per_s=mjx_batch / sec,
        fk_mjx_compile_s=comp,
        max_abs_diff_vs_fk_mjx_m=float(np.max(np.abs(np.asarray(x_mjx) - x[:mjx_batch]))),
    )
    res["fk_speedup_vs_fk_mjx"] = res["fk_per_s"] / res["fk_mjx_per_s"]

    torch, why = peers.torch_or_reason(with_pk=True)
    threads = peers.thread_counts(cfg.torch_threads)
    pk_batch = min(batch, report.size(cfg.pk_fk_batch, cpu=200_000, gpu=200_000))
    if torch is None:
        res.update(
            pk_fk_batch=None,
            pk_fk_per_s=None,
            speedup_vs_pytorch_kinematics=None,
            max_abs_diff_vs_pk_m=None,
            pk_reason=why,
        )
    else:
        chain = peers.pk_chain(torch.float32, "cpu")
        qt = torch.from_numpy(np.array(q[:pk_batch], np.float32))

        def pk_fk():
            with torch.no_grad():
                return chain.forward_kinematics(qt).get_matrix()[:, :3, 3]

        by_threads = {}
        for t in threads:
            report.log(f"fk: pytorch-kinematics, batch {pk_batch}, torch threads {t}")
            torch.set_num_threads(t)
            xp = pk_fk()  # warm-up
            by_threads[t] = pk_batch / timing.median_time(pk_fk, cfg.repeats)
        best = max(by_threads, key=by_threads.get)
        res.update(
            pk_fk_batch=pk_batch,
            pk_fk_per_s=by_threads[best],
            max_abs_diff_vs_pk_m=float(np.max(np.abs(xp.numpy() - x[:pk_batch]))),
            torch_version=torch.__version__,
            torch_threads=best,
            pk_fk_per_s_by_threads={str(t): v for t, v in by_threads.items()},
            pk_setting="pytorch-kinematics chain from bcjax.bench.peers.pk_chain() (assets/panda/panda.xml, end link "
            "'hand'), float32, CPU torch, torch.no_grad(), chain.forward_kinematics(q).get_matrix()[:, :3, 3]",
        )
        res["speedup_vs_pytorch_kinematics"] = res["fk_per_s"] / res["pk_fk_per_s"]

    n = min(cfg.mj_cpu_n, batch)
    report.log(f"fk: CPU mujoco.mj_kinematics loop over {n} configurations")
    m = robot.mj_model
    d = mujoco.MjData(m)
    qn = np.asarray(q[:n], np.float64)
    out = np.empty((n, 3))

    def mj_loop():
        for i in range(n):
            d.qpos[:N_JOINTS] = qn[i]
            mujoco.mj_kinematics(m, d)
            out[i] = d.site_xpos[robot.ee_site]

    mj_loop()
    sec = timing.median_time(mj_loop, min(cfg.repeats, 3))
    res.update(
        mujoco_cpu_n=n,
        mujoco_cpu_fk_per_s=n / sec,
        mujoco_version=mujoco.__version__,
        max_abs_diff_vs_mujoco_cpu_m=float(np.max(np.abs(out - x[:n]))),
    )
    return res
