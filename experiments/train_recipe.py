"""Which recipe brings the paper's network under 0.8 mm within five minutes of this 2-core CPU? (issue 12, item 5)

    python experiments/train_recipe.py [--only NAME,...] [--tag train_recipe]

Each variant trains the paper-sized network (3-64-64-64-7, ReLU, Adam) on an
expert dataset of its own size (bcjax.data, position-only IK labels, the default
workspace, seed 0) and is scored on one common test set (2,000 targets of
another seed, labelled by the same IK): task error |fk(pi(x)) - x| [mm] median,
p95 and max. The cost column is the work of the run in sample-passes
(training samples x epochs), the unit in which a CPU run's time scales: the
default recipe (10k samples, 10k epochs) is 9e7 sample-passes and takes about
2 min on this project's 2-core machine, so a five-minute `make train` affords
about 2.5e8 with its data. Stages run one after the other, each from the last
one's parameters with a fresh optimizer (bcjax.train --init-from).

Writes experiments/TAG.md and TAG.json: the variants run replace their rows there, the other
rows stay, each with the run (command, device) that measured it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import shlex
import sys
import tempfile
import time
from pathlib import Path

import jax

import bcjax  # noqa: F401  (XLA flags before jax)
from bcjax._util import atomic
from bcjax.data import DataConfig, build
from bcjax.robot import default_robot
from bcjax.train import TrainConfig, evaluate, train

HERE = Path(__file__).resolve().parent
#: The paper's loop (full batch, MSE, lr 1e-3), with the cosine decay: what a variant changes is written out.
PAPER = dict(loss="mse", batch_size=0, lr=1e-3, lr_schedule="cosine", epochs=10_000)
TASK = dict(loss="task", task_weight=100.0, lr=3e-3)

#: name -> (dataset size, [stage overrides of PAPER, ...]). bcjax's default recipe (TrainConfig's
#: defaults) is "task w100, batch 1024, 10k epochs".
VARIANTS = {
    "mse, cosine (the previous default)": (10_000, [dict()]),
    "mse, constant lr": (10_000, [dict(lr_schedule="constant")]),
    "task w100, lr 3e-3": (10_000, [TASK]),
    "position, lr 3e-3": (10_000, [dict(loss="position", lr=3e-3)]),
    "mse 5k -> position 5k": (10_000, [dict(epochs=5_000), dict(epochs=5_000, loss="position")]),
    "task w100, 25k epochs": (10_000, [dict(TASK, epochs=25_000)]),
    "30k data, task w100, 8k epochs": (30_000, [dict(TASK, epochs=8_000)]),
    "30k data, mse 4k -> position 4k": (30_000, [dict(epochs=4_000), dict(epochs=4_000, loss="position")]),
    "100k data, task w100, 2.5k epochs": (100_000, [dict(TASK, epochs=2_500)]),
    "10k data, task w100, batch 1024, 2.5k epochs": (10_000, [dict(TASK, batch_size=1024, epochs=2_500)]),
    "30k data, task w100, batch 4096, 8k epochs": (30_000, [dict(TASK, batch_size=4096, epochs=8_000)]),
    # The affordable region on a 2-core CPU: minibatches of the default-sized dataset.
    "task w100, batch 1024, 5k epochs": (10_000, [dict(TASK, batch_size=1024, epochs=5_000)]),
    "task w100, batch 1024, 10k epochs": (10_000, [dict(TASK, batch_size=1024, epochs=10_000)]),
    "task w100, batch 1024, 5k epochs, lr 1e-3": (10_000, [dict(TASK, batch_size=1024, epochs=5_000, lr=1e-3)]),
    "task w1000, batch 1024, 5k epochs": (10_000, [dict(TASK, batch_size=1024, epochs=5_000, task_weight=1000.0)]),
    "mse, batch 1024, 5k epochs, lr 3e-3": (10_000, [dict(batch_size=1024, epochs=5_000, lr=3e-3)]),
    "mse, batch 1024, 10k epochs, lr 3e-3": (10_000, [dict(batch_size=1024, epochs=10_000, lr=3e-3)]),
    "position, batch 1024, 5k epochs, lr 3e-3": (
        10_000,
        [dict(loss="position", batch_size=1024, epochs=5_000, lr=3e-3)],
    ),
    "task w100, batch 512, 3k epochs": (10_000, [dict(TASK, batch_size=512, epochs=3_000)]),
    "task w100, batch 256, 2k epochs": (10_000, [dict(TASK, batch_size=256, epochs=2_000)]),
    "20k data, task w100, batch 1024, 4k epochs": (20_000, [dict(TASK, batch_size=1024, epochs=4_000)]),
    "20k data, task w100, batch 2048, 5k epochs": (20_000, [dict(TASK, batch_size=2048, epochs=5_000)]),
}


def run_variant(name: str, robot, datasets: dict, test, tmp: Path, scale: float = 1.0) -> dict:
    n, stages = VARIANTS[name]
    ds = datasets[n]
    t0, init, work = time.perf_counter(), "", 0
    for i, over in enumerate(stages):
        cfg = TrainConfig(
            **{
                "out": str(tmp / f"{abs(hash(name))}_{i}"),
                "init_from": init,
                "prepare": False,
                "save_every_s": 0.0,
                "save_every_frac": 0.0,
                **PAPER,
                **over,
            }
        )
        cfg = dataclasses.replace(cfg, epochs=max(1, int(cfg.epochs * scale)))
        params, _ = train(cfg, ds=ds, robot=robot)
        init = cfg.out
        work += int(len(ds.x) * (1 - cfg.val_frac)) * cfg.epochs
    m = evaluate(robot, params, test)
    return {
        "name": name,
        "n": n,
        "stages": stages,
        "sample_passes": work,
        "train_s": time.perf_counter() - t0,
        **{k: m[f"val_task_err_{k}_mm"] for k in ("median", "p95", "max")},
    }


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--only", default="", help="variant names separated by semicolons")
    p.add_argument(
        "--scale",
        type=float,
        default=1.0,
        help="multiply every stage's epochs (a smoke run: 0.01, with a --tag of its own)",
    )
    p.add_argument(
        "--tag",
        default="train_recipe",
        help="output names: experiments/TAG.md, .json (rows of variants not run are kept)",
    )
    a = p.parse_args(argv)
    names = [n for n in VARIANTS if not a.only or n in a.only.split(";")]
    robot = default_robot()
    datasets = {
        n: build(DataConfig(n=n, seed=0), robot, progress=False)[0] for n in sorted({VARIANTS[k][0] for k in names})
    }
    test = build(DataConfig(n=2_000, seed=99), robot, progress=False)[0]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            rows.append(run_variant(name, robot, datasets, test, Path(tmp), a.scale))
            print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
            write(a, rows)


def write(a, rows) -> None:
    """experiments/TAG.md and .json: this call's rows replace those of the same variants; the others are kept."""
    dev = jax.devices()[0]
    file = HERE / f"{a.tag}.json"
    old = json.loads(file.read_text()) if file.exists() else {"rows": []}
    names = {r["name"] for r in rows}
    kept = [r for r in old["rows"] if r["name"] not in names]
    runs = {k: v for k, v in old.get("runs", {}).items() if any(r.get("run") == k for r in kept)}
    label = next(c for c in "abcdefghijklmnopqrstuvwxyz" if c not in runs)
    runs[label] = {
        "command": shlex.join(["python", "experiments/train_recipe.py", *sys.argv[1:]]),
        "device": f"{dev.device_kind} ({dev.platform})",
        "jax": jax.__version__,
        "host": platform.node(),
    }
    order = {n: i for i, n in enumerate(VARIANTS)}
    every = sorted(kept + [{**r, "run": label} for r in rows], key=lambda r: order.get(r["name"], len(order)))
    atomic.write_text(HERE / f"{a.tag}.md", report(runs, every))
    atomic.write_json(file, {"runs": runs, "rows": every})


