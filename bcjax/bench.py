"""Throughput benchmarks and peer comparisons: ``python -m bcjax.bench <what>``.

Prints ONE JSON object of figures to stdout (progress goes to stderr); with
``what = all`` the object is keyed by target (every target but ``scaling``,
unless ``--with-scaling``). ``--markdown [PATH]`` also writes
the figures as markdown tables (default ``bench/<device-name>.md``, the file
``make bench`` keeps per machine).

Timing rules, the same for every target unless its entry below says otherwise: the first call traces and compiles
(``compile_s`` is its time less one steady call), a second call is a warm-up
that is not counted, then ``repeats`` calls are timed with
``block_until_ready``; the figure is the median. Peers (pytorch-kinematics on
CPU torch, timed at 1 thread and at torch's default, the faster reported; CPU
MuJoCo) get a warm-up call too. Rates are items per second at the reported
batch size. Every result records the host's CPU pressure: on a shared CPU
host, timings taken under load are low and noisy.

Targets (each a ``bench_<name>(cfg) -> dict``, listed in ``TARGETS``; adding
one is a function plus a line there):

* ``fk``: bcjax.fk (chain FK on the MJX model), bcjax.fk_mjx (the full
  mjx.kinematics path), pytorch-kinematics FK and a Python loop of CPU
  ``mujoco.mj_kinematics``, with the largest position difference to each peer.
* ``ik``: bcjax.ik_jit with default options on targets from fk of random
  in-limit configurations and on workspace-uniform targets, and
  pytorch-kinematics' ``PseudoInverseIK`` on a subset of the same random
  configurations (full poses), its success judged by our own position check.
* ``train``: the paper's run (3-64-64-64-7 ReLU MLP, MSE, Adam 1e-3, full
  batch, 10,000 epochs) with bcjax.train's compiled chunks (make_chunk, AOT
  compiled: ``compile_s`` is the compile alone) vs the paper's eager PyTorch
  loop on the same data (CUDA where JAX runs on a GPU and torch has it, else
  CPU). ``bcjax_s`` and ``torch_s`` are always for 10,000 epochs: on CPU each
  loop stops once ``--train-budget-s`` is spent and the figure is its
  per-epoch time times 10,000 (``*_extrapolated``, ``*_epochs_run``).
* ``policy``: batch-1 latency of the jitted policy (Policy object, pure
  ``jit(policy)``, numpy in and out) and batched throughput, vs the same
  weights in a PyTorch module on CPU.
* ``rollout``: bcjax.sde.rollout steps/s (forward) and the gradient of
  sde_loss w.r.t. the commands, vs a Python ``mujoco.mj_step`` loop and
  ``mujoco.rollout`` (C++, threads) on the same constraint-free model, with
  the deterministic trajectories compared.
* ``scaling`` (only when named, or ``all --with-scaling``): IK, FK, rollout
  and training throughput at batch 1e3, 1e4, ... up to a cap; with
  ``--markdown`` also a log-log plot ``scaling_<device-name>.png``.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import os
import re
import statistics
import sys
import time
from pathlib import Path
from typing import Any, Callable

import bcjax  # noqa: F401  (first: sets the fast XLA CPU flags before JAX starts)
import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from bcjax.ik import ik_jit
from bcjax.atomic import write_text
from bcjax.robot import N_JOINTS, default_robot, fk, fk_mjx, sample_q

ROOT = Path(__file__).resolve().parent.parent
BENCH_DIR = ROOT / "bench"
#: The paper's training length: bcjax_s and torch_s of the train target are for this many epochs.
PAPER_EPOCHS = 10_000
#: The workspace box of the ``ws_`` IK figures [m], base frame: (low, high) per axis.
WORKSPACE = ((0.2, 0.6), (-0.3, 0.3), (0.3, 0.7))


def _opt(default, help: str, type=None, nargs=None):
    """A Config field that also describes its command-line option."""
    meta = {"help": help, "type": type or (int if isinstance(default, int) else float), "nargs": nargs}
    return dataclasses.field(default=default, metadata=meta)


@dataclasses.dataclass(frozen=True)
class Config:
    """Sizes and seeds of a benchmark run; every field is a ``--option``.

    ``None`` sizes mean the target's default for the platform (CPU or GPU).
    """

    batch: int | None = _opt(None, "main batch size (None: the target's default for the platform)", type=int)
    repeats: int = _opt(5, "timed repeats per figure (the median is reported)")
    seed: int = _opt(0, "PRNG seed of the sampled configurations and targets")
    tol_m: float = _opt(1e-4, "IK success tolerance on the hand position [m] (our check and pk's pos_tolerance; bcjax.ik keeps its default tol)")
    mjx_batch: int | None = _opt(None, "batch of the fk_mjx figure (None: min(batch, 100000 on CPU, 1000000 on GPU))", type=int)
    pk_fk_batch: int | None = _opt(None, "batch of the pytorch-kinematics FK figure (None: min(batch, 200000))", type=int)
    mj_cpu_n: int = _opt(20000, "configurations in the CPU mujoco.mj_kinematics loop")
    pk_ik_n: int = _opt(500, "targets given to pytorch-kinematics IK (a subset of the random set)")
    pk_retries: tuple[int, ...] = _opt((1, 10), "pytorch-kinematics IK num_retries settings to try", type=int, nargs="+")
    pk_iters: int = _opt(50, "pytorch-kinematics IK max_iterations")
    torch_threads: tuple[int, ...] | None = _opt(
        None, "torch intra-op thread counts to time the peers at; the fastest is reported "
        "(None: 1 and torch's default)", type=int, nargs="+")
    pk_budget_s: float = _opt(6.0, "time budget of the timed pytorch-kinematics IK repeats per setting [s]")
    # train
    epochs: int = _opt(PAPER_EPOCHS, "train: full-batch epochs of each loop (bcjax and torch); bcjax_s and torch_s "
                       f"are always for {PAPER_EPOCHS} epochs, extrapolated from the per-epoch time when fewer ran")
    torch_epochs: int | None = _opt(None, "train: epochs of the PyTorch loop (None: --epochs)", type=int)
    n_samples: int | None = _opt(None, "train: samples (None: all of data/default.npz, or 10000 built by "
                                 "bcjax.data.build where it is missing)", type=int)
    train_chunk: int | None = _opt(None, "train: epochs per compiled bcjax chunk (make_chunk's log_every; None: 1000 "
                                   "on CPU, 10000 on GPU)", type=int)
    train_budget_s: float | None = _opt(None, "train: wall-time budget of each timed loop [s]; a loop stops after the "
                                        "chunk (bcjax) or the 100 epochs (torch) in which it runs out (None: 75 on "
                                        "CPU, none on GPU; 0: none)", type=float)
    # policy
    policy_calls: int = _opt(2000, "policy: timed single calls per latency figure")
    # rollout
    horizon: int = _opt(50, "rollout: steps per trajectory")
    mj_step_traj: int = _opt(200, "rollout: trajectories of the Python mujoco.mj_step loop (at most --batch)")
    # scaling
    scaling_cap: int | None = _opt(None, "scaling: largest IK / FK / training batch (None: 1e5 on CPU, 1e7 on GPU)", type=int)
    scaling_rollout_cap: int | None = _opt(None, "scaling: largest rollout batch (None: 1e4 on CPU, 1e6 on GPU)", type=int)
    scaling_budget_s: float = _opt(20.0, "scaling: a figure stops growing after a batch size whose measurement "
                                   "(compile included) took longer than this [s]")


def _platform() -> str:
    return jax.devices()[0].platform


def _size(cfg_value: int | None, cpu: int, gpu: int) -> int:
    """A size from the command line, else the platform default."""
    if cfg_value is not None:
        return int(cfg_value)
    return cpu if _platform() == "cpu" else gpu


def device_info() -> dict[str, str]:
    d = jax.devices()[0]
    return {"kind": d.device_kind, "platform": d.platform}


def device_name() -> str:
    """jax.devices()[0].device_kind as a file name: 'NVIDIA H100 80GB HBM3' -> 'nvidia-h100-80gb-hbm3'."""
    name = re.sub(r"[^A-Za-z0-9._]+", "-", jax.devices()[0].device_kind).strip("-._").lower()
    return name or "unknown"


def _common() -> dict[str, Any]:
    """Fields of every result: the device and versions (``main`` adds the host load)."""
    return {
        "device": device_info(),
        "jax_version": jax.__version__,
        "host_cpus": os.cpu_count(),
    }


def _cpu_pressure() -> float | None:
    """Linux PSI 'some' CPU pressure over the last 60 s [%]: the share of time tasks waited for a core."""
    try:
        line = Path("/proc/pressure/cpu").read_text().splitlines()[0]
        return float(dict(kv.split("=") for kv in line.split()[1:])["avg60"])
    except (OSError, ValueError, KeyError, IndexError):
        return None


def log(*args) -> None:
    print("[bench]", *args, file=sys.stderr, flush=True)


def _median_time(call: Callable[[], Any], repeats: int, budget_s: float | None = None) -> float:
    """Median seconds of ``repeats`` calls; stops early (after at least one) once ``budget_s`` is spent."""
    times = []
    t_start = time.perf_counter()
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        call()
        times.append(time.perf_counter() - t0)
        if budget_s is not None and time.perf_counter() - t_start > budget_s:
            break
    return statistics.median(times)


def time_jax(fn: Callable, args: tuple, repeats: int) -> tuple[float, float, Any]:
    """(median seconds per call, compile seconds, output) of a JAX callable.

    ``fn`` is called as users call it (a jitted function, or a wrapper such as
    ``ik_jit`` that validates its inputs and then calls a jitted one). The
    first call traces and compiles: ``compile_s`` is its time less one steady
    call. A second, untimed call is the warm-up; then ``repeats`` timed calls,
    each ended by ``block_until_ready``.
    """
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    first_s = time.perf_counter() - t0
    jax.block_until_ready(fn(*args))
    sec = _median_time(lambda: jax.block_until_ready(fn(*args)), repeats)
    return sec, max(first_s - sec, 0.0), out


_TORCH_DEFAULT_THREADS: list[int] = []


def _torch(cfg: Config):
    """(torch, thread counts, None) or (None, None, reason) where pytorch-kinematics is missing.

    The peers are timed at each thread count and the fastest is reported: on
    an oversubscribed CPU host torch's OpenMP threads degrade far more than
    JAX's (pk IK measured 10-100x slower at torch's default 2 threads with
    other jobs on this 2-core host, while 1 thread stayed near its quiet-host
    speed), and on a quiet host the default count is usually faster.
    """
    try:
        import pytorch_kinematics  # noqa: F401
        import torch
    except Exception as e:  # ImportError, or a broken install
        return None, None, f"pytorch-kinematics unavailable: {type(e).__name__}: {e}"
    if not _TORCH_DEFAULT_THREADS:
        _TORCH_DEFAULT_THREADS.append(torch.get_num_threads())
    threads = cfg.torch_threads or tuple(sorted({1, _TORCH_DEFAULT_THREADS[0]}))
    return torch, tuple(int(t) for t in threads), None


# --------------------------------------------------------------------------- fk


def bench_fk(cfg: Config) -> dict:
    """Batched FK throughput: bcjax.fk, bcjax.fk_mjx and the peers."""
    robot = default_robot()
    batch = _size(cfg.batch, cpu=100_000, gpu=1_000_000)
    mjx_batch = min(batch, _size(cfg.mjx_batch, cpu=100_000, gpu=1_000_000))
    key = jax.random.PRNGKey(cfg.seed)
    q = jax.block_until_ready(sample_q(robot, key, (batch,)))
    res: dict[str, Any] = {**_common(), "batch": batch, "repeats": cfg.repeats}

    log(f"fk: bcjax.fk, batch {batch}")
    sec, comp, x = time_jax(jax.jit(fk), (robot, q), cfg.repeats)
    res.update(fk_per_s=batch / sec, compile_s=comp)
    x = np.asarray(x)

    log(f"fk: bcjax.fk_mjx, batch {mjx_batch}")
    sec, comp, x_mjx = time_jax(jax.jit(fk_mjx), (robot, q[:mjx_batch]), cfg.repeats)
    res.update(
        mjx_batch=mjx_batch,
        fk_mjx_per_s=mjx_batch / sec,
        fk_mjx_compile_s=comp,
        max_abs_diff_vs_fk_mjx_m=float(np.max(np.abs(np.asarray(x_mjx) - x[:mjx_batch]))),
    )
    res["fk_speedup_vs_fk_mjx"] = res["fk_per_s"] / res["fk_mjx_per_s"]

    torch, threads, why = _torch(cfg)
    pk_batch = min(batch, _size(cfg.pk_fk_batch, cpu=200_000, gpu=200_000))
    if torch is None:
        res.update(pk_fk_batch=None, pk_fk_per_s=None, speedup_vs_pytorch_kinematics=None,
                   max_abs_diff_vs_pk_m=None, pk_reason=why)
    else:
        from bcjax.peers import pk_chain

        chain = pk_chain(torch.float32, "cpu")
        qt = torch.from_numpy(np.array(q[:pk_batch], np.float32))

        def pk_fk():
            with torch.no_grad():
                return chain.forward_kinematics(qt).get_matrix()[:, :3, 3]

        by_threads = {}
        for t in threads:
            log(f"fk: pytorch-kinematics, batch {pk_batch}, torch threads {t}")
            torch.set_num_threads(t)
            xp = pk_fk()  # warm-up
            by_threads[t] = pk_batch / _median_time(pk_fk, cfg.repeats)
        best = max(by_threads, key=by_threads.get)
        res.update(
            pk_fk_batch=pk_batch,
            pk_fk_per_s=by_threads[best],
            max_abs_diff_vs_pk_m=float(np.max(np.abs(xp.numpy() - x[:pk_batch]))),
            torch_version=torch.__version__,
            torch_threads=best,
            pk_fk_per_s_by_threads={str(t): v for t, v in by_threads.items()},
            pk_setting="pytorch-kinematics chain from bcjax.peers.pk_chain() (assets/panda/panda.xml, end link "
            "'hand'), float32, CPU torch, torch.no_grad(), chain.forward_kinematics(q).get_matrix()[:, :3, 3]",
        )
        res["speedup_vs_pytorch_kinematics"] = res["fk_per_s"] / res["pk_fk_per_s"]

    n = min(cfg.mj_cpu_n, batch)
    log(f"fk: CPU mujoco.mj_kinematics loop over {n} configurations")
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
    sec = _median_time(mj_loop, min(cfg.repeats, 3))
    res.update(
        mujoco_cpu_n=n,
        mujoco_cpu_fk_per_s=n / sec,
        mujoco_version=mujoco.__version__,
        max_abs_diff_vs_mujoco_cpu_m=float(np.max(np.abs(out - x[:n]))),
    )
    return res


# --------------------------------------------------------------------------- ik


def _ik_defaults() -> str:
    """bcjax.ik's keyword defaults as 'iters=40, restarts=4, ...' (read from its signature)."""
    import inspect

    from bcjax.ik import ik

    return ", ".join(f"{p.name}={p.default}" for p in inspect.signature(ik).parameters.values()
                     if p.kind is p.KEYWORD_ONLY and p.default is not None)


