"""Throughput benchmarks and peer comparisons: ``python -m bcjax.bench <what>``.

Prints ONE JSON object of figures to stdout (progress goes to stderr); with
``what = all`` the object is keyed by target. ``--markdown [PATH]`` also writes
the figures as markdown tables (default ``bench/<device-name>.md``, the file
``make bench`` keeps per machine).

Timing rules, the same for every target: the first call traces and compiles
(``compile_s`` is its time less one steady call), a second call is a warm-up
that is not counted, then ``repeats`` calls are timed with
``block_until_ready``; the figure is the median. Peers (pytorch-kinematics on CPU torch, CPU MuJoCo) get a warm-up call
too. Rates are items per second at the reported batch size.

Targets (each a ``bench_<name>(cfg) -> dict``, listed in ``TARGETS``; adding
one is a function plus a line there):

* ``fk``: bcjax.fk (chain FK on the MJX model), bcjax.fk_mjx (the full
  mjx.kinematics path), pytorch-kinematics FK and a Python loop of CPU
  ``mujoco.mj_kinematics``, with the largest position difference to each peer.
* ``ik``: bcjax.ik_jit with default options on targets from fk of random
  in-limit configurations and on workspace-uniform targets, and
  pytorch-kinematics' ``PseudoInverseIK`` on a subset of the same random
  configurations (full poses), its success judged by our own position check.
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
from bcjax.robot import N_JOINTS, default_robot, fk, fk_mjx, sample_q

BENCH_DIR = Path(__file__).resolve().parent.parent / "bench"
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
    torch_threads: int | None = _opt(None, "torch intra-op threads for the peers (None: torch's default)", type=int)
    pk_budget_s: float = _opt(10.0, "time budget of the timed pytorch-kinematics IK repeats per setting [s]")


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


def _torch(cfg: Config):
    """(torch, None) or (None, reason) where torch or pytorch-kinematics is missing.

    On an oversubscribed CPU host torch's OpenMP threads degrade far more than
    JAX's (pk IK measured 10x slower at 2 threads with other jobs running, vs
    about 1.5x at 1 thread); ``--torch-threads`` pins the count.
    """
    try:
        import pytorch_kinematics  # noqa: F401
        import torch
    except Exception as e:  # ImportError, or a broken install
        return None, f"pytorch-kinematics unavailable: {type(e).__name__}: {e}"
    if cfg.torch_threads is not None:
        torch.set_num_threads(cfg.torch_threads)
    return torch, None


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

    torch, why = _torch(cfg)
    pk_batch = min(batch, _size(cfg.pk_fk_batch, cpu=200_000, gpu=200_000))
    if torch is None:
        res.update(pk_fk_batch=None, pk_fk_per_s=None, speedup_vs_pytorch_kinematics=None,
                   max_abs_diff_vs_pk_m=None, pk_reason=why)
    else:
        from bcjax.peers import pk_chain

        log(f"fk: pytorch-kinematics, batch {pk_batch}, torch threads {torch.get_num_threads()}")
        chain = pk_chain(torch.float32, "cpu")
        qt = torch.from_numpy(np.array(q[:pk_batch], np.float32))

        def pk_fk():
            with torch.no_grad():
                return chain.forward_kinematics(qt).get_matrix()[:, :3, 3]

        xp = pk_fk()  # warm-up
        sec = _median_time(pk_fk, cfg.repeats)
        res.update(
            pk_fk_batch=pk_batch,
            pk_fk_per_s=pk_batch / sec,
            max_abs_diff_vs_pk_m=float(np.max(np.abs(xp.numpy() - x[:pk_batch]))),
            torch_version=torch.__version__,
            torch_threads=torch.get_num_threads(),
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


def _ik_figures(robot, x_target, cfg: Config) -> dict:
    """Time bcjax.ik_jit (default options) and check its answers independently."""
    sec, comp, r = time_jax(ik_jit, (robot, x_target), cfg.repeats)
    q = np.asarray(r.q)
    # Our own check, not the solver's flag: fk of the returned q, and the limits.
    err = np.linalg.norm(np.asarray(fk(robot, r.q)) - np.asarray(x_target), axis=-1)
    in_lim = np.all((q >= np.asarray(robot.q_min)) & (q <= np.asarray(robot.q_max)), axis=-1)
    ok = (err <= cfg.tol_m) & in_lim
    n = x_target.shape[0]
    return {
        "per_s": n / sec,
        "compile_s": comp,
        "success_rate": float(ok.mean()),
        "err_median_m": float(np.median(err)),
        "err_p99_m": float(np.quantile(err, 0.99)),
        "err_max_m": float(err.max()),
        "in_limits_rate": float(in_lim.mean()),
        "converged_flag_rate": float(np.asarray(r.converged).mean()),
        "err_field_max_diff_m": float(np.max(np.abs(np.asarray(r.err) - err))),
    }


def _pk_ik(torch, q_sub: np.ndarray, x_sub: np.ndarray, robot, cfg: Config, retries: int) -> dict:
    """pytorch-kinematics PseudoInverseIK on full poses of the configurations q_sub."""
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
        "ik_setting": "bcjax.ik_jit(robot, x) with default options (iters 40, restarts 4, k_null 0.2, lam_min 1e-3, "
        "max_step 0.4, tol 1e-4, seeds at the ready pose); success = |bcjax.fk(q) - x| <= tol_m and q in limits",
        "workspace_m": {"x": WORKSPACE[0], "y": WORKSPACE[1], "z": WORKSPACE[2]},
    }

    log(f"ik: random-configuration targets, batch {batch}")
    f = _ik_figures(robot, x_rand, cfg)
    res.update(ik_per_s=f.pop("per_s"), compile_s=f.pop("compile_s"), **f)
    log(f"ik: workspace-uniform targets, batch {batch}")
    f = _ik_figures(robot, x_ws, cfg)
    f.pop("compile_s")  # same shapes and options: the compiled executable is reused
    res.update(ws_ik_per_s=f.pop("per_s"), **{f"ws_{k}": v for k, v in f.items()})

    torch, why = _torch(cfg)
    if torch is None:
        res.update(pk_ik_n=None, pk_ik_per_s=None, pk_success_rate=None, speedup_vs_pytorch_kinematics=None,
                   pk_setting=None, pk_reason=why)
        return res
    n = min(cfg.pk_ik_n, batch)
    q_sub, x_sub = np.asarray(q_true[:n]), np.asarray(x_rand[:n])
    runs = []
    for r in cfg.pk_retries:
        log(f"ik: pytorch-kinematics PseudoInverseIK, {n} targets, num_retries {r}")
        runs.append(_pk_ik(torch, q_sub, x_sub, robot, cfg, r))
    for p in runs:
        p["speedup_vs_pytorch_kinematics"] = res["ik_per_s"] / p["pk_ik_per_s"]
    # Headline: the pk setting whose success is closest to ours; all are in pk_runs.
    head = min(runs, key=lambda p: abs(p["pk_success_rate"] - res["success_rate"]))
    res.update(
        pk_ik_n=n,
        torch_threads=torch.get_num_threads(),
        pk_ik_per_s=head["pk_ik_per_s"],
        pk_success_rate=head["pk_success_rate"],
        pk_num_retries=head["num_retries"],
        pk_setting=head["pk_setting"],
        speedup_vs_pytorch_kinematics=head["speedup_vs_pytorch_kinematics"],
        pk_runs=[{k: v for k, v in p.items() if k != "pk_setting"} for p in runs],
    )
    return res


# ---------------------------------------------------------------- registry / CLI

#: Benchmark targets: name -> bench_<name>(cfg) -> dict of figures.
TARGETS: dict[str, Callable[[Config], dict]] = {
    "fk": bench_fk,
    "ik": bench_ik,
}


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


def to_markdown(results: dict[str, dict]) -> str:
    """Markdown tables, one per target, of the (cleaned) figures."""
    dev = device_info()
    lines = [f"# bcjax benchmarks: {dev['kind']} ({dev['platform']})", "",
             f"jax {jax.__version__}; `python -m bcjax.bench`; {time.strftime('%Y-%m-%d %H:%M %Z')}.", ""]
    for name, figs in results.items():
        lines += [f"## {name}", "", "| figure | value |", "|---|---|"]
        for k, v in _flat(figs):
            if k.startswith("device.") or k == "jax_version":
                continue
            if isinstance(v, float) and abs(v) >= 1000:
                s = f"{v:,.0f}"
            elif isinstance(v, (list, tuple, bool)) or v is None:
                s = json.dumps(v)
            else:
                s = str(v)
            lines.append(f"| {k} | {s.replace('|', chr(92) + '|')} |")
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
                   help="also write the figures as markdown to PATH (default bench/<device-name>.md)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    kw = {f.name: getattr(args, f.name) for f in dataclasses.fields(Config)}
    if isinstance(kw["pk_retries"], list):
        kw["pk_retries"] = tuple(kw["pk_retries"])
    cfg = Config(**kw)
    names = list(TARGETS) if args.what == "all" else [args.what]
    pressure = _cpu_pressure()
    if pressure is not None and pressure > 20:
        log(f"warning: CPU pressure {pressure:.0f}% over the last minute: other jobs share this host's cores, "
            "CPU timings (torch's above all) will be low and noisy")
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
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(to_markdown(results))
        log(f"markdown written to {path}")
    out = results if args.what == "all" else results[args.what]
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
