"""Evaluation of a trained policy on reference paths: open loop and closed loop.

    python -m bcjax.eval --traj square|circle|random|freehand
        [--size 0.15 --yaw DEG --tilt DEG --center X,Y,Z --radius 0.1
         --points N --file PATH --seed 0 --speed 0.1]
        [--checkpoint runs/default] [--out DIR]
        [--closed-loop [--sigma S]] [--baseline] [--render] [--overwrite]

For a path x_ref (T, 3) [m] with timestamps t (T,) [s] (from bcjax.eval.traj):

- Ground truth: q_ref from bcjax.ik warm-started along the path: point 0 is
  solved from the rest posture (the seed of the dataset's labels), each next
  point from the previous solution, with no random restarts, so q_ref stays
  on the branch the policy was trained on. A point it does not solve to
  ``tol`` makes the run fail: the path leaves the reachable space.
- Open loop: q_pred = pi(x_ref), x_pred = fk(q_pred).
- Closed loop (``--closed-loop``): q_pred is interpolated linearly onto the
  simulation's time grid (the model timestep, 2 ms) and sent to the position
  servos of the MJX Panda by bcjax.sim.simulate (noise sigma, 0 by default),
  starting at rest at q_pred[0], with the final command held for ``settle``
  seconds; the simulated qpos is sampled back at t and x_sim = fk(qpos).

Everything is computed before anything is written; then ``metrics.json``,
``trajectory.npz`` and the PNG plots go to ``--out`` (default
``<checkpoint>/eval/<name>/``, the name from the path kind and the options
that change the result: ``square``, ``square-closed-sigma0.5-refine2``; see
EvalConfig.run_name), each file atomically (bcjax._util.atomic). A folder that
already holds a result is refused before any work unless ``--overwrite``.
``evaluate(cfg)`` is the library function behind the command line;
``ik_baseline`` times the traditional alternative (IK per waypoint) against
the policy.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import shutil
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

import bcjax  # noqa: F401  (first: sets the fast XLA CPU flags before JAX starts)
from bcjax._util import atomic, extras, lock
from bcjax._util.errors import BcjaxError, MissingFileError
from bcjax._util.stats import error_stats_mm
from bcjax.eval import traj
from bcjax.eval.buckets import PATH_BUCKET, fk_jit, pad_rows
from bcjax.eval.config import DEFAULT_POINTS, REACH, SHOULDER, EvalConfig, UnreachableError
from bcjax.eval.plots import PLOTS, make_plots  # noqa: F401  (PLOTS: the file names, re-exported)
from bcjax.eval.render import GIF, find_gl_backend, render_gif
from bcjax.ik_solver.solve import ik, refine, tool_tilt
from bcjax.model import checkpoint
from bcjax.model.checkpoint import Policy, load_policy
from bcjax.robot.chain import N_JOINTS, QD_MAX, Robot, default_robot
from bcjax.robot.workspace import Workspace
from bcjax.sim.dynamics import sim_floor_mean_mm, simulate, simulate_feedback

# ---------------------------------------------------------------------------
# Paths and ground truth


def build_trajectory(cfg: EvalConfig) -> traj.Trajectory:
    """The reference path of ``cfg`` from bcjax.eval.traj.

    Raises:
        ValueError: For bad parameters or a bad freehand file.
        FileNotFoundError: If the freehand file does not exist.
    """
    n = cfg.points if cfg.points is not None else DEFAULT_POINTS[cfg.traj]
    if cfg.traj == "square":
        return traj.square(
            center=cfg.center, side=cfg.size, yaw=cfg.yaw, tilt=cfg.tilt, points_per_side=n, speed=cfg.speed
        )
    if cfg.traj == "circle":
        normal = traj.square_frame(cfg.yaw, cfg.tilt)[:, 2]
        return traj.circle(center=cfg.center, radius=cfg.radius, normal=normal, points=n, speed=cfg.speed)
    if cfg.traj == "random":
        return traj.random_path(cfg.seed, points=n, speed=cfg.speed)
    path = Path(cfg.file)
    if not path.is_file():
        raise MissingFileError(f"freehand file not found: {path}")
    return traj.load_freehand(path, z=cfg.center[2], n=n, speed=cfg.speed)


def _ik_path(robot: Robot, x: jax.Array, tol: float, tool_axis=None) -> tuple[jax.Array, jax.Array]:
    """Warm-started IK along x (T, 3): the first from the rest posture, each next from the previous."""

    def step(q_prev, xi):
        r = ik(robot, xi, q_init=q_prev, restarts=0, tol=tol, tool_axis=tool_axis)
        return r.q, (r.q, r.err)

    _, (q, err) = jax.lax.scan(step, robot.q_rest, x)
    return q, err


_ik_path_jit = jax.jit(_ik_path, static_argnames=("tol", "tool_axis"))


@functools.cache
def _refined_policy(steps: int, tool_axis):
    """simulate_feedback's policy_fn for a refined policy: ``fn((params, robot), x)`` is the network then
    ``steps`` refine steps (one function per setting, so that its compiled loop is reused)."""
    from bcjax.model.network import policy as net

    def fn(params_robot, x):
        params, robot = params_robot
        return refine(robot, x, net(params, x), steps=steps, tool_axis=tool_axis)

    return fn


@functools.partial(jax.jit, static_argnames=("steps", "tool_axis"))
def _refine_jit(robot, x, q0, steps: int, tool_axis=None):
    return refine(robot, x, q0, steps=steps, tool_axis=tool_axis)


def ground_truth(robot: Robot, x_ref: np.ndarray, tol: float = 1e-4, tool_axis=None) -> tuple[np.ndarray, np.ndarray]:
    """IK ground truth along a path, warm-started point to point.

    Args:
        robot: From ``load_panda``.
        x_ref: Path, shape (T, 3) [m].
        tol: IK tolerance [m].
        tool_axis: Base-frame direction (3,) the hand's z axis holds, or None (position only).

    Returns:
        ``(q_ref (T, 7) [rad], err (T,) [m])`` with err = |fk(q_ref) - x_ref|.
    """
    n = x_ref.shape[0]
    axis = None if tool_axis is None else tuple(float(v) for v in tool_axis)
    q, err = _ik_path_jit(robot, jnp.asarray(pad_rows(x_ref, PATH_BUCKET), jnp.float32), tol=tol, tool_axis=axis)
    return np.asarray(q, np.float64)[:n], np.asarray(err, np.float64)[:n]


def _index_ranges(idx: np.ndarray, limit: int = 6) -> str:
    """'0-3, 7, 9-12' for sorted indices (the first ``limit`` runs)."""
    runs, start = [], None
    for i, k in enumerate(idx):
        if start is None:
            start = k
        if i + 1 == len(idx) or idx[i + 1] != k + 1:
            runs.append(f"{start}" if start == k else f"{start}-{k}")
            start = None
    more = f", ... ({len(runs) - limit} more runs)" if len(runs) > limit else ""
    return ", ".join(runs[:limit]) + more


def check_reach(x_ref: np.ndarray) -> None:
    """Raise UnreachableError for points farther than REACH from the shoulder."""
    d = np.linalg.norm(x_ref - SHOULDER, axis=-1)
    bad = np.flatnonzero(d >= REACH)
    if bad.size:
        i = bad[np.argmax(d[bad])]
        raise UnreachableError(
            f"{bad.size} of {len(x_ref)} points are out of the Panda's reach "
            f"(farther than {REACH} m from the shoulder at (0, 0, 0.333)): indices {_index_ranges(bad)}; "
            f"farthest {d[i]:.3f} m at ({', '.join(f'{v:.3f}' for v in x_ref[i])}); move --center in or shrink the path"
        )


def check_ground_truth(x_ref: np.ndarray, err: np.ndarray, tol: float) -> None:
    """Raise UnreachableError naming the points the IK ground truth did not solve to ``tol``."""
    bad = np.flatnonzero(~(err <= tol))
    if bad.size:
        i = bad[np.argmax(err[bad])]
        raise UnreachableError(
            f"{bad.size} of {len(x_ref)} points are unreachable (IK ground truth error > {tol * 1e3:g} mm): "
            f"indices {_index_ranges(bad)}; worst {err[i] * 1e3:.1f} mm at "
            f"({', '.join(f'{v:.3f}' for v in x_ref[i])}); move --center or shrink the path"
        )


# ---------------------------------------------------------------------------
# Metrics


def workspace_of(policy: Policy) -> tuple[Workspace, str]:
    """The trained workspace box: from the checkpoint's config or meta if recorded, else the default."""
    for where in (policy.config, policy.meta):
        ws = where.get("workspace") if isinstance(where, dict) else None
        if isinstance(ws, dict) and all(k in ws for k in "xyz"):
            try:
                return Workspace(*(tuple(float(v) for v in ws[k]) for k in "xyz")), "checkpoint"
            except (TypeError, ValueError):
                pass
    return Workspace(), "default"


