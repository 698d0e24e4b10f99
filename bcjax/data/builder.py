"""The expert dataset: workspace targets labelled by batched IK.

    python -m bcjax.data [--n 10000] [--seed 0] [--out data/default.npz]
                         [--x 0.2,0.6] [--y -0.3,0.3] [--z 0.3,0.7]

writes ``data/default.npz`` (arrays ``x`` (N, 3) m and ``q`` (N, 7) rad) or,
for an ``--out`` ending in .json, the paper's schema (a list of objects with
``desired_end_effector_position``, ``joint_angles`` and ``current_state``), in
one atomic step.
Labels come from one consistent IK branch: every target is solved from the
ready pose with the null-space pull toward it and no random restarts; targets
that branch does not solve are dropped and counted.
"""

from __future__ import annotations

import logging
import math
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from bcjax._util import cli, parallel
from bcjax.data.config import DataConfig
from bcjax.data.dataset import Dataset
from bcjax.ik_solver.solve import ORIENTATIONS, ik_jit
from bcjax.ik_solver.solve import options as ik_options
from bcjax.robot.chain import Robot, default_robot
from bcjax.robot.workspace import Workspace

logger = logging.getLogger(__name__)


def label(robot: Robot, x: jax.Array, tol: float = 1e-4, tool_axis=None):
    """Consistent-branch IK labels (no restarts) for targets (n, 3) -> IKResult; ``tool_axis`` holds the hand's z axis."""
    return ik_jit(robot, x, restarts=0, tol=tol, tool_axis=tool_axis)


def continuity(
    robot: Robot, key: jax.Array, ws: Workspace, n_pairs: int, dist: float, tol: float, tool_axis=None
) -> dict:
    """Largest joint change [rad] between labels of targets ``dist`` m apart."""
    k1, k2 = jax.random.split(key)
    a = ws.sample(k1, n_pairs)
    d = jax.random.normal(k2, (n_pairs, 3))
    b = a + dist * d / jnp.linalg.norm(d, axis=-1, keepdims=True)
    ra, rb = label(robot, a, tol, tool_axis), label(robot, b, tol, tool_axis)
    ok = np.asarray(ra.converged & rb.converged)
    dq = np.abs(np.asarray(ra.q) - np.asarray(rb.q)).max(axis=-1)[ok]
    return {
        "pairs": int(ok.sum()),
        "dist_m": dist,
        "max_joint_change_rad": float(dq.max()),
        "p99_joint_change_rad": float(np.quantile(dq, 0.99)),
    }


def build(cfg: DataConfig, robot: Robot | None = None, progress: bool = True, mesh=None) -> tuple[Dataset, dict]:
    """Sample, solve and filter; returns the dataset and a summary dict.

    ``progress`` draws a bar of the IK chunks on stderr where it is a terminal (off one, each chunk is a debug
    log record instead).

    Each chunk of targets is sharded over the devices of ``mesh`` (all local
    devices by default; see bcjax._util.parallel); the result does not depend on
    the number of devices.
    """
    robot = robot or default_robot()
    mesh = mesh or parallel.batch_mesh()
    chunk = -(-cfg.chunk // mesh.size) * mesh.size
    key = jax.random.PRNGKey(cfg.seed)
    k_targets, k_cont = jax.random.split(key)
    x = cfg.workspace.sample(k_targets, cfg.n)
    t0 = time.perf_counter()
    qs, errs = [], []
    chunks = range(0, cfg.n, chunk)
    axis = ORIENTATIONS[cfg.orientation]
    tilts = []
    bar = None
    if progress and cli.progress_bar_wanted(sys.stderr):  # a bar on a terminal only: a log file gets no \r
        from tqdm import tqdm

        bar = tqdm(total=len(chunks), desc="ik", unit="chunk", file=sys.stderr)
    for i, s in enumerate(chunks):
        xs = x[s : s + chunk]
        pad = chunk - xs.shape[0]  # keep one compiled shape
        res = label(robot, parallel.shard_batch(jnp.pad(xs, ((0, pad), (0, 0)), mode="edge"), mesh), cfg.tol, axis)
        qs.append(np.asarray(res.q)[: xs.shape[0]])
        errs.append(np.asarray(res.err)[: xs.shape[0]])
        if res.tilt is not None:
            tilts.append(np.asarray(res.tilt)[: xs.shape[0]])
        if bar is not None:
            bar.update(1)
        logger.debug("ik chunk %d/%d: %d targets, %.1f s", i + 1, len(chunks), xs.shape[0], time.perf_counter() - t0)
    if bar is not None:
        bar.close()
    q, err = np.concatenate(qs), np.concatenate(errs)
    solve_s = time.perf_counter() - t0
    ok = err <= cfg.tol
    tilt = np.concatenate(tilts) if tilts else None
    if tilt is not None:
        ok &= tilt <= ik_options(tool_axis=axis).tol_tilt
    if not ok.any():
        return Dataset(np.zeros((0, 3), np.float32), np.zeros((0, 7), np.float32)), {"n_targets": cfg.n, "n_solved": 0}
    ds = Dataset(x=np.asarray(x)[ok], q=q[ok].astype(np.float32))
    summary = {
        "n_targets": cfg.n,
        "n_solved": int(ok.sum()),
        "n_dropped": int((~ok).sum()),
        "solved_fraction": float(ok.mean()),
        "err_mm_p50": float(np.median(err) * 1e3),
        "err_mm_p99": float(np.quantile(err, 0.99) * 1e3),
        "err_mm_max_kept": float(err[ok].max() * 1e3) if ok.any() else math.nan,
        "solve_s": solve_s,
        "continuity": continuity(
            robot, k_cont, cfg.workspace, cfg.continuity_pairs, cfg.continuity_dist, cfg.tol, axis
        ),
        "orientation": cfg.orientation,
    }
    if tilt is not None:
        summary["tilt_max_deg_kept"] = float(np.degrees(tilt[ok].max()))
    return ds, summary
