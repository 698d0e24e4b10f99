"""Does the diffusion-SDE term buy closed-loop robustness under the real Franka's controller? (issue 14)

    python experiments/sde_ablation.py [--base runs/default] [--data data/default.npz]
                                       [--epochs 400] [--lams 0,0.1,1,10] [--sigmas 0.5,1] [--quick]
                                       [--tag sde_ablation [--grid NAME | --report-only]]

From one imitation-trained checkpoint (lambda = 0, `make train`), every cell of
the grid lambda x sigma is fine-tuned at equal settings (epochs, learning rate,
data, seed; bcjax.train with --init-from), with the SDE term's rollouts under the
default controller (gravity-compensated joint impedance, bcjax.sim.controller).
lambda = 0 is the control: the same fine-tuning without the term (one run; it
does not depend on sigma). Each model is then evaluated at its cell's sigma:

- open loop on held-out targets: |fk(pi(s)) - s| [mm], joint MSE vs the IK labels [rad^2];
- closed loop under noise on the same targets: the MJX Panda holding pi(s) for
  ``--hold`` steps, error of the hand over the last ``--hold-tail`` steps [mm];
- closed loop under noise on the default square (eval's `--traj square`), tracked
  with the policy's commands [mm].

The attainable bound: for the same targets and noise, each target's posture is
optimised directly for the same loss (the SDE term's settle error), starting
from the IK label, with gradient steps projected onto the null space of the
position Jacobian and one Gauss-Newton step back onto the target after each
(bcjax.refine). It is evaluated like the models, with the same evaluation noise.

Writes experiments/TAG.md (the table), TAG.json and TAG.png (``--tag``, default sde_ablation). With
``--grid NAME`` the run is one grid of a study that ran several: its rows go into TAG.json under NAME,
beside the study's other grids, and TAG.md (an index of the grids and one table of all their rows) and
TAG.png are redrawn from them all; experiments/sde_refine.md is such a study.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import platform
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

import bcjax  # noqa: F401  (XLA flags before jax)
from bcjax._util import atomic
from bcjax.data import load_dataset
from bcjax.eval import EvalConfig, build_trajectory
from bcjax.ik_solver import refine
from bcjax.model import policy
from bcjax.model.checkpoint import load_policy
from bcjax.robot import default_robot, fk, fk_jac
from bcjax.sim import rollout, sde, simulate
from bcjax.train import TrainConfig, split, train

TRAIN_FIELDS = {f.name for f in dataclasses.fields(TrainConfig)} - {"sde"}
HERE = Path(__file__).resolve().parent


@functools.partial(jax.jit, static_argnames=("samples", "hold", "tail"))
def hold_errors_mm(robot, q_cmd, x, key, sigma, samples: int, hold: int, tail: int):
    """Closed-loop hold errors [mm], (samples, B, tail): the hand holding q_cmd (B, 7) under noise sigma."""
    cmd = jnp.broadcast_to(q_cmd[None], (samples,) + q_cmd.shape)
    qpos = rollout(robot, cmd, key, sigma=sigma, horizon=hold).qpos
    return jnp.linalg.norm(fk(robot, qpos[..., -tail:, :]) - x[None, :, None, :], axis=-1) * 1e3


def stats(e) -> dict:
    e = np.asarray(e, np.float64).ravel()
    return {"mean": float(e.mean()), "p95": float(np.percentile(e, 95)), "max": float(e.max())}


def evaluate_commands(robot, q_cmd, x, q_label, sigma, key, a) -> dict:
    """Open- and closed-loop figures of commands q_cmd (B, 7) for targets x (B, 3)."""
    open_mm = np.asarray(jnp.linalg.norm(fk(robot, q_cmd) - x, axis=-1)) * 1e3
    closed = hold_errors_mm(robot, q_cmd, x, key, jnp.float32(sigma), a.eval_samples, a.hold, a.hold_tail)
    return {"open": stats(open_mm), "closed": stats(closed), "joint_mse": float(jnp.mean((q_cmd - q_label) ** 2))}


def commands(robot, params, x, steps: int):
    """The policy's commands (B, 7) for targets x (B, 3), through ``steps`` refine steps (bcjax.refine)."""
    q = policy(params, x)
    return refine(robot, x, q, steps=steps) if steps else q


