"""Dataset inspection: what a demonstration file holds and what it needs before training.

    report = inspect_dataset(ds, robot)
    print(format_report(report))

checks, for a Dataset x (N, 3) [m], q (N, 7) [rad]:

- N and the workspace extent, with degenerate axes (a constant coordinate,
  e.g. every target at z = 0.5 m: a zero-variance input for normalisation);
- labels outside the joint limits, by index, and how many of them are inside
  after a shift by a multiple of 2 pi (the same pose: a recorded file with
  joint 7 at 4.69 rad is such a case);
- agreement of each (x, q) pair with bcjax.fk (median and max [mm]);
- redundancy switches: nearest neighbours in x whose joint vectors are more
  than ``jump_rad`` apart (the expert changed branch between them);
- duplicates (the same x twice) and contradictions (the same x with
  different q).

``relabel`` repairs branch-switching labels (one consistent redundancy
branch of ``bcjax.ik``, the tool axis held), and ``prepare_for_training``
decides from the inspection what a dataset needs before training and says
so in words.

Everything is numpy on the host except fk and IK; nothing here raises on a
well-formed Dataset, whatever its content (a single sample, all equal x, ...).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from bcjax._util.errors import InvalidArgumentError
from bcjax.data.dataset import Dataset
from bcjax.ik_solver.solve import ik_jit
from bcjax.robot.chain import Robot
from bcjax.robot.kinematics import fk, fk_pose

#: A coordinate whose range is at most this is constant (degenerate) [m].
DEGENERATE_RANGE = 1e-6
#: Targets closer than this are the same target (duplicates) [m].
SAME_X = 1e-6
#: Labels of the same target further apart than this contradict each other [rad].
SAME_Q = 1e-3
#: How many indices a report lists per finding.
SHOW = 10


def wrap_into_limits(q: np.ndarray, q_min: np.ndarray, q_max: np.ndarray) -> np.ndarray:
    """q (N, 7) [rad] with each out-of-limit angle shifted by the multiple of 2 pi that brings it inside, where one does."""
    q = np.asarray(q, np.float64)
    out = q.copy()
    for k in (-2, -1, 1, 2):
        cand = q + 2 * np.pi * k
        fix = ((out < q_min) | (out > q_max)) & (cand >= q_min) & (cand <= q_max)
        out[fix] = cand[fix]
    return out


def nearest_neighbours(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest other sample of each row of x (N, 3): (index (N,), distance (N,) [m]); -1 and inf for N = 1."""
    x = np.asarray(x, np.float64)
    if len(x) < 2:
        return np.full(len(x), -1), np.full(len(x), np.inf)
    tree = cKDTree(x)
    d, i = tree.query(x, k=2)
    # Row i's first hit is itself unless an exact duplicate came first: take the hit that is not i.
    self_first = i[:, 0] == np.arange(len(x))
    nn = np.where(self_first, i[:, 1], i[:, 0])
    dist = np.where(self_first, d[:, 1], d[:, 0])
    return nn, dist


def redundancy_switches(ds: Dataset, jump_rad: float = 0.5, q_min=None, q_max=None) -> dict:
    """Nearest-neighbour pairs (i, nn(i)) whose joint vectors differ by more than ``jump_rad`` (Euclidean) [rad].

    Labels are first wrapped into the limits where a 2 pi shift does it, so a
    shifted joint 7 (the same pose) is not counted as a switch.
    """
    q = np.asarray(ds.q, np.float64)
    if q_min is not None:
        q = wrap_into_limits(q, q_min, q_max)
    nn, dist = nearest_neighbours(ds.x)
    valid = nn >= 0
    jump = np.zeros(len(q))
    jump[valid] = np.linalg.norm(q[valid] - q[nn[valid]], axis=-1)
    idx = np.flatnonzero(valid & (jump > jump_rad))
    return {
        "threshold_rad": float(jump_rad),
        "count": int(idx.size),
        "frac": float(idx.size / max(len(q), 1)),
        "first": [[int(i), int(nn[i]), round(float(jump[i]), 3)] for i in idx[:SHOW]],
        "nn_dist_median_mm": float(np.median(dist[valid]) * 1e3) if valid.any() else None,
        "jump_median_rad": float(np.median(jump[valid])) if valid.any() else None,
    }


