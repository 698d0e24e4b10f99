"""Task-space feedback (bcjax.sim.simulate_feedback) on squares 0.1-0.3 m, yaw 0-45 deg, 0.1 m/s.

    python experiments/feedback_squares.py [--checkpoint runs/default] [--gain G] [--lead S]

Prints one JSON line per (square, sigma): open loop, closed loop without feedback, with
feedback (mean / max mm) and the noise floor (exact IK commands, same noise and seed).
"""

import argparse
import json

import jax
import numpy as np

import bcjax  # noqa: F401  (first: XLA flags)
from bcjax.eval import ground_truth, traj
from bcjax.model import policy
from bcjax.model.checkpoint import load_params
from bcjax.sim import dynamics as sim


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--checkpoint", default="runs/default")
    ap.add_argument("--gain", type=float, default=sim.FEEDBACK_GAIN)
    ap.add_argument("--lead", type=float, default=sim.FEEDBACK_LEAD)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    robot = bcjax.load_panda()
    params, _, _ = load_params(a.checkpoint)
    for side, yaw in [(0.1, 0.0), (0.15, 0.0), (0.2, 30.0), (0.3, 45.0), (0.1, 20.0)]:
        path = traj.square(side=side, yaw=np.radians(yaw))
        q_ref, _ = ground_truth(robot, path.x)
        q_pred = np.asarray(policy(params, path.x.astype(np.float32)), np.float64)
        ol = sim.hand_error_mm(robot, q_pred, path.x)
        for sigma in (0.0, 0.5):
            key = jax.random.PRNGKey(a.seed)
            q_nofb, _ = sim.simulate(robot, path.t, q_pred, key, sigma)
            q_fb, _ = sim.simulate_feedback(robot, params, path.t, path.x, key, sigma, gain=a.gain, lead=a.lead)
            e0, e1 = sim.hand_error_mm(robot, q_nofb, path.x), sim.hand_error_mm(robot, q_fb, path.x)
            floor = sim.sim_floor_mean_mm(robot, path.t, path.x, q_ref, key, sigma)
            print(
                json.dumps(
                    {
                        "side_m": side,
                        "yaw_deg": yaw,
                        "sigma": sigma,
                        "gain": a.gain,
                        "lead_s": a.lead,
                        "open_mean_mm": round(float(ol.mean()), 3),
                        "open_max_mm": round(float(ol.max()), 3),
                        "nofb_mean_mm": round(float(e0.mean()), 3),
                        "nofb_max_mm": round(float(e0.max()), 3),
                        "fb_mean_mm": round(float(e1.mean()), 3),
                        "fb_max_mm": round(float(e1.max()), 3),
                        "sim_floor_mean_mm": round(floor, 3),
                        "fb_over_floor": round(float(e1.mean()) / floor, 3),
                    }
                ),
                flush=True,
            )


if __name__ == "__main__":
    main()
