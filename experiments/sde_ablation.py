"""Does the diffusion-SDE regulariser buy closed-loop accuracy? (issue 5)

    python experiments/sde_ablation.py [--base runs/default] [--epochs 200] [--quick]

From one imitation-trained checkpoint (lambda = 0, `make train`), fine-tune at
equal settings (same epochs, learning rate, data, seed) with lambda = 0 (the
control) and lambda > 0 at two noise scales sigma, then evaluate every model on
held-out targets and on held-out square and random trajectories:

- open loop: |fk(pi(s)) - s| and joint MSE against the IK labels;
- closed loop under noise: the MJX Panda holding (targets) or tracking
  (trajectories) the policy's commands with SDE noise of the evaluation's
  sigma, error of the simulated hand against the target.

Writes experiments/sde_ablation.md (the table) and sde_ablation.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import sys
import time
from pathlib import Path

import bcjax  # noqa: F401  (XLA flags before jax)
import jax
import jax.numpy as jnp
import numpy as np

from bcjax import atomic, sde, traj
from bcjax.checkpoint import load_policy
from bcjax.data import load_dataset
from bcjax.sim import simulate
from bcjax.model import policy
from bcjax.robot import default_robot, fk
from bcjax.train import TrainConfig, split, train

TRAIN_FIELDS = {f.name for f in dataclasses.fields(TrainConfig)} - {"sde"}

HERE = Path(__file__).resolve().parent


def held_out_targets(robot, params, x, q, sigma, key, samples=4, hold_steps=150, tail_steps=50):
    """Open- and closed-loop errors [mm] on held-out targets x (N, 3)."""
    q_hat = policy(params, x)
    open_mm = np.asarray(jnp.linalg.norm(fk(robot, q_hat) - x, axis=-1)) * 1e3
    cmd = jnp.broadcast_to(q_hat[None], (samples,) + q_hat.shape)
    run = jax.jit(lambda c, k: sde.rollout(robot, c, k, sigma=sigma, horizon=hold_steps).qpos)
    qpos = run(cmd, key)
    xs = fk(robot, qpos[..., -tail_steps:, :])
    sim_mm = np.asarray(jnp.linalg.norm(xs - x[None, :, None, :], axis=-1)) * 1e3
    return {
        "open_mean_mm": float(open_mm.mean()),
        "open_max_mm": float(open_mm.max()),
        "joint_mse": float(jnp.mean((q_hat - q) ** 2)),
        "closed_mean_mm": float(sim_mm.mean()),
        "closed_max_mm": float(sim_mm.max()),
    }


def trajectory_errors(robot, params, path, sigma, key, samples=4):
    """Closed-loop tracking error [mm] of one trajectory, mean over noise samples."""
    q_pred = policy(params, jnp.asarray(path.x, jnp.float32))
    open_mm = np.asarray(jnp.linalg.norm(fk(robot, q_pred) - path.x, axis=-1)) * 1e3
    errs = []
    for k in jax.random.split(key, samples):
        q_sim, _ = simulate(robot, path.t, np.asarray(q_pred), k, sigma=sigma)
        x_sim = np.asarray(fk(robot, q_sim))
        errs.append(np.linalg.norm(x_sim - path.x, axis=-1) * 1e3)
    e = np.stack(errs)
    return {"open_mean_mm": float(open_mm.mean()), "closed_mean_mm": float(e.mean()), "closed_max_mm": float(e.max())}


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--base", default="runs/default", help="lambda = 0 checkpoint to fine-tune from")
    p.add_argument("--data", default="data/default.npz")
    p.add_argument("--out-dir", default="runs/sde_ablation")
    p.add_argument("--epochs", type=int, default=200, help="fine-tuning epochs per model")
    p.add_argument("--lr", type=float, default=1e-4)
    p.add_argument("--lams", default="1,10", help="lambda > 0 values")
    p.add_argument("--sigmas", default="0.5,1.0", help="training noise scales [rad/s/sqrt(s)]")
    p.add_argument("--eval-sigma", type=float, default=0.5, help="noise of the closed-loop evaluation")
    p.add_argument("--sde-batch", type=int, default=64)
    p.add_argument("--sde-samples", type=int, default=2)
    p.add_argument("--horizon", type=int, default=50)
    p.add_argument("--n-eval", type=int, default=200, help="held-out targets evaluated")
    p.add_argument("--quick", action="store_true", help="tiny settings for a smoke run")
    a = p.parse_args(argv)
    if a.quick:
        a.epochs, a.n_eval, a.lams, a.sigmas = 20, 20, "10", "0.5"
    robot = default_robot()
    ds = load_dataset(a.data)
    base = load_policy(a.base)
    base_cfg = {k: v for k, v in base.config.items() if k in {f.name for f in dataclasses.fields(TrainConfig)}}
    _, va = split(ds, base_cfg.get("val_frac", 0.1), base_cfg.get("seed", 0))
    xv, qv = jnp.asarray(va.x[: a.n_eval]), jnp.asarray(va.q[: a.n_eval])
    paths = {
        "square 0.2 m, yaw 30": traj.square(center=(0.4, 0.0, 0.5), side=0.2, yaw=np.deg2rad(30), points_per_side=50),
        "random (seed 7)": traj.random_path(seed=7, points=200),
    }
    runs = [("base (no fine-tune)", None, 0.0)]
    runs.append(("lambda 0 (control)", 0.0, 0.0))
    for s in (float(v) for v in a.sigmas.split(",")):
        for lam in (float(v) for v in a.lams.split(",")):
            runs.append((f"lambda {lam:g}, sigma {s:g}", lam, s))
    rows = []
    key = jax.random.PRNGKey(123)
    for name, lam, sigma in runs:
        t0 = time.perf_counter()
        if lam is None:
            params = base.params
        else:
            cfg = TrainConfig(**{**{k: v for k, v in base_cfg.items() if k in TRAIN_FIELDS}, "data": a.data, "out": str(Path(a.out_dir) / name.replace(" ", "_").replace(",", "")),
                                 "epochs": a.epochs, "lr": a.lr, "lr_schedule": "constant", "resume": False,
                                 "init_from": a.base, "lam": lam,
                                 "sde": sde.SDEConfig(sigma=sigma or 0.5, horizon=a.horizon, samples=a.sde_samples),
                                 "sde_batch": a.sde_batch, "sde_every": 1, "sde_start": 0,
                                 "hidden": tuple(base_cfg["hidden"]), "log_every": min(100, a.epochs)})
            params, _ = train(cfg, ds=ds, robot=robot)
        row = {"model": name, "lam": lam, "train_sigma": sigma, "fit_s": time.perf_counter() - t0}
        row["targets"] = held_out_targets(robot, params, xv, qv, a.eval_sigma, key)
        row["paths"] = {pn: trajectory_errors(robot, params, pth, a.eval_sigma, key) for pn, pth in paths.items()}
        rows.append(row)
        print(json.dumps(row), file=sys.stderr)
    write_report(a, rows, paths)


def write_report(a, rows, paths) -> None:
    ref = next(r for r in rows if r["lam"] == 0.0)
    lines = [
        "# SDE regulariser ablation",
        "",
        f"Made by `python experiments/sde_ablation.py {' '.join(sys.argv[1:])}` on {platform.node()} "
        f"({jax.devices()[0].device_kind}), jax {jax.__version__}.",
        f"Fine-tuning from `{a.base}` for {a.epochs} epochs at lr {a.lr:g} (constant) for every model; "
        f"SDE term on {a.sde_batch} targets x {a.sde_samples} noise samples, horizon {a.horizon} steps of 2 ms. "
        f"Closed loop evaluated under noise sigma = {a.eval_sigma:g} rad/s/sqrt(s) (4 noise samples). "
        f"Held-out targets: {a.n_eval} from the validation split. Errors in mm; joint MSE in rad^2 vs the IK labels.",
        "",
        "| model | targets open mean | targets closed mean | targets closed max | joint MSE | "
        + " | ".join(f"{pn} open mean | {pn} closed mean | {pn} closed max" for pn in paths)
        + " | closed mean vs control |",
        "|" + "---|" * (6 + 3 * len(paths)),
    ]
    for r in rows:
        t = r["targets"]
        cells = [r["model"], f"{t['open_mean_mm']:.3f}", f"{t['closed_mean_mm']:.3f}", f"{t['closed_max_mm']:.3f}", f"{t['joint_mse']:.2e}"]
        for pn in paths:
            pp = r["paths"][pn]
            cells += [f"{pp['open_mean_mm']:.3f}", f"{pp['closed_mean_mm']:.3f}", f"{pp['closed_max_mm']:.3f}"]
        change = 100 * (t["closed_mean_mm"] / ref["targets"]["closed_mean_mm"] - 1)
        cells.append(f"{change:+.1f}%")
        lines.append("| " + " | ".join(cells) + " |")
    atomic.write_text(HERE / "sde_ablation.md", "\n".join(lines) + "\n")
    atomic.write_json(HERE / "sde_ablation.json", {"args": vars(a), "rows": rows})
    print("\n".join(lines))


if __name__ == "__main__":
    main()