def square_errors(robot, params, path, sigma, key, samples: int, steps: int = 0) -> dict:
    """Closed-loop tracking error [mm] of the square under noise, over noise samples; and open loop."""
    q_pred = np.asarray(commands(robot, params, jnp.asarray(path.x, jnp.float32), steps))
    open_mm = np.linalg.norm(np.asarray(fk(robot, q_pred)) - path.x, axis=-1) * 1e3
    errs = []
    for k in jax.random.split(key, samples):
        q_sim, _ = simulate(robot, path.t, q_pred, k, sigma=sigma)
        errs.append(np.linalg.norm(np.asarray(fk(robot, q_sim)) - path.x, axis=-1) * 1e3)
    # Posture continuity along the path: joint change per hand motion between neighbouring points [rad/mm].
    rate = np.linalg.norm(np.diff(q_pred, axis=0), axis=-1) / np.maximum(
        np.linalg.norm(np.diff(path.x, axis=0), axis=-1) * 1e3, 1e-9
    )
    return {"open": stats(open_mm), "closed": stats(np.stack(errs)), "dq_per_mm": stats(rate)}


def _null_space(robot, q, g):
    """g (B, 7) with its component in the row space of the position Jacobian at q removed."""
    _, jac = fk_jac(robot, q)
    jjt = jac @ jnp.swapaxes(jac, -1, -2)
    return g - jnp.einsum("bji,bj->bi", jac, jnp.linalg.solve(jjt, jnp.einsum("bji,bi->bj", jac, g)[..., None])[..., 0])


def _settle_one(robot, q1, x1, key, scfg: sde.SDEConfig):
    """The SDE settle error [m^2] of one target x1 (3,) held at q1 (7,), noise from key (shared when vmapped)."""
    cmd = jnp.broadcast_to(q1, (scfg.samples, 7))
    traj = rollout(robot, cmd, key, sigma=scfg.sigma, horizon=scfg.horizon, controller=scfg.controller)
    return jnp.mean(sde.settle_error(robot, traj, x1[None], scfg.tail))


@functools.partial(jax.jit, static_argnames=("steps", "scfg"))
def bound_postures(robot, x, q_label, key, lr, steps: int, scfg: sde.SDEConfig):
    """Per-target postures optimised for the SDE settle error, inside the null space of the target.

    Adam on q (B, 7), each gradient projected onto the null space of the position
    Jacobian, then one damped Gauss-Newton step (bcjax.refine) back onto x (B, 3).
    """

    def per_target(q, k):
        cmd = jnp.broadcast_to(q[None], (scfg.samples,) + q.shape)
        traj = rollout(robot, cmd, k, sigma=scfg.sigma, horizon=scfg.horizon, controller=scfg.controller)
        return jnp.sum(jnp.mean(sde.settle_error(robot, traj, x[None], scfg.tail), 0))

    grad = jax.grad(per_target)
    opt = optax.adam(lr)

    def step(carry, k):
        q, st = carry
        g = _null_space(robot, q, grad(q, k))
        upd, st = opt.update(g, st, q)
        q = refine(robot, x, optax.apply_updates(q, upd), steps=1)
        return (q, st), None

    (q, _), _ = jax.lax.scan(step, (q_label, opt.init(q_label)), jax.random.split(key, steps))
    return refine(robot, x, q, steps=2)


@functools.partial(jax.jit, static_argnames=("steps", "scfg"))
def smooth_postures(robot, x, q_label, key, lr, scale, steps: int, scfg: sde.SDEConfig):
    """Labels moved down the SDE settle error along their null spaces, as a smooth field over the targets.

    Unlike bound_postures: every target sees the same noise at a step (common random numbers) and
    the step is plain gradient descent with one fixed scale for all targets (``lr / scale`` times
    the projected gradient), so that the moved labels depend smoothly on the target and the IK
    label (Adam's per-coordinate normalisation is a sign-like, discontinuous function of the
    gradient). One damped Gauss-Newton step (bcjax.refine) after each step keeps x (B, 3).
    """
    grad = jax.vmap(jax.grad(_settle_one, argnums=1), in_axes=(None, 0, 0, None, None))

    def step(q, k):
        g = _null_space(robot, q, grad(robot, q, x, k, scfg))
        return refine(robot, x, q - (lr / scale) * g, steps=1), None

    q, _ = jax.lax.scan(step, q_label, jax.random.split(key, steps))
    return refine(robot, x, q, steps=2)


