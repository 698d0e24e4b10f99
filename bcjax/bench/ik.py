"""The ik target: bcjax.ik_jit against pytorch-kinematics PseudoInverseIK."""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from bcjax._util import timing
from bcjax.bench import peers, report
from bcjax.bench.config import Config
from bcjax.ik_solver.solve import IKOptions, _kernel_mode, ik_jit
from bcjax.robot.chain import default_robot, sample_q
from bcjax.robot.kinematics import fk
from bcjax.robot.workspace import DEFAULT as DEFAULT_WORKSPACE


def _ik_defaults() -> str:
    """bcjax.ik's keyword defaults as 'iters=40, restarts=4, ...' (read from its signature)."""
    return ", ".join(f"{f.name}={f.default}" for f in dataclasses.fields(IKOptions))


def _ik_figures(robot, x_target, cfg: Config) -> dict:
    """Time bcjax.ik_jit (default options) and check its answers independently."""
    sec, comp, r = timing.time_jax(ik_jit, (robot, x_target), cfg.repeats)
    q = np.asarray(r.q)
    # Our own check, not the solver's flag: fk of the returned q, and the limits.
    err = np.linalg.norm(np.asarray(fk(robot, r.q)) - np.asarray(x_target), axis=-1)
    in_lim = np.all((q >= np.asarray(robot.q_min)) & (q <= np.asarray(robot.q_max)), axis=-1)
    ok = (err <= cfg.tol_m) & in_lim
    # Untimed: how many converge in the first phase (no random restarts). The
    # restart loop runs for the whole batch while any element is unconverged.
    r0 = ik_jit(robot, x_target, restarts=0)
    n = x_target.shape[0]
    return {
        "per_s": n / sec,
        "compile_s": comp,
        "success_rate": float(ok.mean()),
        "first_phase_success_rate": float(np.asarray(r0.converged).mean()),
        "err_median_m": float(np.median(err)),
        "err_p99_m": float(np.quantile(err, 0.99)),
        "err_max_m": float(err.max()),
        "in_limits_rate": float(in_lim.mean()),
        "converged_flag_rate": float(np.asarray(r.converged).mean()),
        "err_field_max_diff_m": float(np.max(np.abs(np.asarray(r.err) - err))),
    }


def _pk_ik(torch, q_sub: np.ndarray, x_sub: np.ndarray, robot, cfg: Config, retries: int, threads: int) -> dict:
    """pytorch-kinematics PseudoInverseIK on full poses of the configurations q_sub."""
    torch.set_num_threads(threads)
    import pytorch_kinematics as pk

    chain = peers.pk_chain(torch.float32, "cpu")
    with torch.no_grad():
        goal = chain.forward_kinematics(torch.from_numpy(q_sub.astype(np.float32))).get_matrix()
    goals = pk.Transform3d(matrix=goal)
    lim = torch.tensor(chain.get_joint_limits(), dtype=torch.float32).T  # (7, 2)
    rot_tol = 4.0  # > pi, the largest axis-angle error: rotation never blocks "converged"
    kwargs = dict(
        pos_tolerance=cfg.tol_m,
        rot_tolerance=rot_tol,
        num_retries=retries,
        joint_limits=lim,
        max_iterations=cfg.pk_iters,
        early_stopping_any_converged=True,
    )
    setting = (
        f"pk.PseudoInverseIK(chain, pos_tolerance={cfg.tol_m:g}, rot_tolerance={rot_tol:g} (> pi: position-only "
        f"acceptance), num_retries={retries}, max_iterations={cfg.pk_iters}, joint_limits=chain.get_joint_limits() "
        "(= the MJCF ranges), early_stopping_any_converged=True; the rest default (config_sampling_method='uniform', "
        "lr=1.0, lm_damping=0.1, position_weight=orientation_weight=1, early_stopping_no_improvement='any' patience 2, "
        "enforce_joint_limits=True); full-pose goals pk.Transform3d(matrix=chain.forward_kinematics(q)), "
        f"float32 CPU torch, torch.manual_seed({cfg.seed}) before construction"
    )
    torch.manual_seed(cfg.seed)
    solver = pk.PseudoInverseIK(chain, **kwargs)
    solver.solve(pk.Transform3d(matrix=goal[:50]))  # warm-up (eager torch: allocator, thread pool)
    sols = []

    def run():
        sols.append(solver.solve(goals))

    # pk is slow: as many of the repeats as fit in cfg.pk_budget_s (at least one).
    sec = timing.median_time(run, cfg.repeats, budget_s=cfg.pk_budget_s)
    sol = sols[-1]
    # Our check: the best of its retries by fk position error, inside the limits.
    qs = sol.solutions.numpy()  # (n, retries, 7)
    err = np.linalg.norm(np.asarray(fk(robot, jnp.asarray(qs))) - x_sub[:, None, :], axis=-1)
    in_lim = np.all((qs >= np.asarray(robot.q_min) - 1e-6) & (qs <= np.asarray(robot.q_max) + 1e-6), axis=-1)
    err = np.where(in_lim, err, np.inf)
    best = err.min(axis=1)
    n = q_sub.shape[0]
    return {
        "num_retries": retries,
        "torch_threads": threads,
        "pk_ik_per_s": n / sec,
        "pk_success_rate": float((best <= cfg.tol_m).mean()),
        "pk_own_converged_rate": float(sol.converged_any.float().mean()),
        "pk_err_median_m": float(np.median(best)),
        "pk_iterations": int(sol.iterations),
        "pk_timed_repeats": len(sols),
        "pk_setting": setting,
    }


