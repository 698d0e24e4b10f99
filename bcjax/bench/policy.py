"""The policy target: batch-1 latency and batched throughput against the same network in PyTorch."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from bcjax._util import timing
from bcjax._util.stats import error_stats_mm
from bcjax.bench import peers, report
from bcjax.bench.config import Config
from bcjax.ik_solver.solve import ik_jit, refine
from bcjax.robot.chain import default_robot
from bcjax.robot.kinematics import fk
from bcjax.robot.workspace import DEFAULT as DEFAULT_WORKSPACE


def bench_policy(cfg: Config) -> dict:
    """Policy inference: batch-1 latency and batched throughput, and the same network in PyTorch."""
    from bcjax.model.checkpoint import CheckpointError, Policy, load_policy
    from bcjax.model.network import init_params, policy

    robot = default_robot()
    cpu = report.platform() == "cpu"
    batch = report.size(cfg.batch, cpu=100_000, gpu=1_000_000)
    run_dir = Path(cfg.checkpoint)
    try:
        pi = load_policy(run_dir)
        source = f"bcjax.load_policy({run_dir})"
    except CheckpointError:
        params = init_params(jax.random.PRNGKey(cfg.seed), q_min=robot.q_min, q_max=robot.q_max)
        pi = Policy(params=params, config={}, meta={}, path=run_dir)
        source = "fresh bcjax.model.init_params (no runs/default checkpoint), identity normalisation"
    params = pi.params
    res: dict[str, Any] = {
        **report.common(),
        "params": source,
        "calls": cfg.policy_calls,
        "batch": batch,
        "repeats": cfg.repeats,
        "goal_latency_us_cpu": 50.0,
        "goal_throughput_per_s_cpu": 2e6,
    }
    x1 = jax.device_put(jnp.asarray([0.4, 0.0, 0.5], jnp.float32))
    x1_np = np.array([0.4, 0.0, 0.5], np.float32)

    report.log(f"policy: batch-1 latency, {cfg.policy_calls} calls each")
    t0 = time.perf_counter()
    jax.block_until_ready(pi(x1))
    res["compile_s"] = time.perf_counter() - t0
    res.update(timing.latency_figures("", timing.latencies_us(lambda: jax.block_until_ready(pi(x1)), cfg.policy_calls)))
    pure = jax.jit(policy)
    res.update(
        timing.latency_figures(
            "pure_jit_", timing.latencies_us(lambda: jax.block_until_ready(pure(params, x1)), cfg.policy_calls)
        )
    )
    # What a control loop does: a numpy position in, numpy joint angles out.
    res.update(timing.latency_figures("numpy_", timing.latencies_us(lambda: np.asarray(pi(x1_np)), cfg.policy_calls)))

    report.log(f"policy: throughput, batch {batch}")
    xb = jax.block_until_ready(DEFAULT_WORKSPACE.sample(jax.random.PRNGKey(cfg.seed), batch))
    sec, comp, qb = timing.time_jax(pi, (xb,), cfg.repeats)
    res.update(throughput_per_s=batch / sec, throughput_compile_s=comp)

    # IK precision at policy speed: the policy then bcjax.refine (2 Gauss-Newton steps), one compiled call,
    # beside full bcjax.ik_jit on the same targets.
    report.log(f"policy: policy + refine(2) and ik_jit, batch {batch}")
    with_refine = jax.jit(lambda p, x: refine(robot, x, policy(p, x), steps=2))
    sec_r, _, q_r = timing.time_jax(with_refine, (params, xb), cfg.repeats)
    sec_ik, _, r_ik = timing.time_jax(ik_jit, (robot, xb), min(cfg.repeats, 3))
    err = {
        k: np.linalg.norm(np.asarray(fk(robot, q)) - np.asarray(xb), axis=-1)
        for k, q in (("policy", qb), ("refine2", q_r), ("ik", r_ik.q))
    }
    res.update(
        policy_refine2_per_s=batch / sec_r,
        refine2_cost_vs_policy=sec_r / sec,
        ik_jit_per_s_same_batch=batch / sec_ik,
        **error_stats_mm(err["policy"], "policy_err_"),
        **error_stats_mm(err["refine2"], "refine2_err_"),
        **error_stats_mm(err["ik"], "ik_err_"),
    )
    if cpu:
        res.update(
            meets_goal_latency=res["latency_us_median"] <= res["goal_latency_us_cpu"],
            meets_goal_throughput=res["throughput_per_s"] >= res["goal_throughput_per_s_cpu"],
        )
    else:
        res.update(meets_goal_latency=None, meets_goal_throughput=None)

    torch, why = peers.torch_or_reason()
    if torch is None:
        res.update(torch_latency_us_median=None, torch_throughput_per_s=None, torch_reason=why)
        return res
    net = peers.torch_policy(params)
    xt1 = torch.from_numpy(x1_np)
    xtb = torch.from_numpy(np.array(xb))
    lat, thr = {}, {}
    with torch.no_grad():
        for t in peers.thread_counts(cfg.torch_threads):
            torch.set_num_threads(t)
            report.log(f"policy: PyTorch (CPU, no_grad), {t} threads")
            lat[t] = timing.latencies_us(lambda: net(xt1), cfg.policy_calls)
            net(xtb)  # warm-up
            thr[t] = batch / timing.median_time(lambda: net(xtb), cfg.repeats)
        t_lat = min(lat, key=lambda t: np.median(lat[t]))
        t_thr = max(thr, key=thr.get)
        torch.set_num_threads(t_lat)
        np_lat = timing.latencies_us(lambda: net(torch.from_numpy(x1_np)).numpy(), cfg.policy_calls)
        torch.set_num_threads(t_thr)
        q_torch = net(xtb).numpy()
    res.update(
        torch_version=torch.__version__,
        torch_setting="bcjax.bench.peers.torch_policy(params): the same weights in nn.Sequential(nn.Linear, nn.ReLU, ...), "
        "the same normalisation and clamp into the limits; float32 CPU torch, torch.no_grad(), eval()",
        **timing.latency_figures("torch_", lat[t_lat]),
        torch_latency_threads=t_lat,
        torch_numpy_latency_us_median=float(np.median(np_lat)),
        torch_throughput_per_s=thr[t_thr],
        torch_throughput_threads=t_thr,
        torch_latency_us_median_by_threads={str(t): float(np.median(v)) for t, v in lat.items()},
        torch_throughput_per_s_by_threads={str(t): v for t, v in thr.items()},
        max_abs_diff_vs_torch_rad=float(np.max(np.abs(q_torch - np.asarray(qb)))),
        latency_speedup_vs_torch=float(np.median(lat[t_lat])) / res["latency_us_median"],
        throughput_speedup_vs_torch=res["throughput_per_s"] / thr[t_thr],
    )
    return res
