"""Training on recorded-expert demonstrations: which label treatment and loss stay precise? (issue 12)

    python experiments/demonstrations.py [--n 2500] [--epochs 10000] [--only "NAME;..."]

Generates a recorded-expert file with bcjax.data.expert.record (hand down, joint 7
from a 50-value grid, first feasible; squares and random paths at z = 0.5 m;
2% of the samples with joint 7 shifted by 2 pi outside its limit), inspects
it (bcjax.data.audit), and trains the paper's network (3-64-64-64-7, Adam 1e-3,
full batch, cosine schedule) on it under each variant below, all with the
same seed and so the same held-out 10% of targets. Writes
experiments/demonstrations.md and experiments/demonstrations.json: held-out
task error |fk(pi(x)) - x| (median, p95, max [mm]) and whether the outputs
stay in the limits. Goal: median <= 0.5 mm, p95 <= 2 mm.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time

import jax
import numpy as np

import bcjax  # noqa: F401  (sets the XLA CPU flags first)
from bcjax._util import atomic
from bcjax.data import Dataset, audit, expert
from bcjax.model import policy
from bcjax.robot import default_robot, fk
from bcjax.train import TrainConfig, split, train

#: Squares in the data's plane: (side [m], yaw [deg]); centre (0.4, 0, 0.5).
SQUARES = [(0.10, 0.0), (0.15, 30.0), (0.20, 15.0)]


def square_refine(robot, params) -> dict:
    """Open-loop task error [mm] and tilt [deg] on SQUARES: the policy alone, and after refine k = 1, 2."""
    from bcjax.eval import traj
    from bcjax.ik_solver import refine, tool_tilt

    x = np.concatenate([traj.square(center=(0.4, 0.0, 0.5), side=s, yaw=np.radians(y)).x for s, y in SQUARES])
    x = x.astype(np.float32)
    q = policy(params, x)
    out = {}
    for k in (0, 1, 2, "2 axis"):
        if k == "2 axis":  # refine the 5-row task: position and the tool axis (0, 0, -1)
            qk = jax.jit(lambda x, q: refine(robot, x, q, steps=2, tool_axis=(0.0, 0.0, -1.0)))(x, q)
        else:
            qk = q if k == 0 else jax.jit(lambda x, q, k=k: refine(robot, x, q, steps=k))(x, q)
        err = np.linalg.norm(np.asarray(fk(robot, qk)) - x, axis=-1) * 1e3
        tilt = np.degrees(np.asarray(tool_tilt(robot, qk, (0.0, 0.0, -1.0))))
        out[f"k{k}"] = {
            "median_mm": float(np.median(err)),
            "max_mm": float(err.max()),
            "mean_mm": float(err.mean()),
            "tilt_max_deg": float(tilt.max()),
        }
    return out


def wrapped(robot, ds):
    """The raw labels with joint angles shifted by 2 pi into the limits where that works."""
    q = audit.wrap_into_limits(ds.q, np.asarray(robot.q_min), np.asarray(robot.q_max)).astype(np.float32)
    return Dataset(ds.x, q)


#: The paper's loop (full batch, MSE, Adam 1e-3) with the cosine decay, on which the variants differ.
PAPER = dict(loss="mse", task_weight=10.0, batch_size=0, lr=1e-3, lr_schedule="cosine")

#: name -> (label treatment, overrides of PAPER; None: PAPER + what prepare_for_training chose;
#: "default": TrainConfig's own defaults on the raw file, as `python -m bcjax.train --data FILE` runs).
VARIANTS = {
    "raw labels, mse": ("raw", dict()),
    "raw labels, task (w 10)": ("raw", dict(loss="task")),
    "raw labels, task (w 100)": ("raw", dict(loss="task", task_weight=100.0)),
    "wrapped labels, mse": ("wrapped", dict()),
    "relabel rest (axis held), mse": ("rest", dict()),
    "relabel rest (axis held), task (w 100)": ("rest", dict(loss="task", task_weight=100.0)),
    "relabel expert-seeded (axis held), mse": ("expert", dict()),
    "auto: audit.prepare_for_training": ("auto", None),
    "plain bcjax.train (its defaults, prepare on)": ("raw", "default"),
}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2500)
    ap.add_argument("--epochs", type=int, default=10_000)
    ap.add_argument("--only", default="", help="semicolon-separated variant names")
    args = ap.parse_args(argv)
    robot = default_robot()
    t0 = time.perf_counter()
    ds, info = expert.record(robot, expert.ExpertConfig(n=args.n, out_of_limit_frac=0.02))
    gen_s = time.perf_counter() - t0
    stats = expert.statistics(ds, robot)
    report = audit.inspect_dataset(ds, robot)
    print(audit.format_report(report), file=sys.stderr)
    sets = {"raw": (ds, None), "wrapped": (wrapped(robot, ds), None)}
    for mode in audit.RELABEL_MODES:
        sets[mode] = audit.relabel(robot, ds, mode=mode)
    auto_ds, auto_over, auto_notes = audit.prepare_for_training(ds, robot)
    print("\n".join(auto_notes), file=sys.stderr)
    sets["auto"] = (auto_ds, {"notes": auto_notes, "overrides": auto_over})
    rows = []
    only = [s for s in args.only.split(";") if s]
    for name, (labels, over) in VARIANTS.items():
        if only and name not in only:
            continue
        d, rel = sets[labels]
        if over == "default":
            cfg = TrainConfig(data=f"expert:{labels}", out="")  # all its defaults, 10k epochs included
        else:
            over = {**PAPER, **(rel["overrides"] if over is None else over)}
            cfg = TrainConfig(data=f"expert:{labels}", out="", epochs=args.epochs, prepare=False, **over)
        params, m = train(cfg, d, robot, save=False)
        _, va = split(d, cfg.val_frac, cfg.seed)
        q_hat = np.asarray(policy(params, va.x))
        in_limits = bool(np.all((q_hat >= np.asarray(robot.q_min)) & (q_hat <= np.asarray(robot.q_max))))
        row = {
            "variant": name,
            "labels": labels,
            "n_train": m["n_train"],
            "n_val": m["n_val"],
            "median_mm": m["val_task_err_median_mm"],
            "p95_mm": m["val_task_err_p95_mm"],
            "max_mm": m["val_task_err_max_mm"],
            "in_limits": in_limits,
            "train_s": m["train_s"],
            "relabel": rel,
            "squares": square_refine(robot, params),
        }
        print(json.dumps({k: v for k, v in row.items() if k != "relabel"}), file=sys.stderr)
        rows.append(row)
    if only:  # keep the rows of an earlier run that were not re-run
        try:
            old = json.loads(open("experiments/demonstrations.json").read())["rows"]
        except (OSError, ValueError, KeyError):
            old = []
        names = {r["variant"] for r in rows}
        rows = [r for r in old if r["variant"] not in names] + rows
        rows.sort(key=lambda r: list(VARIANTS).index(r["variant"]) if r["variant"] in VARIANTS else 99)
    out = {
        "generator": {"n": info["n"], "dropped": info["dropped"], "gen_s": gen_s, **stats},
        "inspection": report,
        "epochs": args.epochs,
        "rows": rows,
        "platform": {"jax": jax.__version__, "device": str(jax.devices()[0]), "python": platform.python_version()},
    }
    atomic.write_text("experiments/demonstrations.json", json.dumps(out, indent=1))
    lines = [
        "# Training on recorded-expert demonstrations (issue 12)",
        "",
        f"`python experiments/demonstrations.py --n {args.n} --epochs {args.epochs}` "
        f"(jax {jax.__version__}, {jax.devices()[0]}).",
        "",
        f"Data: `bcjax.data.expert.record`, {info['n']} samples in path order at z = 0.5 m, "
        f"{stats['distinct_q7']} distinct joint-7 values, {100 * stats['nn_jump_0p5_4_frac']:.2f}% of nearest "
        f"neighbours 0.5-4 rad apart, {report['out_of_limits']['count']} samples with joint 7 outside its limit "
        f"(generated in {gen_s:.0f} s). Same seed, so the same held-out 10% of targets, for every row; "
        f"the paper's network 3-64-64-64-7, {args.epochs} full-batch epochs, Adam 1e-3 with cosine decay; "
        "the plain bcjax.train row: TrainConfig's defaults (10,000 epochs, minibatches of 1024, lr 3e-3, "
        "the task loss w100, the data prepared by audit.prepare_for_training).",
        "",
        "| variant | labels | held-out median [mm] | p95 [mm] | max [mm] | in limits | train [s] |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['variant']} | {r['labels']} | {r['median_mm']:.3f} | {r['p95_mm']:.3f} | "
            f"{r['max_mm']:.2f} | {r['in_limits']} | {r['train_s']:.0f} |"
        )
    lines += [
        "",
        "Goal: median <= 0.5 mm, p95 <= 2 mm, outputs in limits.",
        "",
        "## Refinement on squares in the data's plane",
        "",
        "Squares (side, yaw) = " + ", ".join(f"({s_} m, {y} deg)" for s_, y in SQUARES) + ", centre "
        "(0.4, 0, 0.5) m, 401 points each; open-loop |fk(q) - x| of the policy alone (k = 0) and after "
        "`bcjax.refine(robot, x, q, steps=k)`; tilt = angle of the hand z axis from (0, 0, -1).",
        "",
        "| variant | k | median [mm] | mean [mm] | max [mm] | tilt max [deg] |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        for k, v in r.get("squares", {}).items():
            lines.append(
                f"| {r['variant']} | {k[1:]} | {v['median_mm']:.5f} | {v['mean_mm']:.5f} | "
                f"{v['max_mm']:.5f} | {v['tilt_max_deg']:.3f} |"
            )
    lines += ["", "Goal: k = 2, median <= 0.01 mm, max <= 0.1 mm.", ""]
    atomic.write_text("experiments/demonstrations.md", "\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