def bench_ik(cfg: Config) -> dict:
    """Batched position IK: bcjax.ik_jit vs pytorch-kinematics PseudoInverseIK."""
    robot = default_robot()
    batch = report.size(cfg.batch, cpu=10_000, gpu=100_000)
    k_q, k_ws = jax.random.split(jax.random.PRNGKey(cfg.seed))
    q_true = jax.block_until_ready(sample_q(robot, k_q, (batch,)))
    x_rand = jax.block_until_ready(fk(robot, q_true))
    x_ws = DEFAULT_WORKSPACE.sample(k_ws, batch)
    res: dict[str, Any] = {
        **report.common(),
        "batch": batch,
        "repeats": cfg.repeats,
        "tol_m": cfg.tol_m,
        "ik_setting": f"bcjax.ik_jit(robot, x) with default options ({_ik_defaults()}; seeds at the rest posture); "
        "success = |bcjax.fk(q) - x| <= tol_m and q in limits (our check, not the solver's flag)",
        "workspace_m": DEFAULT_WORKSPACE.as_dict(),
        "ik_path": (
            "one fused kernel: the first phase and the restarts (bcjax.ik_solver.fused.solve, Pallas)"
            if _kernel_mode(IKOptions())
            else "XLA (vmapped bcjax.ik.dls_step)"
        ),
    }

    report.log(f"ik: random-configuration targets, batch {batch}")
    f = _ik_figures(robot, x_rand, cfg)
    res.update(ik_per_s=f.pop("per_s"), compile_s=f.pop("compile_s"), **f)
    report.log(f"ik: workspace-uniform targets, batch {batch}")
    f = _ik_figures(robot, x_ws, cfg)
    f.pop("compile_s")  # same shapes and options: the compiled executable is reused
    res.update(ws_ik_per_s=f.pop("per_s"), **{f"ws_{k}": v for k, v in f.items()})

    torch, why = peers.torch_or_reason(with_pk=True)
    threads = peers.thread_counts(cfg.torch_threads)
    if torch is None:
        res.update(
            pk_ik_n=None,
            pk_ik_per_s=None,
            pk_success_rate=None,
            speedup_vs_pytorch_kinematics=None,
            pk_setting=None,
            pk_reason=why,
        )
        return res
    n = min(cfg.pk_ik_n, batch)
    q_sub, x_sub = np.asarray(q_true[:n]), np.asarray(x_rand[:n])
    runs, best = [], []
    for r in cfg.pk_retries:
        per_r = []
        for t in threads:
            report.log(f"ik: pytorch-kinematics PseudoInverseIK, {n} targets, num_retries {r}, torch threads {t}")
            per_r.append(_pk_ik(torch, q_sub, x_sub, robot, cfg, r, t))
        runs += per_r
        best.append(max(per_r, key=lambda p: p["pk_ik_per_s"]))  # the fastest thread count
    for p in runs:
        p["speedup_vs_pytorch_kinematics"] = res["ik_per_s"] / p["pk_ik_per_s"]
    # Headline: the pk setting whose success is closest to ours (at its fastest thread count); all are in pk_runs.
    head = min(best, key=lambda p: abs(p["pk_success_rate"] - res["success_rate"]))
    res.update(
        pk_ik_n=n,
        torch_threads=head["torch_threads"],
        pk_ik_per_s=head["pk_ik_per_s"],
        pk_success_rate=head["pk_success_rate"],
        pk_num_retries=head["num_retries"],
        pk_setting=head["pk_setting"],
        speedup_vs_pytorch_kinematics=head["speedup_vs_pytorch_kinematics"],
        pk_runs=[{k: v for k, v in p.items() if k != "pk_setting"} for p in runs],
    )
    return res