def _ik_figures(robot, x_target, cfg: Config) -> dict:
    """Time bcjax.ik_jit (default options) and check its answers independently."""
    sec, comp, r = time_jax(ik_jit, (robot, x_target), cfg.repeats)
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

    from bcjax.peers import pk_chain

    chain = pk_chain(torch.float32, "cpu")
    with torch.no_grad():
        goal = chain.forward_kinematics(torch.from_numpy(q_sub.astype(np.float32))).get_matrix()
    goals = pk.Transform3d(matrix=goal)
    lim = torch.tensor(chain.get_joint_limits(), dtype=torch.float32).T  # (7, 2)
    rot_tol = 4.0  # > pi, the largest axis-angle error: rotation never blocks "converged"
    kwargs = dict(
        pos_tolerance=cfg.tol_m, rot_tolerance=rot_tol, num_retries=retries, joint_limits=lim,
        max_iterations=cfg.pk_iters, early_stopping_any_converged=True,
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
    sec = _median_time(run, cfg.repeats, budget_s=cfg.pk_budget_s)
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
    batch = _size(cfg.batch, cpu=10_000, gpu=100_000)
    k_q, k_ws = jax.random.split(jax.random.PRNGKey(cfg.seed))
    q_true = jax.block_until_ready(sample_q(robot, k_q, (batch,)))
    x_rand = jax.block_until_ready(fk(robot, q_true))
    lo, hi = np.array(WORKSPACE).T
    x_ws = jnp.asarray(lo + jax.random.uniform(k_ws, (batch, 3)) * (hi - lo), jnp.float32)
    res: dict[str, Any] = {
        **_common(), "batch": batch, "repeats": cfg.repeats, "tol_m": cfg.tol_m,
        "ik_setting": f"bcjax.ik_jit(robot, x) with default options ({_ik_defaults()}; seeds at the rest posture); "
        "success = |bcjax.fk(q) - x| <= tol_m and q in limits (our check, not the solver's flag)",
        "workspace_m": {"x": WORKSPACE[0], "y": WORKSPACE[1], "z": WORKSPACE[2]},
    }

    log(f"ik: random-configuration targets, batch {batch}")
    f = _ik_figures(robot, x_rand, cfg)
    res.update(ik_per_s=f.pop("per_s"), compile_s=f.pop("compile_s"), **f)
    log(f"ik: workspace-uniform targets, batch {batch}")
    f = _ik_figures(robot, x_ws, cfg)
    f.pop("compile_s")  # same shapes and options: the compiled executable is reused
    res.update(ws_ik_per_s=f.pop("per_s"), **{f"ws_{k}": v for k, v in f.items()})

    torch, threads, why = _torch(cfg)
    if torch is None:
        res.update(pk_ik_n=None, pk_ik_per_s=None, pk_success_rate=None, speedup_vs_pytorch_kinematics=None,
                   pk_setting=None, pk_reason=why)
        return res
    n = min(cfg.pk_ik_n, batch)
    q_sub, x_sub = np.asarray(q_true[:n]), np.asarray(x_rand[:n])
    runs, best = [], []
    for r in cfg.pk_retries:
        per_r = []
        for t in threads:
            log(f"ik: pytorch-kinematics PseudoInverseIK, {n} targets, num_retries {r}, torch threads {t}")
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


# ------------------------------------------------------------------------ train


def _torch_only():
    """(torch, None) or (None, reason) where torch is missing (the train and policy peers need no pk)."""
    try:
        import torch
    except Exception as e:  # ImportError, or a broken install
        return None, f"torch unavailable: {type(e).__name__}: {e}"
    if not _TORCH_DEFAULT_THREADS:
        _TORCH_DEFAULT_THREADS.append(torch.get_num_threads())
    return torch, None


def _thread_counts(cfg: Config) -> tuple[int, ...]:
    return tuple(int(t) for t in (cfg.torch_threads or sorted({1, _TORCH_DEFAULT_THREADS[0]})))


def _train_data(cfg: Config) -> tuple[np.ndarray, np.ndarray, str]:
    """(x, q, source): data/default.npz (all of it, or its first n_samples), else IK-labelled targets built now."""
    from bcjax.data import DataConfig, build, load_dataset

    path = ROOT / "data" / "default.npz"
    if path.is_file():
        ds = load_dataset(path)
        if cfg.n_samples is None or cfg.n_samples <= len(ds.x):
            n = len(ds.x) if cfg.n_samples is None else cfg.n_samples
            return ds.x[:n], ds.q[:n], f"{path.relative_to(ROOT)} (first {n} of {len(ds.x)} samples)"
    n = cfg.n_samples or 10_000
    log(f"train: building {n} IK-labelled workspace targets (bcjax.data.build)")
    ds, summary = build(DataConfig(n=n, seed=cfg.seed, continuity_pairs=10), progress=False)
    return ds.x, ds.q, (f"bcjax.data.build(DataConfig(n={n}, seed={cfg.seed})): {len(ds.x)} solved targets "
                        "(unsolved dropped)")


def _paper_train_config(chunk: int):
    from bcjax.train import TrainConfig

    return TrainConfig(lr_schedule="constant", lr=1e-3, b1=0.9, b2=0.999, eps=1e-8, hidden=(64, 64, 64),
                       loss="mse", normalize=False, batch_size=0, log_every=chunk)


def _paper_state(robot, cfg_t, opt, seed: int):
    """A fresh TrainState (identity normalisation, as the paper's net), copied: the chunk donates its state."""
    from bcjax.model import identity_norm, init_params
    from bcjax.train import TrainState

    params = init_params(jax.random.PRNGKey(seed), cfg_t.hidden, False, identity_norm(), robot.q_min, robot.q_max)
    state = TrainState(params, opt.init(params["net"]), jnp.asarray(0, jnp.int32))  # as train(): only the net trains
    return jax.tree_util.tree_map(jnp.copy, state)


def _compiled_chunk(robot, x, q, chunk: int, seed: int):
    """(compiled chunk, state, compile seconds) of bcjax.train.make_chunk for the paper's setup."""
    from bcjax.train import make_chunk, make_optimizer

    cfg_t = _paper_train_config(chunk)
    opt = make_optimizer(cfg_t)
    state = _paper_state(robot, cfg_t, opt, seed)
    fn = make_chunk(cfg_t, robot, x.shape[0], opt)
    key = jax.random.PRNGKey(seed + 1)
    t0 = time.perf_counter()
    compiled = fn.lower(state, key, x, q).compile()
    return (lambda st, k: compiled(st, k, x, q)), state, time.perf_counter() - t0


def _torch_train(torch, x: np.ndarray, q: np.ndarray, epochs: int, device: str, seed: int,
                 budget_s: float | None) -> tuple[int, float, float, list[float]]:
    """The paper's eager PyTorch loop: (epochs run, seconds, final loss, loss every 100 epochs).

    zero_grad, forward, nn.MSELoss, backward, Adam step, full batch; the loss
    is read (``.item()``, a device sync) every 100 epochs, as the paper prints it.
    """
    from bcjax.peers import torch_mlp

    torch.manual_seed(seed)
    model = torch_mlp((64, 64, 64)).to(device)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3, betas=(0.9, 0.999), eps=1e-8)
    criterion = torch.nn.MSELoss()
    xt = torch.from_numpy(np.ascontiguousarray(x, np.float32)).to(device)
    qt = torch.from_numpy(np.ascontiguousarray(q, np.float32)).to(device)
    losses = []
    sync = torch.cuda.synchronize if device == "cuda" else (lambda: None)
    sync()
    t0 = time.perf_counter()
    done = 0
    for epoch in range(epochs):
        optimizer.zero_grad()
        loss = criterion(model(xt), qt)
        loss.backward()
        optimizer.step()
        done = epoch + 1
        if done % 100 == 0:
            losses.append(loss.item())
            if budget_s and time.perf_counter() - t0 > budget_s:
                break
    final = loss.item()
    sync()
    return done, time.perf_counter() - t0, final, losses


