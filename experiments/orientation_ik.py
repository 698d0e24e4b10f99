"""Hand-down IK (bcjax.ik with tool_axis) against the issue-12 goals.

    python experiments/orientation_ik.py [--n 10000]

Prints one JSON object: the share of targets uniform in the box x 0.2..0.6,
y -0.3..0.3, z 0.3..0.7 solved within 0.1 mm and 0.1 degree inside the
limits (checked here from fk_pose, not from the solver's own flags), and the
largest joint change between consecutive targets 1 mm apart along 20 cm
lines (all lines, and only pairs whose targets are at least 2 cm inside the
hand-down reach, i.e. both ends and their 20 mm neighbours solved).
"""

from __future__ import annotations

import argparse
import json
import time

import bcjax
import jax
import numpy as np

from bcjax.robot import fk_pose

LINES = [((0.30, -0.10, 0.40), (1, 1, 1)), ((0.40, -0.10, 0.50), (0, 1, 0)), ((0.40, 0.00, 0.35), (0, 0, 1)),
         ((0.60, 0.30, 0.70), (-1, -1, -1)), ((0.20, -0.30, 0.50), (1, 0, 0)), ((0.20, 0.30, 0.30), (1, -1.5, 1)),
         ((0.60, -0.30, 0.30), (-1, 1, 1)), ((0.25, 0.0, 0.70), (1, 0, -1))]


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
    all_max, inner_max, n_pairs, n_inner = 0.0, 0.0, 0, 0
    for i in range(len(LINES)):
        dq = np.abs(np.diff(ql[i], axis=0)).max(-1)
        both = cl[i][1:] & cl[i][:-1]
        # "Inner": every target within 20 samples (20 mm) on either side solved too.
        solved = np.convolve(~cl[i], np.ones(41), mode="same") == 0
        inner = both & solved[1:] & solved[:-1]
        all_max = max(all_max, float(dq[both].max()) if both.any() else 0.0)
        inner_max = max(inner_max, float(dq[inner].max()) if inner.any() else 0.0)
        n_pairs += int(both.sum())
        n_inner += int(inner.sum())
    out = {"n": args.n, "ok_frac": float(ok.mean()), "converged_frac": float(np.asarray(res.converged).mean()),
           "err_max_mm_of_ok": float(err[ok].max() * 1e3), "tilt_max_deg_of_ok": float(tilt[ok].max()),
           "solve_s_incl_compile": solve_s, "failures_first": x[~ok][:5].round(4).tolist(),
           "line_pairs": n_pairs, "line_max_joint_step_rad_per_mm": all_max,
           "inner_line_pairs": n_inner, "inner_line_max_joint_step_rad_per_mm": inner_max,
           "device": str(jax.devices()[0]), "jax": jax.__version__}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