def inspect_dataset(ds: Dataset, robot: Robot, jump_rad: float = 0.5) -> dict:
    """Inspect a dataset; returns a JSON-serialisable dict (see the module docstring).

    Args:
        ds: Targets x (N, 3) [m] and labels q (N, 7) [rad].
        robot: From ``load_panda`` (limits and fk).
        jump_rad: Joint-vector distance [rad] above which neighbours count as a redundancy switch.
    """
    x = np.asarray(ds.x, np.float64)
    q = np.asarray(ds.q, np.float64)
    n = len(x)
    q_min, q_max = np.asarray(robot.q_min, np.float64), np.asarray(robot.q_max, np.float64)
    lo, hi = x.min(0), x.max(0)
    degenerate = [ax for i, ax in enumerate("xyz") if hi[i] - lo[i] <= DEGENERATE_RANGE]

    tol = 1e-6  # float32 rounding of limits stored in files [rad]
    outside = (q < q_min - tol) | (q > q_max + tol)
    bad = np.flatnonzero(outside.any(axis=1))
    wrapped = wrap_into_limits(q, q_min, q_max)
    fixable = ~(((wrapped < q_min - tol) | (wrapped > q_max + tol)).any(axis=1))

    err_mm = np.linalg.norm(np.asarray(fk(robot, np.asarray(q, np.float32)), np.float64) - x, axis=-1) * 1e3

    # Duplicates: groups of (rounded) equal x; contradictions: a group whose labels disagree.
    key = np.round(x / SAME_X).astype(np.int64)
    _, inv, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    dup_rows = np.flatnonzero(counts[inv] > 1)
    contra = []
    for g in np.unique(inv[dup_rows]):
        rows = np.flatnonzero(inv == g)
        spread = np.abs(wrapped[rows] - wrapped[rows[0]]).max()
        if spread > SAME_Q:
            contra.append(rows)

    return {
        "n": int(n),
        "extent_m": {ax: [float(lo[i]), float(hi[i])] for i, ax in enumerate("xyz")},
        "degenerate_axes": degenerate,
        "out_of_limits": {
            "count": int(bad.size),
            "first": [int(i) for i in bad[:SHOW]],
            "per_joint": [int(c) for c in outside.sum(0)],
            "fixable_by_2pi": int(fixable[bad].sum()),
        },
        "fk_agreement_mm": {
            "median": float(np.median(err_mm)),
            "max": float(err_mm.max()),
            "worst": int(np.argmax(err_mm)),
        },
        "redundancy_switches": redundancy_switches(ds, jump_rad, q_min, q_max),
        "duplicates": {"count": int(dup_rows.size), "first": [int(i) for i in dup_rows[:SHOW]]},
        "contradictions": {"count": int(len(contra)), "first": [[int(i) for i in rows[:4]] for rows in contra[:SHOW]]},
    }


def format_report(report: dict) -> str:
    """A human-readable multi-line summary of ``inspect_dataset``'s dict."""
    r = report
    lines = [f"samples: {r['n']}"]
    ext = ", ".join(f"{ax} {lo:.4f}..{hi:.4f}" for ax, (lo, hi) in r["extent_m"].items())
    lines.append(f"workspace extent [m]: {ext}")
    if r["degenerate_axes"]:
        lines.append(
            f"degenerate axes (constant coordinate): {', '.join(r['degenerate_axes'])} "
            "-- its input normalisation needs a floor on the standard deviation"
        )
    o = r["out_of_limits"]
    if o["count"]:
        joints = ", ".join(f"joint {j + 1}: {c}" for j, c in enumerate(o["per_joint"]) if c)
        lines.append(
            f"outside the joint limits: {o['count']} samples ({joints}), first at {o['first']}; "
            f"{o['fixable_by_2pi']} of them are inside after a 2 pi shift (the same pose)"
        )
    else:
        lines.append("outside the joint limits: none")
    f = r["fk_agreement_mm"]
    lines.append(f"fk(q) vs x [mm]: median {f['median']:.4f}, max {f['max']:.4f} (sample {f['worst']})")
    s = r["redundancy_switches"]
    lines.append(
        f"redundancy switches (nearest neighbours > {s['threshold_rad']} rad apart): {s['count']} "
        f"({100 * s['frac']:.2f}%), first [i, j, rad]: {s['first']}"
    )
    if s["nn_dist_median_mm"] is not None:
        lines.append(
            f"nearest-neighbour spacing median {s['nn_dist_median_mm']:.3f} mm, "
            f"joint distance median {s['jump_median_rad']:.4f} rad"
        )
    d, c = r["duplicates"], r["contradictions"]
    lines.append(f"duplicates (same x): {d['count']} samples, first at {d['first']}")
    lines.append(f"contradictions (same x, different q): {c['count']} groups, first {c['first']}")
    return "\n".join(lines)