def bench_train(cfg: Config) -> dict:
    """The paper's training run: bcjax's compiled loop vs the paper's eager PyTorch loop."""
    robot = default_robot()
    gpu = _platform() != "cpu"
    x_np, q_np, source = _train_data(cfg)
    n = len(x_np)
    epochs = int(cfg.epochs)
    chunk = min(epochs, _size(cfg.train_chunk, cpu=1000, gpu=10_000))
    budget = cfg.train_budget_s if cfg.train_budget_s is not None else (None if gpu else 75.0)
    budget = budget or None
    res: dict[str, Any] = {
        **_common(), "n_samples": n, "data": source, "epochs": epochs, "seconds_are_for_epochs": PAPER_EPOCHS,
        "train_budget_s": budget,
        "setting": "3-64-64-64-7 ReLU MLP (PyTorch default init; bcjax.model mirrors it), no normalisation, MSE, "
        "Adam lr 1e-3 constant, betas (0.9, 0.999), eps 1e-8, full batch, float32; the same data for both",
    }

    x, q = jnp.asarray(x_np), jnp.asarray(q_np)
    log(f"train: bcjax.train.make_chunk, {n} samples, chunks of {chunk} epochs, up to {epochs} epochs")
    compiled, state, compile_s = _compiled_chunk(robot, x, q, chunk, cfg.seed)
    key = jax.random.PRNGKey(cfg.seed + 1)
    chunk_s, losses = [], []
    t_start = time.perf_counter()
    for c in range(max(1, epochs // chunk)):
        t0 = time.perf_counter()
        state, (loss, _, _) = compiled(state, jax.random.fold_in(key, c))
        jax.block_until_ready(loss)
        chunk_s.append(time.perf_counter() - t0)
        losses.append(loss)
        if budget and time.perf_counter() - t_start > budget:
            break
    losses = np.concatenate([np.asarray(v) for v in losses])  # per epoch, before its update
    bc_run = len(losses)
    bc_epoch_s = sum(chunk_s) / bc_run
    res.update(
        chunk_epochs=chunk,
        compile_s=compile_s,
        bcjax_epochs_run=bc_run,
        bcjax_extrapolated=bc_run != PAPER_EPOCHS,
        bcjax_per_epoch_ms=bc_epoch_s * 1e3,
        bcjax_chunk_s_median=statistics.median(chunk_s),
        bcjax_s=bc_epoch_s * PAPER_EPOCHS,
        bcjax_final_loss=float(losses[-1]),
    )

    torch, why = _torch_only()
    if torch is None:
        res.update(torch_s=None, speedup_vs_torch=None, torch_final_loss=None, torch_reason=why)
        return res
    use_cuda = gpu and torch.cuda.is_available()
    device = "cuda" if use_cuda else "cpu"
    t_epochs = int(cfg.torch_epochs or epochs)
    if use_cuda:
        threads = torch.get_num_threads()
        probe = None
    else:
        # As for the other peers: the faster of torch at 1 thread and at its default count, by a short probe.
        probe = {}
        for t in _thread_counts(cfg):
            torch.set_num_threads(t)
            _torch_train(torch, x_np, q_np, 10, device, cfg.seed, None)  # warm-up
            done, sec, _, _ = _torch_train(torch, x_np, q_np, 50, device, cfg.seed, None)
            probe[t] = sec / done * 1e3
            log(f"train: torch probe, {t} threads: {probe[t]:.2f} ms/epoch")
        threads = min(probe, key=probe.get)
        torch.set_num_threads(threads)
    if use_cuda:
        _torch_train(torch, x_np, q_np, 20, device, cfg.seed, None)  # warm-up: CUDA context, kernels, allocator
    log(f"train: PyTorch eager loop on {device}, {threads} threads, up to {t_epochs} epochs")
    t_run, t_sec, t_final, t_losses = _torch_train(torch, x_np, q_np, t_epochs, device, cfg.seed, budget)
    t_epoch_s = t_sec / t_run
    # Both losses at the last epoch both loops ran (torch's is read every 100 epochs; each is the loss before
    # that epoch's update): a check that the two optimise the same problem equally well, from different inits.
    common = min(bc_run, t_run)
    common = common if common == t_run else common - common % 100
    t_at = t_final if common == t_run else (t_losses[common // 100 - 1] if common >= 100 else None)
    res.update(
        torch_version=torch.__version__,
        torch_device=device,
        torch_threads=threads,
        torch_probe_ms_per_epoch_by_threads=None if probe is None else {str(k): v for k, v in probe.items()},
        torch_epochs_run=t_run,
        torch_extrapolated=t_run != PAPER_EPOCHS,
        torch_per_epoch_ms=t_epoch_s * 1e3,
        torch_s=t_epoch_s * PAPER_EPOCHS,
        torch_final_loss=t_final,
        loss_compare_epoch=common if t_at is not None else None,
        bcjax_loss_at_compare_epoch=float(losses[common - 1]) if t_at is not None else None,
        torch_loss_at_compare_epoch=t_at,
        speedup_vs_torch=t_epoch_s / bc_epoch_s,
    )
    return res


# ----------------------------------------------------------------------- policy


def _latencies_us(call: Callable[[], Any], n: int) -> np.ndarray:
    """Wall time of n back-to-back calls [us] (each call blocks until its result is ready)."""
    call()
    call()
    out = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        call()
        out[i] = time.perf_counter() - t0
    return out * 1e6


def _lat(prefix: str, us: np.ndarray) -> dict:
    return {f"{prefix}latency_us_median": float(np.median(us)), f"{prefix}latency_us_p99": float(np.quantile(us, 0.99))}


def bench_policy(cfg: Config) -> dict:
    """Policy inference: batch-1 latency and batched throughput, and the same network in PyTorch."""
    from bcjax.checkpoint import CheckpointError, Policy, load_policy
    from bcjax.model import init_params, policy

    robot = default_robot()
    cpu = _platform() == "cpu"
    batch = _size(cfg.batch, cpu=100_000, gpu=1_000_000)
    run_dir = ROOT / "runs" / "default"
    try:
        pi = load_policy(run_dir)
        source = f"bcjax.load_policy({run_dir.relative_to(ROOT)})"
    except CheckpointError:
        params = init_params(jax.random.PRNGKey(cfg.seed), q_min=robot.q_min, q_max=robot.q_max)
        pi = Policy(params=params, config={}, meta={}, path=run_dir)
        source = "fresh bcjax.model.init_params (no runs/default checkpoint), identity normalisation"
    params = pi.params
    res: dict[str, Any] = {
        **_common(), "params": source, "calls": cfg.policy_calls, "batch": batch, "repeats": cfg.repeats,
        "goal_latency_us_cpu": 50.0, "goal_throughput_per_s_cpu": 2e6,
    }
    x1 = jax.device_put(jnp.asarray([0.4, 0.0, 0.5], jnp.float32))
    x1_np = np.array([0.4, 0.0, 0.5], np.float32)

    log(f"policy: batch-1 latency, {cfg.policy_calls} calls each")
    t0 = time.perf_counter()
    jax.block_until_ready(pi(x1))
    res["compile_s"] = time.perf_counter() - t0
    res.update(_lat("", _latencies_us(lambda: jax.block_until_ready(pi(x1)), cfg.policy_calls)))
    pure = jax.jit(policy)
    res.update(_lat("pure_jit_", _latencies_us(lambda: jax.block_until_ready(pure(params, x1)), cfg.policy_calls)))
    # What a control loop does: a numpy position in, numpy joint angles out.
    res.update(_lat("numpy_", _latencies_us(lambda: np.asarray(pi(x1_np)), cfg.policy_calls)))

    log(f"policy: throughput, batch {batch}")
    lo, hi = np.array(WORKSPACE).T
    xb = jax.block_until_ready(jnp.asarray(lo + jax.random.uniform(jax.random.PRNGKey(cfg.seed), (batch, 3)) * (hi - lo),
                                           jnp.float32))
    sec, comp, qb = time_jax(pi, (xb,), cfg.repeats)
    res.update(throughput_per_s=batch / sec, throughput_compile_s=comp)
    if cpu:
        res.update(meets_goal_latency=res["latency_us_median"] <= res["goal_latency_us_cpu"],
                   meets_goal_throughput=res["throughput_per_s"] >= res["goal_throughput_per_s_cpu"])
    else:
        res.update(meets_goal_latency=None, meets_goal_throughput=None)

    torch, why = _torch_only()
    if torch is None:
        res.update(torch_latency_us_median=None, torch_throughput_per_s=None, torch_reason=why)
        return res
    from bcjax.peers import torch_policy

    net = torch_policy(params)
    xt1 = torch.from_numpy(x1_np)
    xtb = torch.from_numpy(np.array(xb))
    lat, thr = {}, {}
    with torch.no_grad():
        for t in _thread_counts(cfg):
            torch.set_num_threads(t)
            log(f"policy: PyTorch (CPU, no_grad), {t} threads")
            lat[t] = _latencies_us(lambda: net(xt1), cfg.policy_calls)
            net(xtb)  # warm-up
            thr[t] = batch / _median_time(lambda: net(xtb), cfg.repeats)
        t_lat = min(lat, key=lambda t: np.median(lat[t]))
        t_thr = max(thr, key=thr.get)
        torch.set_num_threads(t_lat)
        np_lat = _latencies_us(lambda: net(torch.from_numpy(x1_np)).numpy(), cfg.policy_calls)
        torch.set_num_threads(t_thr)
        q_torch = net(xtb).numpy()
    res.update(
        torch_version=torch.__version__,
        torch_setting="bcjax.peers.torch_policy(params): the same weights in nn.Sequential(nn.Linear, nn.ReLU, ...), "
        "the same normalisation and clamp into the limits; float32 CPU torch, torch.no_grad(), eval()",
        **_lat("torch_", lat[t_lat]),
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


# ---------------------------------------------------------------------- rollout


def _ready_commands(robot, key, batch: int) -> jax.Array:
    """Held commands near the ready pose: Q_READY + N(0, 0.1^2) rad per joint, clipped into the limits."""
    from bcjax.robot import Q_READY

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
    from bcjax.sde import SDEConfig, rollout, sde_loss

    robot = default_robot()
    cpu = _platform() == "cpu"
    batch = _size(cfg.batch, cpu=256, gpu=65_536)
    horizon = int(cfg.horizon)
    steps = batch * horizon
    k_cmd, k_noise = jax.random.split(jax.random.PRNGKey(cfg.seed))
    q_cmd = _ready_commands(robot, k_cmd, batch)
    x_target = jax.block_until_ready(fk(robot, q_cmd))
    goals = {"cpu": (150e3, 15e3), "gpu": (50e6, 12e6)}["cpu" if cpu else "gpu"]
    res: dict[str, Any] = {
        **_common(), "batch": batch, "horizon": horizon, "sigma": 0.5, "repeats": cfg.repeats,
        "setting": "held commands Q_READY + N(0, 0.1^2) rad, start at rest at the command, constraints disabled "
        "(bcjax.sde.sim_model); forward: jit(bcjax.sde.rollout(robot, q, key, sigma=0.5, horizon)).qpos; grad: "
        "jit(grad(sde_loss w.r.t. the commands)) with SDEConfig(samples=1, horizon), target fk(q)",
        "goal_steps_per_s": goals[0], "goal_grad_steps_per_s": goals[1],
    }

    log(f"rollout: bcjax.sde.rollout forward, batch {batch}, horizon {horizon}")
    fwd = jax.jit(lambda q, k, s: rollout(robot, q, k, sigma=s, horizon=horizon).qpos)
    sigma = jnp.float32(0.5)
    sec, comp, _ = time_jax(fwd, (q_cmd, k_noise, sigma), cfg.repeats)
    res.update(steps_per_s=steps / sec, compile_s=comp)

    log(f"rollout: grad of bcjax.sde.sde_loss, batch {batch}, horizon {horizon}")
    scfg = SDEConfig(samples=1, horizon=horizon, sigma=0.5)
    grad = jax.jit(jax.grad(lambda q, k: sde_loss(robot, q, x_target, k, scfg)))
    sec, comp, g = time_jax(grad, (q_cmd, k_noise), cfg.repeats)
    res.update(grad_steps_per_s=steps / sec, grad_compile_s=comp, grad_finite=bool(np.isfinite(np.asarray(g)).all()))
    res.update(meets_goal_steps=res["steps_per_s"] >= goals[0], meets_goal_grad_steps=res["grad_steps_per_s"] >= goals[1])

    # Peers: CPU MuJoCo on the same model (float64, no noise: the noise is one vector add per step).
    m = _mj_cpu_model(robot)
    d = mujoco.MjData(m)
    n_traj = min(cfg.mj_step_traj, batch)
    cmd = np.asarray(q_cmd, np.float64)
    log(f"rollout: Python mujoco.mj_step loop, {n_traj} trajectories x {horizon} steps")

    def mj_loop():
        for i in range(n_traj):
            mujoco.mj_resetData(m, d)
            d.qpos[:N_JOINTS] = cmd[i]
            d.ctrl[:] = cmd[i]
            for _ in range(horizon):
                mujoco.mj_step(m, d)

    mj_loop()
    sec = _median_time(mj_loop, min(cfg.repeats, 3))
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
        log(f"rollout: mujoco.rollout, batch {batch}, {nt} threads")
        datas = [mujoco.MjData(m) for _ in range(nt)]
        kw = {"persistent_pool": True} if nt > 1 else {}

        def mj_roll():
            return mj_rollout.rollout(m, datas if nt > 1 else datas[0], init, ctrl, **kw)

        state, _ = mj_roll()  # warm-up
        by_threads[nt] = steps / _median_time(mj_roll, min(cfg.repeats, 3))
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


# ---------------------------------------------------------------------- scaling


def _oom(e: Exception) -> bool:
    return "RESOURCE_EXHAUSTED" in str(e) or "Out of memory" in str(e) or isinstance(e, MemoryError)


def _time_budgeted(fn: Callable, args: tuple, repeats: int, budget_s: float) -> tuple[float, float]:
    """time_jax's rule within a budget: (median seconds, compile seconds).

    The warm-up call is skipped where the first (compiling) call alone took a
    quarter of the budget, and the timed repeats stop (after at least one)
    once half the budget is spent: a large batch costs two or three calls, not
    ``repeats + 2``.
    """
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first_s = time.perf_counter() - t0
    if first_s < budget_s / 4:
        jax.block_until_ready(fn(*args))
    sec = _median_time(lambda: jax.block_until_ready(fn(*args)), repeats, budget_s=budget_s / 2)
    return sec, max(first_s - sec, 0.0)


def _scaling_figure(name: str, make: Callable[[int], tuple[Callable, tuple, int]], sizes: list[int],
                    cfg: Config) -> list[dict]:
    """Per batch size: {batch, <name>_per_s, <name>_compile_s} until a size runs out of memory or over budget."""
    rows, stop = [], None
    for n in sizes:
        if stop is not None:
            rows.append({"batch": n, f"{name}_per_s": None, f"{name}_skipped": stop})
            continue
        log(f"scaling: {name}, batch {n}")
        t0 = time.perf_counter()
        try:
            fn, args, items, *extra = make(n)
            sec, comp = _time_budgeted(fn, args, min(cfg.repeats, 3), cfg.scaling_budget_s)
            row = {"batch": n, f"{name}_per_s": items / sec, f"{name}_call_s": sec, f"{name}_compile_s": comp}
            for e in extra:  # a case's own figures (a compile time measured ahead of time)
                row.update({f"{name}_{k}": v for k, v in e.items()})
        except Exception as e:  # noqa: BLE001: only out-of-memory is expected; anything else re-raises
            if not _oom(e):
                raise
            row = {"batch": n, f"{name}_per_s": None, f"{name}_error": "out of memory"}
            stop = f"batch {n} ran out of memory"
        wall = time.perf_counter() - t0
        if stop is None and wall > cfg.scaling_budget_s:
            stop = f"batch {n} took {wall:.0f} s > {cfg.scaling_budget_s:g} s"
        rows.append(row)
        args = None  # free the inputs before the next size
    return rows


def bench_scaling(cfg: Config) -> dict:
    """Throughput vs batch size (1e3 upward by 10x): IK, FK, rollout steps and training epochs."""
    from bcjax.sde import rollout

    robot = default_robot()
    cap = _size(cfg.scaling_cap, cpu=100_000, gpu=10_000_000)
    r_cap = _size(cfg.scaling_rollout_cap, cpu=10_000, gpu=1_000_000)
    sizes = [10**k for k in range(3, 13) if 10**k <= cap]
    r_sizes = [n for n in sizes if n <= r_cap] or sizes[:1]
    horizon = int(cfg.horizon)
    key = jax.random.PRNGKey(cfg.seed)

    def targets(n):
        q = sample_q(robot, key, (n,))
        return q, jax.block_until_ready(fk(robot, q))

    def ik_case(n):
        return ik_jit, (robot, targets(n)[1]), n

    fk_jit = jax.jit(fk)

    def fk_case(n):
        return fk_jit, (robot, targets(n)[0]), n

    fwd = jax.jit(lambda q, k: rollout(robot, q, k, sigma=0.5, horizon=horizon).qpos)

    def rollout_case(n):
        return fwd, (_ready_commands(robot, key, n), key), n * horizon

    def train_case(n):
        # Random configurations labelling their own hand positions: the shapes of an n-sample dataset.
        q, x = targets(n)
        compiled, state, comp = _compiled_chunk(robot, x, q, 100, cfg.seed)  # 100 epochs per call
        holder = [state]

        def run(k):
            holder[0], (loss, _, _) = compiled(holder[0], k)
            return loss

        # items: epochs; the compile is ahead of time (lower().compile()), so time_jax's compile_s is ~0.
        return run, (jax.random.PRNGKey(1),), 100, {"compile_s_aot": comp}

    figures = {
        "ik": (ik_case, sizes), "fk": (fk_case, sizes), "rollout_steps": (rollout_case, r_sizes),
        "train_epochs": (train_case, sizes),
    }
    by_size: dict[int, dict] = {n: {"batch": n} for n in sizes}
    for name, (make, sz) in figures.items():
        for row in _scaling_figure(name, make, sz, cfg):
            by_size[row["batch"]].update(row)
        for n in sizes[len(sz):]:
            by_size[n].update({f"{name}_per_s": None, f"{name}_skipped": "above the rollout cap"})
    rows = [by_size[n] for n in sizes]
    for r in rows:  # the training figure as an epoch time and samples per second
        per_s = r.pop("train_epochs_per_s", None)
        r["train_epoch_ms"] = 1e3 / per_s if per_s else None
        r["train_samples_per_s"] = per_s * r["batch"] if per_s else None
        r.pop("train_epochs_call_s", None)
        r.pop("train_epochs_compile_s", None)  # time_jax's (~0): the AOT figure is train_epochs_compile_s_aot
        if "train_epochs_compile_s_aot" in r:
            r["train_compile_s"] = r.pop("train_epochs_compile_s_aot")
        for k in [k for k in r if k.startswith("train_epochs_")]:
            r["train_" + k[len("train_epochs_"):]] = r.pop(k)
    return {
        **_common(), "sizes": sizes, "rollout_sizes": r_sizes, "horizon": horizon, "repeats": min(cfg.repeats, 3),
        "budget_s": cfg.scaling_budget_s,
        "setting": "ik: bcjax.ik_jit(robot, fk(sample_q)) default options; fk: jit(bcjax.fk); rollout: "
        "jit(bcjax.sde.rollout) of held commands near the ready pose, sigma 0.5, per step; train: the paper's "
        "net and Adam, full batch of that many (fk(q), q) pairs, compiled chunks of 100 epochs (AOT compile "
        "excluded)",
        "rows": rows,
    }


def plot_scaling(res: dict, path: Path) -> None:
    """Log-log throughput vs batch of a bench_scaling result, written atomically as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from bcjax.atomic import write_with

    series = {"IK solves/s": "ik_per_s", "FK/s": "fk_per_s", "rollout steps/s": "rollout_steps_per_s",
              "training samples x epochs/s": "train_samples_per_s"}
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    for label, k in series.items():
        pts = [(r["batch"], r[k]) for r in res["rows"] if r.get(k)]
        if pts:
            ax.plot(*zip(*pts), marker="o", label=label)
    ax.set(xscale="log", yscale="log", xlabel="batch size", ylabel="throughput [1/s]",
           title=f"bcjax scaling: {res['device']['kind']} ({res['device']['platform']})")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    try:
        write_with(path, lambda tmp: fig.savefig(tmp, format="png", dpi=120))
    finally:
        plt.close(fig)


# ---------------------------------------------------------------- registry / CLI

#: Benchmark targets: name -> bench_<name>(cfg) -> dict of figures.
TARGETS: dict[str, Callable[[Config], dict]] = {
    "fk": bench_fk,
    "ik": bench_ik,
    "train": bench_train,
    "policy": bench_policy,
    "rollout": bench_rollout,
    "scaling": bench_scaling,
}
#: Targets that ``all`` leaves out unless ``--with-scaling`` is given.
ON_REQUEST = ("scaling",)


def _clean(v):
    """JSON-safe figures: numpy scalars to Python, floats to 4 significant digits, non-finite to None."""
    if isinstance(v, dict):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        v = float(v)
        return float(f"{v:.4g}") if math.isfinite(v) else None
    return v


def _flat(d: dict, prefix: str = "") -> list[tuple[str, Any]]:
    rows = []
    for k, v in d.items():
        if isinstance(v, dict):
            rows += _flat(v, f"{prefix}{k}.")
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            for i, x in enumerate(v):
                rows += _flat(x, f"{prefix}{k}[{i}].")
        else:
            rows.append((prefix + k, v))
    return rows


def _cell(v) -> str:
    if isinstance(v, float) and abs(v) >= 1000:
        s = f"{v:,.0f}"
    elif isinstance(v, (list, tuple, bool, dict)) or v is None:
        s = json.dumps(v)
    else:
        s = str(v)
    return s.replace("|", chr(92) + "|")


def _is_rows(v) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def to_markdown(results: dict[str, dict]) -> str:
    """Markdown tables, one per target, of the (cleaned) figures; a list of rows (dicts) gets its own table."""
    dev = device_info()
    lines = [f"# bcjax benchmarks: {dev['kind']} ({dev['platform']})", "",
             f"jax {jax.__version__}; `python -m bcjax.bench`; {time.strftime('%Y-%m-%d %H:%M %Z')}.", ""]
    for name, figs in results.items():
        lines += [f"## {name}", "", "| figure | value |", "|---|---|"]
        tables = {k: v for k, v in figs.items() if _is_rows(v)}
        for k, v in _flat({k: v for k, v in figs.items() if k not in tables}):
            if k.startswith("device.") or k == "jax_version":
                continue
            lines.append(f"| {k} | {_cell(v)} |")
        lines.append("")
        for k, rows in tables.items():
            cols = list(dict.fromkeys(c for r in rows for c in r))
            lines += [f"### {name}: {k}", "", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
            lines += ["| " + " | ".join(_cell(r.get(c)) if c in r else "" for c in cols) + " |" for r in rows]
            lines.append("")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m bcjax.bench", description=__doc__.split("\n\n")[0])
    p.add_argument("what", choices=[*TARGETS, "all"], help="target to run, or all")
    for f in dataclasses.fields(Config):
        meta = f.metadata
        p.add_argument(f"--{f.name.replace('_', '-')}", dest=f.name, type=meta["type"], nargs=meta["nargs"],
                       default=f.default, help=f"{meta['help']} (default {f.default})")
    p.add_argument("--markdown", nargs="?", const="", default=None, metavar="PATH",
                   help="also write the figures as markdown to PATH (default bench/<device-name>.md); "
                   "with scaling also its plot scaling_<device-name>.png beside it")
    p.add_argument("--with-scaling", action="store_true", help="make `all` run the scaling target too")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    kw = {f.name: getattr(args, f.name) for f in dataclasses.fields(Config)}
    kw = {k: tuple(v) if isinstance(v, list) else v for k, v in kw.items()}
    cfg = Config(**kw)
    if args.what == "all":
        names = [t for t in TARGETS if t not in ON_REQUEST or args.with_scaling]
    else:
        names = [args.what]
    pressure = _cpu_pressure()
    if pressure is not None and pressure > 20:
        log(f"warning: CPU pressure {pressure:.0f}% over the last minute: other jobs share this host's cores, "
            "CPU timings (torch's at 2+ threads above all) will be low and noisy")
    results = {}
    # Anything a library prints goes to stderr: stdout carries the JSON only.
    with contextlib.redirect_stdout(sys.stderr):
        for name in names:
            t0 = time.perf_counter()
            figs = TARGETS[name](cfg)
            # The 1-minute load average as the target ends: on a shared CPU host, a load above
            # host_cpus means the timings were contended (other processes took cores).
            figs["host_load_1m"] = os.getloadavg()[0]
            figs["host_cpu_pressure_avg60"] = _cpu_pressure()
            results[name] = _clean(figs)
            log(f"{name}: done in {time.perf_counter() - t0:.1f} s")
    if args.markdown is not None:
        path = Path(args.markdown) if args.markdown else BENCH_DIR / f"{device_name()}.md"
        write_text(path, to_markdown(results))
        log(f"markdown written to {path}")
        if "scaling" in results:
            png = path.parent / f"scaling_{device_name()}.png"
            plot_scaling(results["scaling"], png)
            log(f"scaling plot written to {png}")
    out = results if args.what == "all" else results[args.what]
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