def gradient_scale(robot, x, q, key, scfg: sde.SDEConfig) -> float:
    """RMS of the null-space gradient of the settle error at the labels q (B, 7), common noise."""
    grad = jax.jit(jax.vmap(jax.grad(_settle_one, argnums=1), in_axes=(None, 0, 0, None, None)), static_argnums=4)
    g = _null_space(robot, q, grad(robot, q, x, key, scfg))
    return float(jnp.sqrt(jnp.mean(g**2)))


def fine_tune(base_cfg: dict, a, ds, robot, lam: float, sigma: float, out: Path, smooth: float = 0.0):
    cfg = TrainConfig(
        **{
            **{k: v for k, v in base_cfg.items() if k in TRAIN_FIELDS},
            "data": a.data,
            "out": str(out),
            "epochs": a.epochs,
            "lr": a.lr,
            "lr_schedule": a.lr_schedule,
            "loss": a.loss,
            "batch_size": 0,
            "resume": False,
            "init_from": a.base,
            "lam": lam,
            "sde": sde.SDEConfig(sigma=sigma, horizon=a.horizon, samples=a.sde_samples),
            "sde_batch": a.sde_batch,
            "sde_every": 1,
            "sde_start": 0,
            "refine": a.refine,
            "sde_smooth": smooth,
            "hidden": tuple(base_cfg["hidden"]),
            "log_every": min(100, a.epochs),
            "save_every_s": 0.0,
            "save_every_frac": 0.0,
        }
    )
    t0 = time.perf_counter()
    params, _ = train(cfg, ds=ds, robot=robot)
    return params, time.perf_counter() - t0


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--base", default="runs/default", help="lambda = 0 checkpoint to fine-tune from")
    p.add_argument("--data", default="data/default.npz")
    p.add_argument("--out-dir", default="runs/sde_ablation")
    p.add_argument("--epochs", type=int, default=400, help="fine-tuning epochs per model")
    p.add_argument("--lr", type=float, default=1e-4)
    p.add_argument("--lr-schedule", default="constant", choices=("constant", "cosine"))
    p.add_argument(
        "--loss",
        default="mse",
        choices=("mse", "task", "position"),
        help="imitation term of the fine-tuning (bcjax.model.loss): 'position' leaves the null space free",
    )
    p.add_argument("--lams", default="0,0.1,1,10", help="lambda values (0: the control)")
    p.add_argument("--sigmas", default="0.5,1", help="noise scales of training and evaluation [rad/s/sqrt(s)]")
    p.add_argument("--sde-batch", type=int, default=64)
    p.add_argument("--sde-samples", type=int, default=2)
    p.add_argument("--horizon", type=int, default=50, help="SDE-term rollout steps (2 ms each)")
    p.add_argument("--n-eval", type=int, default=256, help="held-out targets evaluated")
    p.add_argument("--eval-samples", type=int, default=4, help="noise samples per evaluated target or path")
    p.add_argument("--hold", type=int, default=150, help="closed-loop hold steps per target")
    p.add_argument("--hold-tail", type=int, default=50, help="steps at the end of the hold that are measured")
    p.add_argument("--bound-steps", type=int, default=200, help="gradient steps of the attainable bound (0: no bound)")
    p.add_argument("--bound-lr", type=float, default=0.01, help="Adam step of the bound [rad]")
    p.add_argument("--bound-samples", type=int, default=8, help="noise samples per bound gradient step")
    p.add_argument(
        "--sde-labels",
        action="store_true",
        help="also train a policy on labels moved down the SDE term along their null spaces (smooth_postures)",
    )
    p.add_argument(
        "--label-lr",
        type=float,
        default=0.01,
        help="--sde-labels: step [rad] per unit of the labels' RMS null-space gradient",
    )
    p.add_argument(
        "--refine",
        type=int,
        default=0,
        help="refine steps after the network, in the SDE term and in every evaluation (TrainConfig.refine)",
    )
    p.add_argument(
        "--sde-smooth",
        default="0",
        help="weights of the posture-continuity term on the SDE batch (TrainConfig.sde_smooth); "
        "every lambda > 0 is fine-tuned with each",
    )
    p.add_argument("--tag", default="sde_ablation", help="output names: experiments/TAG.md, .json, .png")
    p.add_argument(
        "--grid",
        default="",
        help="this run is grid NAME of the study TAG: its rows replace that grid's in TAG.json, and "
        "TAG.md and .png are redrawn from every grid there (TAG.json must be a --grid study)",
    )
    p.add_argument(
        "--report-only",
        action="store_true",
        help="redraw experiments/TAG.md and .png from the grids of TAG.json, running nothing",
    )
    p.add_argument("--quick", action="store_true", help="tiny settings for a smoke run")
    a = p.parse_args(argv)
    if a.report_only:
        write_grids(a.tag, load_grids(a.tag) or p.error(f"no grids in experiments/{a.tag}.json"))
        return
    if a.grid:
        load_grids(a.tag)  # a one-run TAG.json stops the run here, not after its first model
    if a.quick:
        a.epochs, a.n_eval, a.lams, a.sigmas, a.bound_steps, a.eval_samples = 10, 16, "0,10", "0.5", 5, 2
    lams = [float(v) for v in a.lams.split(",")]
    sigmas = [float(v) for v in a.sigmas.split(",")]
    smooths = [float(v) for v in a.sde_smooth.split(",")]
    robot = default_robot()
    ds = load_dataset(a.data)
    base = load_policy(a.base)
    base_cfg = {k: v for k, v in base.config.items() if k in {f.name for f in dataclasses.fields(TrainConfig)}}
    _, va = split(ds, base_cfg.get("val_frac", 0.1), base_cfg.get("seed", 0))
    xv, qv = jnp.asarray(va.x[: a.n_eval]), jnp.asarray(va.q[: a.n_eval])
    path = build_trajectory(EvalConfig(traj="square"))
    k_eval = jax.random.PRNGKey(2026)  # the same evaluation noise for every model and the bound
    k_bound = jax.random.PRNGKey(7)  # the bound's own optimisation noise

    models = {"base": (base.params, 0.0)}
    if 0.0 in lams:
        models["lambda 0"] = fine_tune(base_cfg, a, ds, robot, 0.0, 0.5, Path(a.out_dir) / "lam0")
    rows = []

    def add(row) -> None:  # the report is rewritten after every row: a run cut short keeps what it measured
        rows.append(row)
        print(json.dumps(row), file=sys.stderr)
        write_report(a, rows, path)

    def model_row(sigma, name, lam, smooth, params, fit_s) -> dict:
        return {
            "sigma": sigma,
            "model": name,
            "lam": lam,
            "smooth": smooth,
            "fit_s": fit_s,
            "targets": evaluate_commands(robot, commands(robot, params, xv, a.refine), xv, qv, sigma, k_eval, a),
            "square": square_errors(robot, params, path, sigma, k_eval, a.eval_samples, a.refine),
        }

    for sigma in sigmas:
        add(model_row(sigma, "base (no fine-tune)", None, 0.0, *models["base"]))
        for lam in lams:
            if lam == 0.0:
                add(model_row(sigma, "lambda 0 (control)", 0.0, 0.0, *models["lambda 0"]))
                continue
            for w in smooths:
                out = Path(a.out_dir) / f"lam{lam:g}_smooth{w:g}_sigma{sigma:g}"
                name = f"lambda {lam:g}" + (f", smooth {w:g}" if w else "")
                add(model_row(sigma, name, lam, w, *fine_tune(base_cfg, a, ds, robot, lam, sigma, out, w)))
        t0 = time.perf_counter()
        scfg = sde.SDEConfig(sigma=sigma, horizon=a.horizon, samples=a.bound_samples)
        q_b = bound_postures(robot, xv, qv, k_bound, a.bound_lr, a.bound_steps, scfg) if a.bound_steps else None
        for name, q_cmd in (("IK labels", qv), ("bound: null-space posture optimised", q_b))[
            : 2 if a.bound_steps else 1
        ]:
            row = {
                "sigma": sigma,
                "model": name,
                "lam": None,
                "fit_s": time.perf_counter() - t0,
                "targets": evaluate_commands(robot, q_cmd, xv, qv, sigma, k_eval, a),
                "square": None,
            }
            add(row)
        if a.sde_labels:
            t0 = time.perf_counter()
            xs, qs = jnp.asarray(ds.x), jnp.asarray(ds.q)
            scale = gradient_scale(robot, xs[:2000], qs[:2000], k_bound, scfg)
            q_new = np.concatenate(
                [
                    np.asarray(
                        smooth_postures(
                            robot, xs[i : i + 2000], qs[i : i + 2000], k_bound, a.label_lr, scale, a.bound_steps, scfg
                        )
                    )
                    for i in range(0, len(ds.x), 2000)
                ]
            )
            label_s = time.perf_counter() - t0
            cfg = TrainConfig(
                **{
                    **{k: v for k, v in base_cfg.items() if k in TRAIN_FIELDS},
                    "data": a.data,
                    "out": str(Path(a.out_dir) / f"sde_labels_sigma{sigma:g}"),
                    "resume": False,
                    "init_from": "",
                    "lam": 0.0,
                    "prepare": False,
                    "hidden": tuple(base_cfg["hidden"]),
                    "save_every_s": 0.0,
                    "save_every_frac": 0.0,
                }
            )
            params, _ = train(cfg, ds=ds._replace(q=q_new.astype(np.float32)), robot=robot)
            row = {
                "sigma": sigma,
                "model": "SDE labels: trained on smoothly moved postures",
                "lam": None,
                "fit_s": time.perf_counter() - t0,
                "label_s": label_s,
                "label_change_rms_rad": float(np.sqrt(np.mean((q_new - ds.q) ** 2))),
                "targets": evaluate_commands(robot, commands(robot, params, xv, a.refine), xv, qv, sigma, k_eval, a),
                "square": square_errors(robot, params, path, sigma, k_eval, a.eval_samples, a.refine),
            }
            add(row)


