"""The paper's evaluation in one command: squares, a circle, random and freehand paths.

    python experiments/paper_eval.py [--checkpoint runs/default] [--sigma 1.0]
        [--noise-seeds 3] [--out experiments/paper_eval.md]

Cases (bcjax.eval.traj, centre (0.4, 0, 0.5) m, 0.1 m/s):

- SquareTraj of side 0.1, 0.2 and 0.3 m at yaw 0, 30 and 45 degrees, and a
  0.2 m square tilted 20 degrees out of the horizontal plane (100 points a side);
- a circle of radius 0.1 m (400 points);
- two random splines (seeds 0 and 1, 500 points);
- the bundled freehand drawing experiments/freehand_example.csv.

Each case runs ``bcjax.eval`` in closed loop with sigma 0 (which also gives
the open-loop figures) and writes its metrics, arrays and plots to
``<checkpoint>/eval/paper/<case>/`` (``--eval-dir``); then closed loop again with SDE noise
``--sigma`` for ``--noise-seeds`` seeds (figures averaged over the seeds);
then the traditional baseline ``bcjax.eval.baseline.ik_baseline``: bcjax.ik solving
each waypoint on its own, against the policy. The table goes to ``--out``
and all figures to ``<checkpoint>/eval/paper/summary.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import math
import os
import platform
import re
import shlex
import sys
import time
from pathlib import Path

import jax
import numpy as np

import bcjax  # noqa: F401, I001  (first: sets the fast XLA CPU flags before JAX starts)
from bcjax import eval as ev
from bcjax._util import atomic
from bcjax.eval.baseline import ik_baseline
from bcjax.model.checkpoint import CheckpointError, load_policy
from bcjax.robot import default_robot

HERE = Path(__file__).resolve().parent
FREEHAND = HERE / "freehand_example.csv"


def cases() -> list[tuple[str, dict]]:
    """(name, EvalConfig fields) of every case; angles in radians."""
    out = []
    for yaw in (0, 30, 45):
        for side in (0.1, 0.2, 0.3):
            out.append((f"square {side:g} m, yaw {yaw}", dict(traj="square", size=side, yaw=math.radians(yaw))))
    out.append(("square 0.2 m, tilt 20", dict(traj="square", size=0.2, tilt=math.radians(20))))
    out.append(("circle r 0.1 m", dict(traj="circle", radius=0.1)))
    for seed in (0, 1):
        out.append((f"random, seed {seed}", dict(traj="random", seed=seed)))
    out.append(("freehand example", dict(traj="freehand", file=str(FREEHAND))))
    return out


def slug(name: str) -> str:
    """A directory name for a case: 'square 0.1 m, yaw 30' -> 'square_0.1m_yaw_30'."""
    return re.sub(r"[^A-Za-z0-9.]+", "_", name.replace(" m", "m")).strip("_")


def machine() -> str:
    """CPU model, cores, the JAX device and versions of this machine."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    dev = jax.devices()[0]
    load = (
        f" (load average {os.getloadavg()[0]:.1f}: timings are noisy when others share the machine)"
        if hasattr(os, "getloadavg")
        else ""
    )
    return (
        f"{cpu}, {os.cpu_count()} cores{load}; JAX {jax.__version__} on {dev.platform} ({dev.device_kind}); "
        f"Python {platform.python_version()}; XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}"
    )


def run_case(name: str, fields: dict, args, robot, policy) -> dict:
    """Closed loop sigma 0 (written), noisy closed loop (seeds), and the IK baseline of one case."""
    out = Path(args.eval_dir) / slug(name)
    cfg = ev.EvalConfig(
        checkpoint=args.checkpoint, out=str(out), closed_loop=True, sigma=0.0, overwrite=True, **fields
    )  # the study regenerates its own record
    t0 = time.perf_counter()
    metrics, arrays, _ = ev.run(cfg, robot, policy)
    noisy = []
    for k in range(args.noise_seeds):
        m, _ = ev.evaluate(
            dataclasses.replace(cfg, sigma=args.sigma, seed=cfg.seed + 1000 + k, plots=False), robot, policy
        )
        noisy.append(m)
    baseline = ik_baseline(robot, arrays["x_ref"], policy, repeats=args.repeats)
    row = {
        "case": name,
        "out": str(out),
        "metrics": metrics,
        "noisy": {
            "sigma": args.sigma,
            "seeds": args.noise_seeds,
            "sim_err_mean_mm": float(np.mean([m["sim_err_mean_mm"] for m in noisy])) if noisy else None,
            "sim_err_max_mm": float(np.mean([m["sim_err_max_mm"] for m in noisy])) if noisy else None,
        },
        "baseline": baseline,
        "case_s": time.perf_counter() - t0,
    }
    print(
        f"{name}: open {metrics['task_err_mean_mm']:.2f}/{metrics['task_err_max_mm']:.2f} mm, closed "
        f"{metrics['sim_err_mean_mm']:.2f}/{metrics['sim_err_max_mm']:.2f} mm, "
        f"noisy {row['noisy']['sim_err_mean_mm'] or float('nan'):.2f} mm; IK {baseline['ik_us_per_waypoint_batched']:.1f} us/wp, "
        f"policy {baseline['policy_us_per_waypoint_batched']:.2f} us/wp ({row['case_s']:.1f} s)",
        flush=True,
    )
    return row


def _f(v, fmt: str) -> str:
    return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)