def tool_axis_of(policy: Policy) -> tuple[float, float, float] | None:
    """The axis the policy's training labels held the hand's z along (checkpoint meta ``tool_axis``), or None."""
    axis = policy.meta.get("tool_axis") if isinstance(policy.meta, dict) else None
    if axis is None:
        return None
    a = np.asarray(axis, np.float64)
    if a.shape != (3,) or not np.isfinite(a).all() or np.linalg.norm(a) == 0:
        return None
    return tuple(float(v) for v in a / np.linalg.norm(a))


def _fmt_box(ws: Workspace) -> str:
    return ", ".join(f"{a} {lo:g}..{hi:g}" for a, lo, hi in zip("xyz", ws.lo, ws.hi)) + " m"


def joint_velocities(t: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Finite-difference joint velocities (T - 1, 7) [rad/s] of q (T, 7) at t (T,)."""
    dt = np.diff(t)[:, None]
    dq = np.diff(q, axis=0)
    return np.where(dt > 0, dq / np.where(dt > 0, dt, 1.0), np.where(dq == 0, 0.0, np.inf))


def compute_metrics(
    name: str,
    arrays: dict[str, np.ndarray],
    workspace: Workspace = Workspace(),
    ik_err: np.ndarray | None = None,
    tol: float = 1e-4,
) -> dict[str, Any]:
    """The metrics of a run from its arrays (the same arrays as trajectory.npz).

    Args:
        name: The path kind.
        arrays: t, x_ref, q_ref, q_pred, x_pred and, for closed loop, x_sim.
        workspace: The trained box; points outside it get a warning.
        ik_err: The ground truth's IK errors (T,) [m], for ``ik_ref_err_max_mm``.
        tol: IK tolerance [m] of the ground truth (for the record).

    Returns:
        A JSON-serialisable dict (see DESIGN.md, metrics.json).
    """
    t, x_ref, q_ref, q_pred, x_pred = (
        np.asarray(arrays[k], np.float64) for k in ("t", "x_ref", "q_ref", "q_pred", "x_pred")
    )
    n = x_ref.shape[0]
    err = np.linalg.norm(x_pred - x_ref, axis=-1)
    steps = np.abs(np.diff(q_pred, axis=0)) if n > 1 else np.zeros((1, N_JOINTS))
    vel = np.abs(joint_velocities(t, q_pred)) if n > 1 else np.zeros((1, N_JOINTS))
    vel_max = vel.max(axis=0)
    m: dict[str, Any] = {
        "traj": name,
        "n_points": int(n),
        "duration_s": float(t[-1] - t[0]),
        "path_length_m": float(traj.arc_length(x_ref)[-1]),
        "closed_loop": "x_sim" in arrays,
        "joint_mse": float(np.mean((q_pred - q_ref) ** 2)),
        "joint_mse_per_joint": [float(v) for v in np.mean((q_pred - q_ref) ** 2, axis=0)],
        **error_stats_mm(err, "task_err_"),
        "max_joint_step_rad": float(steps.max()),
        "max_joint_vel_rad_s": float(vel_max.max()),
        "joint_vel_max_rad_s": [float(v) for v in vel_max],
        "qd_max_rad_s": [float(v) for v in QD_MAX],
        "ik_tol_mm": tol * 1e3,
    }
    if ik_err is not None:
        m["ik_ref_err_max_mm"] = float(np.max(ik_err) * 1e3)
    warnings = []
    inside = workspace.contains(x_ref)
    m["n_outside_workspace"] = int((~inside).sum())
    m["workspace"] = {"x": list(workspace.x), "y": list(workspace.y), "z": list(workspace.z)}
    if not inside.all():
        out = np.flatnonzero(~inside)
        warnings.append(
            f"{out.size} of {n} points lie outside the trained workspace ({_fmt_box(workspace)}): "
            f"indices {_index_ranges(out)}; the policy extrapolates there"
        )
    over = vel_max > QD_MAX
    if over.any():
        js = ", ".join(f"joint {j + 1} {vel_max[j]:.2f} > {QD_MAX[j]:.3g}" for j in np.flatnonzero(over))
        warnings.append(
            f"predicted joint velocities exceed the Panda's limits qd_max [rad/s]: {js}; slow the path (--speed)"
        )
    if "x_sim" in arrays:
        sim = np.linalg.norm(np.asarray(arrays["x_sim"], np.float64) - x_ref, axis=-1)
        m.update(error_stats_mm(sim, "sim_err_"))
    m["warnings"] = warnings
    return m


# ---------------------------------------------------------------------------
# The evaluation


def evaluate(cfg: EvalConfig, robot: Robot | None = None, policy: Policy | None = None) -> tuple[dict, dict]:
    """Evaluate a checkpoint on the path of ``cfg``; computes, writes nothing.

    Args:
        cfg: The run's options.
        robot: The Panda; the default model if None.
        policy: A loaded policy; ``load_policy(cfg.checkpoint)`` if None.

    Returns:
        ``(metrics, arrays)``: metrics as in metrics.json; arrays t (T,) [s],
        x_ref, x_pred (T, 3) [m], q_ref, q_pred (T, 7) [rad] and, closed
        loop, x_sim (T, 3) [m] and q_sim (T, 7) [rad] at t, and the whole
        simulation t_sim (N,) [s], qpos_sim (N, 7) [rad] (all float64).

    Raises:
        CheckpointError: If the checkpoint is missing or corrupt.
        UnreachableError: If the path leaves the reachable space.
        ValueError, FileNotFoundError: For a bad path specification or file.
    """
    t_start = time.perf_counter()
    path = build_trajectory(cfg)
    policy = policy if policy is not None else load_policy(cfg.checkpoint)
    robot = robot if robot is not None else default_robot()
    x_ref = np.asarray(path.x, np.float64)
    check_reach(x_ref)
    axis = tool_axis_of(policy)
    q_ref, ik_err = ground_truth(robot, x_ref, cfg.tol, axis)
    check_ground_truth(x_ref, ik_err, cfg.tol)
    n = x_ref.shape[0]
    adapted = None
    if cfg.adapt > 0:
        from bcjax.sim import adapt as adapt_mod

        res = adapt_mod.adapt(robot, policy.params, x_ref, q_ref, seconds=cfg.adapt, key=jax.random.PRNGKey(cfg.seed))
        adapted = {"curve": res.curve, **{f"adapt_{k}": v for k, v in res.info.items()}}
        policy = Policy(
            params=res.params, config=policy.config, meta=policy.meta, path=policy.path, refine=policy.refine
        )
    x_pad = jnp.asarray(pad_rows(x_ref, PATH_BUCKET), jnp.float32)
    steps = policy.refine if cfg.refine is None else cfg.refine
    q_pred_pad = (dataclasses.replace(policy, refine=0) if policy.refine else policy)(x_pad)  # the network
    if steps:
        q_pred_pad = _refine_jit(robot, x_pad, q_pred_pad, steps=steps, tool_axis=axis)
    q_pred = np.asarray(q_pred_pad, np.float64)[:n]
    x_pred = np.asarray(fk_jit(robot, q_pred_pad), np.float64)[:n]
    arrays = {"t": np.asarray(path.t, np.float64), "x_ref": x_ref, "q_ref": q_ref, "q_pred": q_pred, "x_pred": x_pred}
    extra = {}
    if cfg.closed_loop:
        key = jax.random.PRNGKey(cfg.seed)
        q_sim, info = simulate(robot, arrays["t"], q_pred, key, cfg.sigma, cfg.settle, controller=cfg.controller)
        extra["sim_floor_mean_mm"] = sim_floor_mean_mm(
            robot, arrays["t"], x_ref, q_ref, key, cfg.sigma, cfg.settle, controller=cfg.controller
        )
        extra["controller"] = cfg.controller
        if cfg.feedback:
            x_nofb = np.asarray(fk_jit(robot, jnp.asarray(pad_rows(q_sim, PATH_BUCKET), jnp.float32)), np.float64)[:n]
            arrays["x_sim_nofb"] = x_nofb
            extra.update(error_stats_mm(np.linalg.norm(x_nofb - x_ref, axis=-1), "sim_nofb_err_"))
            fb_params, fb_fn = (
                ((policy.params, robot), _refined_policy(steps, axis)) if steps else (policy.params, None)
            )
            q_sim, info = simulate_feedback(
                robot,
                fb_params,
                arrays["t"],
                x_ref,
                key,
                cfg.sigma,
                cfg.gain,
                cfg.settle,
                controller=cfg.controller,
                policy_fn=fb_fn,
                lead=cfg.lead,
            )
            extra["feedback_gain"], extra["feedback_lead_s"] = float(cfg.gain), float(cfg.lead)
        arrays["q_sim"] = q_sim
        arrays["x_sim"] = np.asarray(fk_jit(robot, jnp.asarray(pad_rows(q_sim, PATH_BUCKET), jnp.float32)), np.float64)[
            :n
        ]
        x_settled = np.asarray(fk_jit(robot, jnp.asarray(info["q_settled"], jnp.float32)), np.float64)
        extra["sim_settled_err_mm"] = float(np.linalg.norm(x_settled - x_ref[-1]) * 1e3)
        extra["sim_steps"] = int(info["qpos_sim"].shape[0] - 1)
        extra["sim_dt_s"] = float(robot.mj_model.opt.timestep)
        arrays["t_sim"], arrays["qpos_sim"] = info["t_sim"], info["qpos_sim"]
    ws, ws_source = workspace_of(policy)
    metrics = compute_metrics(path.name, arrays, ws, ik_err, cfg.tol)
    metrics["refine_steps"] = int(steps)
    if axis is not None:
        metrics["tool_axis"] = list(axis)
        metrics["tilt_max_deg"] = float(np.degrees(np.max(np.asarray(tool_tilt(robot, q_pred_pad[:n], axis)))))
        metrics["tilt_ref_max_deg"] = float(np.degrees(np.max(np.asarray(tool_tilt(robot, q_ref, axis)))))
    metrics["workspace_source"] = ws_source
    if cfg.closed_loop:
        metrics["sigma"] = float(cfg.sigma)
        metrics["settle_s"] = float(cfg.settle)
        metrics.update(extra)
    if cfg.baseline:
        from bcjax.eval.baseline import ik_baseline  # timing code: only where asked for

        metrics["baseline"] = ik_baseline(robot, x_ref, policy)
    if adapted is not None:
        metrics["adapt_s"] = float(cfg.adapt)
        metrics["adapt_curve"] = adapted.pop("curve")
        metrics.update(adapted)
        arrays["_adapted_params"] = policy.params  # saved beside the outputs by run(); not in trajectory.npz
    metrics["checkpoint"] = str(policy.path)
    metrics["config"] = _config_record(cfg)
    metrics["eval_s"] = time.perf_counter() - t_start
    return metrics, arrays


def _config_record(cfg: EvalConfig) -> dict:
    d = dataclasses.asdict(cfg)
    d["yaw_deg"], d["tilt_deg"] = math.degrees(cfg.yaw), math.degrees(cfg.tilt)
    d["center"] = list(cfg.center)
    return d


# ---------------------------------------------------------------------------
# Writing and the command line


def npz_arrays(arrays: dict) -> dict[str, np.ndarray]:
    """The arrays of trajectory.npz (DESIGN.md): x_ref, q_ref, q_pred, x_pred, t, and x_sim, q_sim where closed loop."""
    keys = ["t", "x_ref", "q_ref", "q_pred", "x_pred"] + [k for k in ("x_sim", "q_sim", "x_sim_nofb") if k in arrays]
    return {k: np.asarray(arrays[k], np.float64) for k in keys}


#: Every file (and folder) a run may write: what an overwritten result leaves of the old one is removed.
OUTPUT_NAMES = ("metrics.json", "trajectory.npz", *PLOTS, "adapt.png", GIF, "adapted")


def write_outputs(out: Path, metrics: dict, arrays: dict, files: dict[str, bytes]) -> list[Path]:
    """Write metrics.json, trajectory.npz and the rendered files into ``out``, each atomically.

    Files of an earlier run in ``out`` that this run does not write (a GIF, the adaptation's) are removed
    before metrics.json, which is written last, so the folder never mixes two runs' outputs once complete.
    """
    out = Path(out)
    written = [out / "trajectory.npz", out / "metrics.json"]
    atomic.write_npz(written[0], **npz_arrays(arrays))
    for name, data in files.items():
        atomic.write_bytes(out / name, data)
        written.append(out / name)
    stale = [
        out / n
        for n in OUTPUT_NAMES
        if n not in files
        and n not in ("metrics.json", "trajectory.npz")
        and not (n == "adapted" and "_adapted_params" in arrays)
    ]
    for p in stale:
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        elif p.exists() or p.is_symlink():
            p.unlink()
    if "_adapted_params" in arrays:  # the adapted policy, beside the outputs (never over the source checkpoint)
        src = Path(metrics["checkpoint"])
        cfg = json.loads((src / "config.json").read_text()) if (src / "config.json").is_file() else {}
        meta = (
            {
                **json.loads((src / "meta.json").read_text()),
                "adapted_from": str(src),
                "adapt_curve": metrics["adapt_curve"],
            }
            if (src / "meta.json").is_file()
            else {"adapted_from": str(src)}
        )
        checkpoint.save(out / "adapted", arrays["_adapted_params"], {}, cfg, meta)
        written.append(out / "adapted")
    atomic.write_json(written[1], metrics)  # last: its presence marks a complete run
    return written


class NonFiniteError(BcjaxError, ValueError):
    """A metric of the run is NaN or inf."""


def _holds_result(p: Path) -> bool:
    return (p / "metrics.json").is_file() or (p / "trajectory.npz").is_file()


def check_out(out: Path, overwrite: bool = False) -> Path:
    """Refuse, before any work, an output directory that is a file, holds something else, is unwritable, or
    already holds an evaluation (unless ``overwrite``).

    Raises:
        OutputError: One line naming the folder (and, for an earlier result, the --overwrite flag).
    """
    out = atomic.check_output(out, "eval output", directory=True, ours=_holds_result)
    if not overwrite and out.is_dir() and _holds_result(out):
        raise atomic.OutputError(
            f"{out} already holds an evaluation: refusing to replace it (add --overwrite, or choose another --out)"
        )
    return out


def non_finite_keys(metrics: dict, prefix: str = "") -> list[str]:
    """Keys (dotted) of the non-finite numbers in a metrics dict."""
    out = []
    for k, v in metrics.items():
        if isinstance(v, dict):
            out += non_finite_keys(v, f"{prefix}{k}.")
        elif isinstance(v, (list, tuple)):
            out += [f"{prefix}{k}[{i}]" for i, e in enumerate(v) if isinstance(e, float) and not math.isfinite(e)]
        elif isinstance(v, float) and not math.isfinite(v):
            out.append(prefix + k)
    return out


def run(cfg: EvalConfig, robot: Robot | None = None, policy: Policy | None = None) -> tuple[dict, dict, list[Path]]:
    """evaluate(), then plots (and the GIF), then write everything; returns (metrics, arrays, files written).

    Raises:
        NonFiniteError: if any figure of the run is NaN or inf (nothing is written).
        OutputLockedError: another process is writing the same output folder.
    """
    if not cfg.out and policy is None and not Path(cfg.checkpoint).is_dir():
        return _run(cfg, robot, policy)  # fails at once, naming the missing checkpoint (no folder made for a lock)
    with lock.output_lock(cfg.out_dir(), "eval output"):  # one writer per folder (bcjax._util.lock)
        return _run(cfg, robot, policy)


def _run(cfg: EvalConfig, robot: Robot | None, policy: Policy | None) -> tuple[dict, dict, list[Path]]:
    check_out(cfg.out_dir(), cfg.overwrite)  # fail before the work, not after it
    if cfg.plots:
        extras.require("matplotlib", "the evaluation's plots (--no-plots leaves them out)")
    if cfg.render:
        extras.require("PIL", "the GIF (--render)")
        find_gl_backend()
    metrics, arrays = evaluate(cfg, robot, policy)
    bad = non_finite_keys(metrics)
    if bad:
        raise NonFiniteError(f"the run's figures are not finite ({', '.join(bad[:4])}): is the checkpoint diverged?")
    files = make_plots(metrics, arrays) if cfg.plots else {}
    if cfg.render:
        files[GIF] = render_gif(metrics, arrays, size=tuple(int(v) for v in cfg.render_size))
    with lock.deferred_signals():  # the files of one result: a signal waits until all are written
        written = write_outputs(cfg.out_dir(), metrics, arrays, files)
    return metrics, arrays, written
