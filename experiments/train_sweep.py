"""Which training settings reach the issue's accuracy goals? (issue 4)

    python experiments/train_sweep.py [--data data/default.npz] [--epochs 10000]
        [--only NAME,...]

Trains each variant below on the same dataset and split, and writes
experiments/train_sweep.md: held-out joint MSE and task-space error (median,
p95) with the training time. Goals: joint MSE <= 1e-5 rad^2, median <= 1 mm,
p95 <= 2.5 mm with the paper's network; median <= 0.3 mm with a larger
network or the task-space loss.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys

import jax

import bcjax  # noqa: F401
from bcjax._util import atomic
from bcjax.data import load_dataset
from bcjax.train import TrainConfig, train

VARIANTS = {
    "paper (constant lr)": dict(lr_schedule="constant"),
    "paper + cosine": dict(),
    "cosine, lr 3e-3": dict(lr=3e-3),
    "task loss (w 10)": dict(loss="task"),
    "task loss (w 100)": dict(loss="task", task_weight=100.0),
    "task loss (w 100), lr 3e-3": dict(loss="task", task_weight=100.0, lr=3e-3),
    "nll": dict(loss="nll"),
    "no normalisation": dict(normalize=False),
    "256x3": dict(hidden=(256, 256, 256)),
    "256x3, task (w 100)": dict(hidden=(256, 256, 256), loss="task", task_weight=100.0),
}


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", default="data/default.npz")
    p.add_argument("--epochs", type=int, default=10_000)
    p.add_argument("--only", default="", help="comma-separated variant names")
    p.add_argument("--out", default="experiments/train_sweep.md")
    a = p.parse_args(argv)
    ds = load_dataset(a.data)
    names = [n for n in VARIANTS if not a.only or n in a.only.split(",")]
    rows = []
    for name in names:
        cfg = TrainConfig(data=a.data, epochs=a.epochs, **VARIANTS[name])
        _, m = train(cfg, ds=ds, save=False)
        rows.append((name, cfg, m))
        print(name, json.dumps(m), file=sys.stderr, flush=True)
    dev = jax.devices()[0]
    lines = [
        "# Training sweep",
        "",
        f"`python experiments/train_sweep.py --epochs {a.epochs}` on {dev.device_kind} ({dev.platform}), "
        f"jax {jax.__version__}, host {platform.node()}; dataset {a.data} ({len(ds.x)} samples, 10% held out); "
        "full batch, Adam (0.9, 0.999, 1e-8), lr 1e-3 unless noted, cosine decay to 1% unless noted.",
        "",
        "| variant | hidden | loss | val joint MSE [rad^2] | task err median [mm] | p95 [mm] | max [mm] | train [s] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, cfg, m in rows:
        lines.append(
            f"| {name} | {'x'.join(map(str, cfg.hidden))} | {cfg.loss} | {m['val_joint_mse']:.2e} | "
            f"{m['val_task_err_median_mm']:.3f} | {m['val_task_err_p95_mm']:.3f} | {m['val_task_err_max_mm']:.3f} | "
            f"{m['train_s']:.1f} |"
        )
    atomic.write_text(a.out, "\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