def report(runs: dict, rows: list) -> str:
    """The markdown table of rows (each naming its run, a key of runs) and the list of runs."""
    lines = [
        "# Training recipes for the paper's network (issue 12, item 5)",
        "",
        'Made by `python experiments/train_recipe.py [--only "NAME;..."]`: each call trains the variants it names '
        "(every variant without --only) and replaces their rows here, keeping the others; a row's run is the call "
        "(below) that measured it, so compare train [s] only within a run. Network 3-64-64-64-7 (ReLU), Adam, MSE "
        "at lr 1e-3 with a cosine decay to 1% over 10k epochs, full batch, unless noted; 10% of each dataset held "
        "out by training; scored on one common test set of 2,000 IK-labelled targets (seed 99). Goal: median <= "
        "0.8 mm, p95 <= 2 mm, within about 2.5e8 sample-passes (five minutes of this project's 2-core CPU).",
        "",
        "| variant | data | sample-passes | median [mm] | p95 [mm] | max [mm] | train [s] | run |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['name']} | {r['n']} | {r['sample_passes']:.2e} | {r['median']:.3f} | {r['p95']:.3f} | "
            f"{r['max']:.3f} | {r['train_s']:.1f} | {r.get('run', '')} |"
        )
    lines += ["", "Runs:", ""]
    for k, run in runs.items():
        lines.append(
            f"- {k}: `{run['command']}` on {run['device']}, jax {run['jax']}, host {run['host']}."
            + (f" {run['note']}" if run.get("note") else "")
        )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