TITLE = "# The SDE term under the gravity-compensated impedance controller"
COLUMNS = (
    "sigma | model | open mean | open p95 | closed mean | closed p95 | square closed mean | square closed p95 "
    "| square open mean | square max dq/dx [rad/mm] | joint MSE | closed mean vs control | open mean vs control"
)
#: Arguments that a grid of a --grid study varies (the index's columns); any other difference is listed too.
GRID_AXES = {"sigmas": "sigma", "lams": "lambda", "sde_smooth": "smooth", "bound_steps": "bound steps"}


def settings(g: dict, square: dict, bound: bool = True) -> str:
    """How every model of a run (g: its arguments) was fine-tuned and evaluated; square: the path's points and s."""
    text = (
        f"Every model is fine-tuned from `{g['base']}` for {g['epochs']} epochs at lr {g['lr']:g} ({g['lr_schedule']}), "
        f"imitation term `{g['loss']}` (bcjax.model.loss) plus lambda x the "
        f"SDE term on {g['sde_batch']} targets x {g['sde_samples']} noise samples, horizon {g['horizon']} steps of 2 ms, "
        "the controller of bcjax.sim.rollout (impedance). Each row is evaluated at its block's sigma "
        f"[rad/s/sqrt(s)], {g['eval_samples']} noise samples from one fixed key: held-out targets "
        f"({g['n_eval']} from the validation split) held for {g['hold']} steps, error over the last {g['hold_tail']}; "
        f"the default square ({square['points']} points, {square['seconds']:.1f} s) tracked closed loop. Errors in mm; "
        "joint MSE in rad^2 against the IK labels."
    )
    if not bound:
        return text
    return (
        text
        + " "
        + (
            "The last two rows of each block: the IK labels "
            f"themselves, and the attainable bound ({g['bound_steps']} null-space steps of Adam at {g['bound_lr']:g} rad, "
            f"{g['bound_samples']} noise samples each, from the labels)."
            if g["bound_steps"]
            else "The last row of each block: the IK labels themselves (no bound in this run: --bound-steps 0)."
        )
    )


