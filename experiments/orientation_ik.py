"""Hand-down IK (bcjax.ik with tool_axis) against the issue-12 goals.

    python experiments/orientation_ik.py [--n 10000]

Prints one JSON object: the share of targets uniform in the box x 0.2..0.6,
y -0.3..0.3, z 0.3..0.7 solved within 0.1 mm and 0.1 degree inside the
limits (checked here from fk_pose, not from the solver's own flags), and the
largest joint change between consecutive targets 1 mm apart along 20 cm
lines (all lines, and only pairs whose targets are at least 2 cm inside the
hand-down reach, i.e. both ends and their 20 mm neighbours solved; also for 3 and 4 cm).

It also certifies targets that no hand-down posture reaches (``reach_certificate``), so that the
solver's misses can be told apart from the box's corners outside the hand-down workspace.
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

import bcjax
from bcjax.robot import fk_pose

LINES = [
    ((0.30, -0.10, 0.40), (1, 1, 1)),
    ((0.40, -0.10, 0.50), (0, 1, 0)),
    ((0.40, 0.00, 0.35), (0, 0, 1)),
    ((0.60, 0.30, 0.70), (-1, -1, -1)),
    ((0.20, -0.30, 0.50), (1, 0, 0)),
    ((0.20, 0.30, 0.30), (1, -1.5, 1)),
    ((0.60, -0.30, 0.30), (-1, 1, 1)),
    ((0.25, 0.0, 0.70), (1, 0, -1)),
]


def _closest_point(p1, d1, p2, d2):
    """The midpoint of the closest points of the lines p1 + s d1 and p2 + t d2 (..., 3), and their gap [m]."""
    w = p1 - p2
    a, b, c = (d1 * d1).sum(-1), (d1 * d2).sum(-1), (d2 * d2).sum(-1)
    d, e = (d1 * w).sum(-1), (d2 * w).sum(-1)
    s = (b * e - c * d) / (a * c - b * b)
    t = (a * e - b * d) / (a * c - b * b)
    u, v = p1 + s[..., None] * d1, p2 + t[..., None] * d2
    return (u + v) / 2, np.linalg.norm(u - v, axis=-1)


def reach_certificate(robot, x: np.ndarray, tol_m: float = 1e-4, tol_deg: float = 0.1) -> dict:
    """Targets x (N, 3) [m] that no hand-down posture inside the limits reaches within the tolerances.

    The argument, with every number measured on the model here (nothing from a table):
    - the axes of joints 1 and 2 meet in a fixed point S (the shoulder), those of joints 5 and 6 in
      a point W (the wrist) fixed on link 5; joints 1-3 turn about axes through S, so |S - W|
      depends on q4 alone, and over q4's range it spans [d_lo, d_hi];
    - in the flange frame W sits at a fixed height h below the flange along its z axis and at a
      fixed distance r from that axis. Hand down (flange z = -z of the base), W lies on the
      horizontal circle of radius r around x + (0, 0, h);
    - so x is out of reach when the whole circle is farther from S than d_hi (or nearer than
      d_lo), with a margin for the position and tilt tolerances.
    This is a necessary condition only: targets it does not certify may still be unreachable.
    """
    from bcjax.robot.kinematics import _walk_chain  # the chain's joint origins and axes

    def frames(q):
        xe, _, origins, axes, batch, _ = _walk_chain(robot, jnp.asarray(q, jnp.float32))

        def arr(v):  # components (3 arrays or floats) -> (..., 3) float64
            return np.asarray(
                jnp.stack([jnp.broadcast_to(jnp.asarray(c, jnp.float32), batch) for c in v], -1), np.float64
            )

        return arr(xe), [arr(o) for o in origins], [arr(a) for a in axes]

    lo, hi = np.asarray(robot.q_min, np.float64), np.asarray(robot.q_max, np.float64)
    q = np.random.default_rng(0).uniform(lo, hi, (4096, 7))
    flange, o, a = frames(q)
    s, gap_s = _closest_point(o[0], a[0], o[1], a[1])
    w, gap_w = _closest_point(o[4], a[4], o[5], a[5])
    rot = np.asarray(jax.jit(fk_pose)(robot, jnp.asarray(q, jnp.float32))[1], np.float64)
    w_flange = np.einsum("nji,nj->ni", rot, w - flange)  # W in the flange frame
    r, h = np.linalg.norm(w_flange[:, :2], axis=-1), -w_flange[:, 2]
    q4 = np.zeros((4001, 7))
    q4[:, 3] = np.linspace(lo[3], hi[3], 4001)
    _, o4, a4 = frames(q4)
    d4 = np.linalg.norm(
        _closest_point(o4[4], a4[4], o4[5], a4[5])[0] - _closest_point(o4[0], a4[0], o4[1], a4[1])[0], axis=-1
    )
    d_all = np.linalg.norm(w - s, axis=-1)
    checks = {
        "axes_gap_max_m": float(max(gap_s.max(), gap_w.max())),
        "shoulder_spread_m": float(np.ptp(s, 0).max()),
        "wrist_offset_spread_m": float(max(np.ptp(r), np.ptp(h))),
        "dist_vs_q4_max_m": float(np.abs(d_all - np.interp(q[:, 3], q4[:, 3], d4)).max()),
    }
    s0, r0, h0, d_lo, d_hi = s[0], float(r.mean()), float(h.mean()), float(d4.min()), float(d4.max())
    c = np.asarray(x, np.float64) + np.array([0.0, 0.0, h0])
    rho, dz = np.linalg.norm(c[:, :2] - s0[:2], axis=-1), c[:, 2] - s0[2]
    near, far = np.sqrt((rho - r0) ** 2 + dz**2), np.sqrt((rho + r0) ** 2 + dz**2)
    margin = tol_m + h0 * np.radians(tol_deg) + 1e-5  # the tolerances move W by at most this [m]
    out = (near > d_hi + margin) | (far < d_lo - margin)
    return {
        "unreachable": out,
        "wrist_radius_m": r0,
        "wrist_height_m": h0,
        "shoulder_wrist_range_m": [d_lo, d_hi],
        "checks": checks,
    }


def main(argv=None) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=10_000)
    args = ap.parse_args(argv)
    robot = bcjax.load_panda()
    x = np.random.default_rng(0).uniform((0.2, -0.3, 0.3), (0.6, 0.3, 0.7), (args.n, 3)).astype(np.float32)
    t0 = time.perf_counter()
    res = bcjax.ik_jit(robot, x, tool_axis=(0.0, 0.0, -1.0))
    jax.block_until_ready(res.q)
    solve_s = time.perf_counter() - t0
    q = np.asarray(res.q)
    p, r = (np.asarray(a) for a in jax.jit(fk_pose)(robot, q))
    err = np.linalg.norm(p - x, axis=-1)
    tilt = np.degrees(np.arccos(np.clip(-r[:, 2, 2], -1.0, 1.0)))
    inside = np.all((q >= np.asarray(robot.q_min)) & (q <= np.asarray(robot.q_max)), axis=-1)
    ok = (err <= 1e-4) & (tilt <= 0.1) & inside
    pts = []
    for p0, d in LINES:
        d = np.asarray(d, float) / np.linalg.norm(d)
        pts.append(np.asarray(p0) + np.arange(201)[:, None] * 0.001 * d)
    xl = np.concatenate(pts).astype(np.float32)
    rl = bcjax.ik_jit(robot, xl, tool_axis=(0.0, 0.0, -1.0))
    ql = np.asarray(rl.q).reshape(len(LINES), 201, 7)
    cl = np.asarray(rl.converged).reshape(len(LINES), 201)
    all_max, n_pairs = 0.0, 0
    by_margin = {mm: [0.0, 0] for mm in (20, 30, 40)}  # max joint step and pair count per margin
    for i in range(len(LINES)):
        dq = np.abs(np.diff(ql[i], axis=0)).max(-1)
        both = cl[i][1:] & cl[i][:-1]
        all_max = max(all_max, float(dq[both].max()) if both.any() else 0.0)
        n_pairs += int(both.sum())
        for mm, acc in by_margin.items():
            # "Inner": every target within mm samples (1 mm each) on either side solved too.
            solved = np.convolve(~cl[i], np.ones(2 * mm + 1), mode="same") == 0
            inner = both & solved[1:] & solved[:-1]
            acc[0] = max(acc[0], float(dq[inner].max()) if inner.any() else 0.0)
            acc[1] += int(inner.sum())
    inner_max, n_inner = by_margin[20]
    cert = reach_certificate(robot, x)
    unreach = cert.pop("unreachable")
    out = {
        "n": args.n,
        "ok_frac": float(ok.mean()),
        "converged_frac": float(np.asarray(res.converged).mean()),
        "certified_unreachable": int(unreach.sum()),
        "ok_of_certified_unreachable": int((ok & unreach).sum()),
        "ok_frac_of_not_certified": float(ok[~unreach].mean()),
        "failures_not_certified": x[~ok & ~unreach].round(4).tolist(),
        "reach_certificate": cert,
        "err_max_mm_of_ok": float(err[ok].max() * 1e3),
        "tilt_max_deg_of_ok": float(tilt[ok].max()),
        "solve_s_incl_compile": solve_s,
        "failures_first": x[~ok][:5].round(4).tolist(),
        "line_pairs": n_pairs,
        "line_max_joint_step_rad_per_mm": all_max,
        "inner_line_pairs": n_inner,
        "inner_line_max_joint_step_rad_per_mm": inner_max,
        "inner_line_max_joint_step_by_margin_mm": {
            mm: {"max_rad_per_mm": v, "pairs": n} for mm, (v, n) in by_margin.items()
        },
        "device": str(jax.devices()[0]),
        "jax": jax.__version__,
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
