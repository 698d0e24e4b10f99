"""The scaling target: throughput against batch size, and its log-log plot."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import jax

from bcjax._util import timing
from bcjax._util.atomic import write_with
from bcjax.bench import report
from bcjax.bench.config import Config
from bcjax.bench.fk import POSE_BYTES
from bcjax.bench.rollout import ready_commands, step_flop
from bcjax.bench.train import compiled_chunk
from bcjax.ik_solver.solve import ik_jit
from bcjax.robot.chain import default_robot, sample_q
from bcjax.robot.kinematics import fk
from bcjax.sim.dynamics import FUSE_ENV, rollout

#: Bytes an IK solve must move at least: its target in (3) and its joint angles out (7), float32.
SOLVE_BYTES = 40
#: The scaling rows' rollout figures, MJX's step as written and fused.
ROLLOUT_FIGURES = ("rollout_steps_per_s", "rollout_fused_steps_per_s")
#: FLOP of one sample in one epoch of the paper's training: forward (2 per multiply-add) and
#: backward (4 per multiply-add) through the 3-64-64-64-7 network's 8,832 multiply-adds.
TRAIN_FLOP_PER_SAMPLE = 6 * (3 * 64 + 64 * 64 + 64 * 64 + 64 * 7)


def _scaling_figure(
    name: str, make: Callable[[int], tuple[Callable, tuple, int]], sizes: list[int], cfg: Config
) -> list[dict]:
    """Per batch size: {batch, <name>_per_s, <name>_compile_s} until a size runs out of memory or over budget.

    ``make(n)`` returns (fn, args, items) and optionally a dict of the case's own figures; its
    ``compile_s_aot`` (a compile done in the set-up) is the row's compile time and not part of the budget.
    """
    rows, stop = [], None
    for n in sizes:
        if stop is not None:
            rows.append({"batch": n, f"{name}_per_s": None, f"{name}_skipped": stop})
            continue
        report.log(f"scaling: {name}, batch {n}")
        t0, aot = time.perf_counter(), 0.0
        try:
            fn, args, items, *extra = make(n)
            aot = sum(e.get("compile_s_aot", 0.0) for e in extra)  # compiled ahead of time: not the size's run
            sec, comp = timing.time_budgeted(fn, args, min(cfg.repeats, 3), cfg.scaling_budget_s)
            row = {"batch": n, f"{name}_per_s": items / sec, f"{name}_call_s": sec, f"{name}_compile_s": aot or comp}
            for e in extra:  # a case's own figures
                row.update({f"{name}_{k}": v for k, v in e.items() if k != "compile_s_aot"})
        except Exception as e:  # noqa: BLE001  (only out-of-memory is expected; anything else re-raises)
            if not timing.is_oom(e):
                raise
            row = {"batch": n, f"{name}_per_s": None, f"{name}_error": "out of memory"}
            stop = f"batch {n} ran out of memory"
        wall = time.perf_counter() - t0 - aot  # the budget is for running a size, not for compiling it
        if stop is None and wall > cfg.scaling_budget_s:
            stop = f"batch {n} took {wall:.0f} s > {cfg.scaling_budget_s:g} s"
        rows.append(row)
        args = None  # free the inputs before the next size
    return rows


def bench_scaling(cfg: Config) -> dict:
    """Throughput vs batch size (1e3 upward by 10x): IK, FK, rollout steps and training epochs."""
    robot = default_robot()
    cap = report.size(cfg.scaling_cap, cpu=100_000, gpu=10_000_000)
    r_cap = report.size(cfg.scaling_rollout_cap, cpu=10_000, gpu=1_000_000)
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
    fwd_fused = jax.jit(lambda q, k: rollout(robot, q, k, sigma=0.5, horizon=horizon).qpos)  # traced under FUSE_ENV

    def rollout_case(n):
        return fwd, (ready_commands(robot, key, n), key), n * horizon

    def rollout_fused_case(n):
        args = (ready_commands(robot, key, n), key)
        with report.environ(FUSE_ENV, "1"):  # read when the program is traced: compile it here
            t0 = time.perf_counter()
            compiled = fwd_fused.lower(*args).compile()
            comp = time.perf_counter() - t0
        return compiled, args, n * horizon, {"compile_s_aot": comp}

    def train_case(n):
        # Random configurations labelling their own hand positions: the shapes of an n-sample dataset.
        q, x = targets(n)
        compiled, state, comp = compiled_chunk(robot, x, q, 100, cfg.seed)  # 100 epochs per call
        holder = [state]

        def run(k):
            holder[0], (loss, _, _) = compiled(holder[0], k)
            return loss

        # items: epochs; the compile is ahead of time (lower().compile()), so time_jax's compile_s is ~0.
        return run, (jax.random.PRNGKey(1),), 100, {"compile_s_aot": comp}

    figures = {
        "ik": (ik_case, sizes),
        "fk": (fk_case, sizes),
        "rollout_steps": (rollout_case, r_sizes),
        **({"rollout_fused_steps": (rollout_fused_case, r_sizes)} if cfg.fused else {}),
        "train_epochs": (train_case, sizes),
    }
    by_size: dict[int, dict] = {n: {"batch": n} for n in sizes}
    for name, (make, sz) in figures.items():
        with report.environ(FUSE_ENV, "0"):  # MJX's step as written unless a case sets BCJAX_FUSE itself
            figure = _scaling_figure(name, make, sz, cfg)
        for row in figure:
            by_size[row["batch"]].update(row)
        for n in sizes[len(sz) :]:
            by_size[n].update({f"{name}_per_s": None, f"{name}_skipped": "above the rollout cap"})
    rows = [by_size[n] for n in sizes]
    known = report.fraction_of_fp32_peak(1.0, 1.0) is not None
    flop = step_flop(robot) if known and any(r.get(k) for r in rows for k in ROLLOUT_FIGURES) else None
    for r in rows:  # how far each figure is from what the device allows (None where its figures are unknown)
        for k in ROLLOUT_FIGURES:
            if r.get(k):
                r[k.replace("_steps_per_s", "_fraction_of_fp32_peak")] = (
                    report.fraction_of_fp32_peak(r[k], flop) if flop else None
                )
        if r.get("fk_per_s"):
            r["fk_fraction_of_memory_bound"] = report.fraction_of_bandwidth(r["fk_per_s"], POSE_BYTES)
        if r.get("ik_per_s"):
            r["ik_fraction_of_memory_bound"] = report.fraction_of_bandwidth(r["ik_per_s"], SOLVE_BYTES)
        if r.get("train_epochs_per_s"):
            r["train_fraction_of_fp32_peak"] = report.fraction_of_fp32_peak(
                r["train_epochs_per_s"] * r["batch"], TRAIN_FLOP_PER_SAMPLE
            )
    for r in rows:  # the training figure as an epoch time and samples per second
        per_s = r.pop("train_epochs_per_s", None)
        r["train_epoch_ms"] = 1e3 / per_s if per_s else None
        r["train_samples_per_s"] = per_s * r["batch"] if per_s else None
        r.pop("train_epochs_call_s", None)
        for k in [k for k in r if k.startswith("train_epochs_")]:
            r["train_" + k[len("train_epochs_") :]] = r.pop(k)
    return {
        **report.common(),
        "sizes": sizes,
        "rollout_sizes": r_sizes,
        "horizon": horizon,
        "repeats": min(cfg.repeats, 3),
        "budget_s": cfg.scaling_budget_s,
        "setting": "ik: bcjax.ik_jit(robot, fk(sample_q)) default options; fk: jit(bcjax.fk); rollout: "
        "jit(bcjax.sim.sde.rollout) of held commands near the ready pose, sigma 0.5, per step (rollout_fused: the "
        "same with BCJAX_FUSE=1, compile ahead of time); train: the paper's "
        "net and Adam, full batch of that many (fk(q), q) pairs, compiled chunks of 100 epochs (AOT compile "
        "excluded)",
        "bounds": f"fk and ik: the memory bound of their inputs and outputs moved once ({POSE_BYTES} and "
        f"{SOLVE_BYTES} bytes an item, at report.BANDWIDTH); train: {TRAIN_FLOP_PER_SAMPLE} FLOP a sample-epoch "
        f"at the FP32 peak (report.PEAK_FP32); rollouts: {flop} FLOP a step (bench.rollout.step_flop, the fused "
        "step's scalar arithmetic) at the FP32 peak; None on a device not in those tables",
        "rollout_step_flop": flop,
        "rows": rows,
    }


def plot_scaling(res: dict, path: Path) -> None:
    """Log-log throughput vs batch of a bench_scaling result, written atomically as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    series = {
        "IK solves/s": "ik_per_s",
        "FK/s": "fk_per_s",
        "rollout steps/s": "rollout_steps_per_s",
        "rollout steps/s, fused (BCJAX_FUSE=1)": "rollout_fused_steps_per_s",
        "training samples x epochs/s": "train_samples_per_s",
    }
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    for label, k in series.items():
        pts = [(r["batch"], r[k]) for r in res["rows"] if r.get(k)]
        if pts:
            ax.plot(*zip(*pts), marker="o", label=label)
    ax.set(
        xscale="log",
        yscale="log",
        xlabel="batch size",
        ylabel="throughput [1/s]",
        title=f"bcjax scaling: {res['device']['kind']} ({res['device']['platform']})",
    )
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    try:
        write_with(path, lambda tmp: fig.savefig(tmp, format="png", dpi=120))
    finally:
        plt.close(fig)