def result_lines(rows, lead: str = "") -> list[str]:
    """The table rows of one run, block by sigma; lead: cells before the sigma (a grid's name)."""
    lines = []
    for sigma in sorted({r["sigma"] for r in rows}):
        block = [r for r in rows if r["sigma"] == sigma]
        ref = next((r for r in block if r["lam"] == 0.0), block[0])
        for r in block:
            t, s = r["targets"], r["square"]
            # Runs before the posture-continuity column have no dq_per_mm: its cell stays empty.
            sq = (
                [
                    f"{s['closed']['mean']:.3f}",
                    f"{s['closed']['p95']:.3f}",
                    f"{s['open']['mean']:.3f}",
                    f"{s['dq_per_mm']['max']:.3f}" if "dq_per_mm" in s else "",
                ]
                if s
                else ["", "", "", ""]
            )
            lines.append(
                "| "
                + lead
                + " | ".join(
                    [
                        f"{sigma:g}",
                        r["model"],
                        f"{t['open']['mean']:.3f}",
                        f"{t['open']['p95']:.3f}",
                        f"{t['closed']['mean']:.3f}",
                        f"{t['closed']['p95']:.3f}",
                        *sq,
                        f"{t['joint_mse']:.2e}",
                        f"{100 * (t['closed']['mean'] / ref['targets']['closed']['mean'] - 1):+.1f}%",
                        f"{100 * (t['open']['mean'] / ref['targets']['open']['mean'] - 1):+.1f}%",
                    ]
                )
                + " |"
            )
    return lines