def markdown(rows: list[dict], failed: list[tuple[str, str]], args, policy, command: str, total_s: float) -> str:
    """The report: header (checkpoint, machine, command), the table, notes and warnings."""
    cfgd, meta = policy.config, policy.meta
    train = (
        f"hidden {tuple(cfgd.get('hidden', ()))}, loss {cfgd.get('loss')}, lam {cfgd.get('lam')}, "
        f"{meta.get('epochs_done')} epochs, dataset sha256 {str(meta.get('dataset_sha256', ''))[:12]}"
    )
    s = args.sigma
    lines = [
        "# Paper evaluation: tracking of reference paths, policy vs IK per waypoint",
        "",
        f"- Command: `{command}`",
        f"- Checkpoint: `{args.checkpoint}` ({train})",
        f"- Machine: {machine()}",
        f"- Made: {datetime.datetime.now().astimezone().isoformat(timespec='seconds')}, in {total_s:.0f} s; "
        f"per-case metrics, arrays and plots in `{args.eval_dir}/<case>/`",
        "",
        f"| case | T | open loop mean / max [mm] | closed loop sigma 0 mean / max [mm] "
        f"| closed loop sigma {s:g} mean / max [mm] | joint MSE [rad^2] | max joint step [rad] "
        f"| IK per waypoint: err mean / max [mm] | IK [us/waypoint] batched / single "
        f"| policy: err mean / max [mm] | policy [us/waypoint] batched / single | warnings |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        m, n, b = r["metrics"], r["noisy"], r["baseline"]
        lines.append(
            f"| {r['case']} | {m['n_points']} "
            f"| {m['task_err_mean_mm']:.2f} / {m['task_err_max_mm']:.2f} "
            f"| {m['sim_err_mean_mm']:.2f} / {m['sim_err_max_mm']:.2f} "
            f"| {_f(n['sim_err_mean_mm'], '.2f')} / {_f(n['sim_err_max_mm'], '.2f')} "
            f"| {m['joint_mse']:.2e} | {m['max_joint_step_rad']:.4f} "
            f"| {b['ik_err_mean_mm']:.4f} / {b['ik_err_max_mm']:.4f} "
            f"| {b['ik_us_per_waypoint_batched']:.1f} / {b['ik_us_per_waypoint_single']:.0f} "
            f"| {b['policy_err_mean_mm']:.2f} / {b['policy_err_max_mm']:.2f} "
            f"| {b['policy_us_per_waypoint_batched']:.3f} / {b['policy_us_per_waypoint_single']:.0f} "
            f"| {len(m['warnings'])} |"
        )
    for name, msg in failed:
        lines.append(f"| {name} | failed: {msg} |" + " |" * 10)
    lines += [
        "",
        "How to read it:",
        "",
        "- Open loop: |fk(pi(x_ref)) - x_ref| at every waypoint. Closed loop: the MJX Panda's position servos "
        "track pi(x_ref) interpolated onto the 2 ms simulation grid at the path's timing (0.1 m/s), from rest at "
        "the first command, without gravity compensation; the error is |fk(q_sim(t)) - x_ref(t)|. "
        f"Noisy closed loop: SDE noise sigma {s:g} rad/s/sqrt(s) on the joint velocities, figures averaged over "
        f"{args.noise_seeds} seeds.",
        "- Joint MSE: mean over all T x 7 elements of (pi(x_ref) - q_ref)^2, q_ref from bcjax.ik warm-started "
        "along the path from the rest posture (the dataset's branch). Max joint step: the largest change of one "
        "predicted joint between consecutive waypoints.",
        "- Baseline: bcjax.ik with its default options (rest-posture seed, up to 4 random restarts) solving each "
        "waypoint on its own, jitted, compile excluded, median of "
        f"{args.repeats} calls. Batched: the whole path in one call, time divided by the (padded) batch; single: "
        "one waypoint per call (latency, median over the first 32). The policy is timed the same way.",
        "",
    ]
    warned = [(r["case"], w) for r in rows for w in r["metrics"]["warnings"]]
    if warned:
        lines += ["Warnings:", ""] + [f"- {c}: {w}" for c, w in warned] + [""]
    return "\n".join(lines)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(prog="python experiments/paper_eval.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", default="runs/default", help="trained checkpoint directory")
    p.add_argument("--sigma", type=float, default=1.0, help="SDE noise of the noisy closed loop [rad/s/sqrt(s)]")
    p.add_argument("--noise-seeds", type=int, default=3, help="noisy closed-loop runs per case (0: none)")
    p.add_argument("--repeats", type=int, default=5, help="timed calls per baseline figure")
    p.add_argument("--out", default=str(HERE / "paper_eval.md"), help="the markdown report")
    p.add_argument(
        "--eval-dir", default=None, help="per-case outputs and summary.json (default <checkpoint>/eval/paper)"
    )
    args = p.parse_args(argv)
    if args.eval_dir is None:
        args.eval_dir = str(Path(args.checkpoint) / "eval" / "paper")
    command = shlex.join(["python", "experiments/paper_eval.py", *(sys.argv[1:] if argv is None else argv)])
    try:
        policy = load_policy(args.checkpoint)
    except CheckpointError as e:
        raise SystemExit(f"error: {e}") from None
    robot = default_robot()
    t0 = time.perf_counter()
    rows, failed = [], []
    for name, fields in cases():
        try:
            rows.append(run_case(name, fields, args, robot, policy))
        except (ValueError, FileNotFoundError) as e:
            print(f"{name}: failed: {e}", file=sys.stderr)
            failed.append((name, str(e)))
    total = time.perf_counter() - t0
    report = markdown(rows, failed, args, policy, command, total)
    atomic.write_json(
        Path(args.eval_dir) / "summary.json",
        {"command": command, "machine": machine(), "rows": rows, "failed": failed, "total_s": total},
    )
    atomic.write_text(args.out, report)
    print(f"wrote {args.out} ({total:.0f} s)")


if __name__ == "__main__":
    main()