def _nn_jumps(ds: Dataset) -> np.ndarray:
    nn, _ = nearest_neighbours(ds.x)
    return np.linalg.norm(np.asarray(ds.q) - np.asarray(ds.q)[nn], axis=-1)


RELABEL_MODES = ("rest", "expert")


def relabel(
    robot: Robot, ds: Dataset, tool_axis=(0.0, 0.0, -1.0), mode: str = "rest", tol: float = 1e-4
) -> tuple[Dataset, dict]:
    """Re-solve a dataset's labels onto one consistent redundancy branch, the tool axis held.

    Every target is solved by ``bcjax.ik_jit`` with ``tool_axis`` held and the
    null-space pull toward the rest posture, without random restarts (so the
    labels are the one smooth branch of ``ik``: nearby targets, nearby
    angles). ``mode`` picks the seed: ``"rest"`` the rest posture for every
    target, ``"expert"`` the expert's own angles (wrapped into the limits
    by 2 pi shifts first). Targets the branch does not reach within ``tol``
    (and the default tilt tolerance) are dropped and counted.

    Args:
        robot: From ``load_panda``.
        ds: The recorded dataset, x (N, 3) [m], q (N, 7) [rad].
        tool_axis: Base-frame direction to hold the hand's z axis along, or
            None for position-only labels.
        mode: One of ``RELABEL_MODES``.
        tol: Position tolerance of a kept label [m].

    Returns:
        (Dataset of the kept samples in the original order, report dict:
        n_in, n_out, dropped indices (first 10), label change median/max [rad],
        nearest-neighbour switches > 0.5 rad before and after).
    """
    if mode not in RELABEL_MODES:
        raise InvalidArgumentError(f"relabel mode must be one of {RELABEL_MODES}, got {mode!r}")
    x = np.asarray(ds.x, np.float32)
    q_exp = wrap_into_limits(ds.q, np.asarray(robot.q_min), np.asarray(robot.q_max)).astype(np.float32)
    q_init = None if mode == "rest" else np.clip(q_exp, np.asarray(robot.q_min), np.asarray(robot.q_max))
    res = ik_jit(robot, x, q_init, restarts=0, tol=tol, tool_axis=tool_axis)
    ok = np.asarray(res.converged)
    new = Dataset(x=x[ok], q=np.asarray(res.q)[ok].astype(np.float32))
    change = np.linalg.norm(np.asarray(res.q)[ok] - q_exp[ok], axis=-1)
    report = {
        "mode": mode,
        "tool_axis": None if tool_axis is None else [float(v) for v in tool_axis],
        "n_in": int(len(x)),
        "n_out": int(ok.sum()),
        "dropped_first": [int(i) for i in np.flatnonzero(~ok)[:10]],
        "label_change_median_rad": float(np.median(change)) if change.size else 0.0,
        "label_change_max_rad": float(change.max()) if change.size else 0.0,
        "switches_before": int(np.sum(_nn_jumps(Dataset(x, q_exp)) > 0.5)),
        "switches_after": int(np.sum(_nn_jumps(new) > 0.5)) if len(new.x) > 1 else 0,
    }
    return new, report