def write_report(a, rows, path) -> None:
    """experiments/TAG.md, .json and .png of this run; with --grid, this run's grid among the others in TAG.json."""
    if a.grid:
        grids = load_grids(a.tag)
        grids[a.grid] = {
            **{k: v for k, v in grids.get(a.grid, {}).items() if k == "formerly"},
            "command": f"python experiments/sde_ablation.py {' '.join(sys.argv[1:])}",
            "host": platform.node(),
            "device": jax.devices()[0].device_kind,
            "jax": jax.__version__,
            "square": {"points": len(path.x), "seconds": float(path.t[-1])},
            "args": vars(a),
            "rows": rows,
        }
        atomic.write_json(HERE / f"{a.tag}.json", {"grids": grids})
        write_grids(a.tag, grids)
        return
    square = {"points": len(path.x), "seconds": float(path.t[-1])}
    lines = [
        TITLE,
        "",
        f"Made by `python experiments/sde_ablation.py {' '.join(sys.argv[1:])}` on {platform.node()} "
        f"({jax.devices()[0].device_kind}), jax {jax.__version__}.",
        settings(vars(a), square),
        "",
        f"| {COLUMNS} |",
        "|" + "---|" * 13,
        *result_lines(rows),
    ]
    atomic.write_text(HERE / f"{a.tag}.md", "\n".join(lines) + "\n")
    atomic.write_json(HERE / f"{a.tag}.json", {"args": vars(a), "rows": rows})
    plot(rows, HERE / f"{a.tag}.png")
    print("\n".join(lines))


def load_grids(tag: str) -> dict:
    """The grids of experiments/TAG.json (name -> run), {} if there is no such file."""
    file = HERE / f"{tag}.json"
    if not file.exists():
        return {}
    data = json.loads(file.read_text())
    if "grids" not in data:
        raise SystemExit(f"{file} holds one run, not grids (it was written without --grid): pick another --tag")
    return data["grids"]


