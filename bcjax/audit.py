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

Everything is numpy on the host except fk; nothing here raises on a
well-formed Dataset, whatever its content (a single sample, all equal x, ...).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from bcjax.data import Dataset
from bcjax.robot import Robot, fk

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
        "fk_agreement_mm": {"median": float(np.median(err_mm)), "max": float(err_mm.max()),
                            "worst": int(np.argmax(err_mm))},
        "redundancy_switches": redundancy_switches(ds, jump_rad, q_min, q_max),
        "duplicates": {"count": int(dup_rows.size), "first": [int(i) for i in dup_rows[:SHOW]]},
        "contradictions": {"count": int(len(contra)),
                           "first": [[int(i) for i in rows[:4]] for rows in contra[:SHOW]]},
    }


def format_report(report: dict) -> str:
    """A human-readable multi-line summary of ``inspect_dataset``'s dict."""
    r = report
    lines = [f"samples: {r['n']}"]
    ext = ", ".join(f"{ax} {lo:.4f}..{hi:.4f}" for ax, (lo, hi) in r["extent_m"].items())
    lines.append(f"workspace extent [m]: {ext}")
    if r["degenerate_axes"]:
        lines.append(f"degenerate axes (constant coordinate): {', '.join(r['degenerate_axes'])} "
                     "-- its input normalisation needs a floor on the standard deviation")
    o = r["out_of_limits"]
    if o["count"]:
        joints = ", ".join(f"joint {j + 1}: {c}" for j, c in enumerate(o["per_joint"]) if c)
        lines.append(f"outside the joint limits: {o['count']} samples ({joints}), first at {o['first']}; "
                     f"{o['fixable_by_2pi']} of them are inside after a 2 pi shift (the same pose)")
    else:
        lines.append("outside the joint limits: none")
    f = r["fk_agreement_mm"]
    lines.append(f"fk(q) vs x [mm]: median {f['median']:.4f}, max {f['max']:.4f} (sample {f['worst']})")
    s = r["redundancy_switches"]
    lines.append(f"redundancy switches (nearest neighbours > {s['threshold_rad']} rad apart): {s['count']} "
                 f"({100 * s['frac']:.2f}%), first [i, j, rad]: {s['first']}")
    if s["nn_dist_median_mm"] is not None:
        lines.append(f"nearest-neighbour spacing median {s['nn_dist_median_mm']:.3f} mm, "
                     f"joint distance median {s['jump_median_rad']:.4f} rad")
    d, c = r["duplicates"], r["contradictions"]
    lines.append(f"duplicates (same x): {d['count']} samples, first at {d['first']}")
    lines.append(f"contradictions (same x, different q): {c['count']} groups, first {c['first']}")
    return "\n".join(lines)