def infer_tool_axis(robot: Robot, q, max_spread_deg: float = 1.0):
    """The base-frame direction the labels hold the hand's z axis along, or None if they do not hold one.

    Args:
        robot: From ``load_panda``.
        q: Labels (N, 7) [rad].
        max_spread_deg: Largest angle [deg] of any label's hand z axis from their mean direction.

    Returns:
        A unit axis as a tuple of 3 floats (snapped to a base axis such as
        (0, 0, -1) when within 0.01 deg of it), or None.
    """
    _, rot = fk_pose(robot, np.asarray(q, np.float32))
    z = np.asarray(rot, np.float64)[:, :, 2]
    mean = z.mean(0)
    if np.linalg.norm(mean) < 1e-6:
        return None
    mean /= np.linalg.norm(mean)
    if np.degrees(np.arccos(np.clip(z @ mean, -1.0, 1.0))).max() > max_spread_deg:
        return None
    snap = np.round(mean)
    if np.linalg.norm(snap) == 1.0 and np.degrees(np.arccos(np.clip(snap @ mean, -1, 1))) < 0.01:
        mean = snap + 0.0  # no negative zeros
    return tuple(float(v) for v in mean)


#: Share of nearest neighbours more than 0.5 rad apart above which labels are re-solved.
SWITCH_FRAC = 1e-3


def prepare_for_training(ds: Dataset, robot: Robot) -> tuple[Dataset, dict, list[str]]:
    """Detect what a dataset needs before training, apply it, and say what was chosen.

    Rules (each applied only when its finding is present):

    1. Labels outside the joint limits: shifted by 2 pi into them where that
       keeps the pose; the rest are dropped.
    2. Redundancy switches (> ``SWITCH_FRAC`` of nearest neighbours more than
       0.5 rad apart): labels re-solved by ``relabel`` onto one branch, with
       the tool axis the labels hold (``infer_tool_axis``) kept held; the
       loss becomes the task-space one (MSE + 100 |fk(pi(x)) - x|^2).
    3. A degenerate (constant) input axis: reported; the normalisation's
       standard-deviation floor keeps it finite.

    Returns:
        (the dataset to train on, TrainConfig overrides such as
        ``{"loss": "task", "task_weight": 100.0}``, log lines in words).
    """
    rep = inspect_dataset(ds, robot)
    notes, over = [], {}
    q_min, q_max = np.asarray(robot.q_min), np.asarray(robot.q_max)
    x, q = np.asarray(ds.x, np.float32), np.asarray(ds.q, np.float32)
    o = rep["out_of_limits"]
    if o["count"]:
        q = wrap_into_limits(q, q_min, q_max).astype(np.float32)
        keep = np.all((q >= q_min - 1e-6) & (q <= q_max + 1e-6), axis=1)
        notes.append(
            f"{o['count']} labels outside the joint limits (first at {o['first']}): "
            f"{o['fixable_by_2pi']} shifted by 2 pi into them (the same pose), {int((~keep).sum())} dropped"
        )
        x, q = x[keep], np.clip(q[keep], q_min, q_max)
    s = rep["redundancy_switches"]
    if s["frac"] > SWITCH_FRAC:
        axis = infer_tool_axis(robot, q)
        new, rr = relabel(robot, Dataset(x, q), tool_axis=axis, mode="rest")
        x, q = new.x, new.q
        held = "position only" if axis is None else f"hand z axis held along {tuple(round(v, 4) + 0.0 for v in axis)}"
        notes.append(
            f"{s['count']} redundancy switches ({100 * s['frac']:.2f}% of nearest neighbours > "
            f"{s['threshold_rad']} rad apart): labels re-solved onto one IK branch ({held}); "
            f"{rr['n_in'] - rr['n_out']} unreachable dropped; switches left {rr['switches_after']}; "
            "loss: task (MSE + 100 |fk(pi(x)) - x|^2)"
        )
        over = {"loss": "task", "task_weight": 100.0}
    if rep["degenerate_axes"]:
        notes.append(
            f"degenerate input axes {rep['degenerate_axes']} (constant coordinate): normalised with a "
            "standard-deviation floor"
        )
    if not notes:
        notes.append("labels in limits, no redundancy switches: trained as given")
    return Dataset(x.astype(np.float32), q.astype(np.float32)), over, notes