def write_grids(tag: str, grids: dict) -> None:
    """experiments/TAG.md (an index of the grids, then every grid's rows in one table) and TAG.png."""
    first = next(iter(grids.values()))
    g0 = first["args"]
    others = {
        name: {
            k: v
            for k, v in run["args"].items()
            if k not in GRID_AXES and k not in ("tag", "grid", "quick", "report_only") and g0.get(k) != v
        }
        for name, run in grids.items()
    }
    extra = any(others.values())
    bound = next((run["args"] for run in grids.values() if run["args"]["bound_steps"]), None)
    lines = [
        f"{TITLE}: {len(grids)} grids",
        "",
        f"Made by `python experiments/sde_ablation.py ... --tag {tag} --grid NAME`, one call per grid (its command "
        f"below); each call rewrites its grid in {tag}.json and this file and {tag}.png from every grid there "
        f"(`python experiments/sde_ablation.py --tag {tag} --report-only` redraws them). "
        "The grids differ in what the index names"
        + (", and the other settings it lists" if extra else "")
        + f"; the rest is the same in every grid. {settings(g0, first['square'], bound=False)} "
        "The last rows of each grid's block: the IK labels themselves and, where the grid's bound steps are not 0, "
        + (
            f"the attainable bound (that many null-space steps of Adam at {bound['bound_lr']:g} rad, "
            f"{bound['bound_samples']} noise samples each, from the labels)"
            if bound
            else "the attainable bound"
        )
        + '. "vs control": against the grid\'s own lambda 0 row at that sigma, or its base row where it has none.',
        "",
        "| grid | " + " | ".join(GRID_AXES.values()) + (" | other settings" if extra else "") + " | run on |",
        "|" + "---|" * (len(GRID_AXES) + 2 + extra),
    ]
    for name, run in grids.items():
        g = run["args"]
        cells = [name, *(str(g.get(k, "0")) for k in GRID_AXES)]
        if extra:
            cells.append(", ".join(f"{k} {v}" for k, v in others[name].items()))
        cells.append(
            f"{run['device']}, jax {run['jax']}" + (f"; formerly {run['formerly']}" if run.get("formerly") else "")
        )
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Commands, one per grid:", ""]
    for name, run in grids.items():
        lines.append(f"- `{name}`: `{run['command']}`" + (f" Note: {run['note']}" if run.get("note") else ""))
    lines += ["", f"| grid | {COLUMNS} |", "|" + "---|" * 14]
    for name, run in grids.items():
        lines += result_lines(run["rows"], lead=f"{name} | ")
    atomic.write_text(HERE / f"{tag}.md", "\n".join(lines) + "\n")
    plot([r for run in grids.values() for r in run["rows"]], HERE / f"{tag}.png")
    print("\n".join(lines))


def plot(rows, file: Path) -> None:
    """Closed- and open-loop error against lambda, a line per sigma and smoothing weight (rows of one or more grids)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for sigma in sorted({r["sigma"] for r in rows}):
        color = None
        for w in sorted({r.get("smooth", 0.0) for r in rows if r["lam"]}) or [0.0]:
            cells = {}  # lambda -> row; a cell that several grids ran is drawn once
            for r in rows:
                if r["sigma"] == sigma and r["lam"] is not None and (r["lam"] == 0.0 or r.get("smooth", 0.0) == w):
                    cells.setdefault(r["lam"], r)
            if not any(cells):  # no fine-tuned cell of this weight at this sigma
                continue
            cells = [cells[k] for k in sorted(cells)]
            lam = [max(r["lam"], 1e-2) for r in cells]
            label = f"sigma {sigma:g}" + (f", smooth {w:g}" if w else "")
            line = ax[0].semilogx(lam, [r["targets"]["closed"]["mean"] for r in cells], "o-", label=label)
            ax[1].semilogx(lam, [r["targets"]["open"]["mean"] for r in cells], "o-", label=label)
            color = line[0].get_color()
        bound = next((r for r in rows if r["sigma"] == sigma and r["model"].startswith("bound")), None)
        if bound is not None:
            ax[0].axhline(bound["targets"]["closed"]["mean"], ls="--", color=color, label=f"bound, sigma {sigma:g}")
    ax[0].set(
        xlabel="lambda (0 drawn at 0.01)", ylabel="closed-loop mean error [mm]", title="held-out targets under noise"
    )
    ax[1].set(
        xlabel="lambda (0 drawn at 0.01)", ylabel="open-loop mean error [mm]", title="held-out targets, open loop"
    )
    for x in ax:
        x.grid(True, alpha=0.3)
        x.legend(fontsize=8)
    fig.tight_layout()
    atomic.write_with(file, lambda tmp: fig.savefig(tmp, format="png", dpi=110))
    plt.close(fig)


if __name__ == "__main__":
    main()
