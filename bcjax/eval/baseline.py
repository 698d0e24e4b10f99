"""The traditional alternative to the policy: IK per waypoint, timed against the policy on the same path."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from bcjax._util import timing
from bcjax.eval.buckets import PATH_BUCKET, fk_jit, pad_rows
from bcjax.ik_solver.solve import ik_jit
from bcjax.model.checkpoint import Policy
from bcjax.robot.chain import Robot


def _time(fn, repeats: int) -> float:
    """Median seconds of ``fn()`` (timing.time_jax's rule: compile and warm-up uncounted)."""
    return timing.time_jax(fn, (), repeats)[0]


def ik_baseline(
    robot: Robot, x_ref: np.ndarray, policy: Policy | None = None, repeats: int = 5, single: int = 32
) -> dict:
    """The traditional alternative: bcjax.ik solving every waypoint on its own.

    IK runs with its default options (rest-posture seed, random restarts),
    jitted; compile time is excluded (one warm-up call), and the figure is the
    median of ``repeats`` calls. ``*_batched`` solves the whole path in one
    call (throughput; the path padded to a multiple of PATH_BUCKET waypoints
    by repeating its last one, the time divided by the padded count, so that
    paths of similar length share a compile); ``*_single`` calls the solver
    (or the policy) on one waypoint at a time, for the first ``single``
    waypoints (latency, the median).

    Args:
        robot: From ``load_panda``.
        x_ref: Waypoints, shape (T, 3) [m].
        policy: Also time the policy (and its task error) on the same waypoints.
        repeats: Timed calls per figure.
        single: Waypoints timed one by one.

    Returns:
        ik_err_mean_mm, ik_err_max_mm, ik_converged_frac, ik_us_per_waypoint_batched,
        ik_us_per_waypoint_single and, with a policy, the policy_* counterparts.
    """
    x_ref = np.asarray(x_ref, np.float64)
    n = x_ref.shape[0]
    x = jnp.asarray(pad_rows(x_ref, PATH_BUCKET), jnp.float32)
    m = x.shape[0]
    res = ik_jit(robot, x)
    err = np.asarray(res.err, np.float64)[:n] * 1e3
    out = {
        "n_waypoints": int(n),
        "batch": int(m),
        "ik_err_mean_mm": float(err.mean()),
        "ik_err_max_mm": float(err.max()),
        "ik_converged_frac": float(np.mean(np.asarray(res.converged)[:n])),
        "ik_us_per_waypoint_batched": _time(lambda: ik_jit(robot, x).q, repeats) / m * 1e6,
    }
    xs = [x[i] for i in range(min(single, n))]
    out["ik_us_per_waypoint_single"] = float(
        np.median([_time(lambda xi=xi: ik_jit(robot, xi).q, 1) for xi in xs]) * 1e6
    )
    if policy is not None:
        q = policy(x)
        perr = np.linalg.norm(np.asarray(fk_jit(robot, q), np.float64)[:n] - x_ref, axis=-1) * 1e3
        out.update(
            {
                "policy_err_mean_mm": float(perr.mean()),
                "policy_err_max_mm": float(perr.max()),
                "policy_us_per_waypoint_batched": _time(lambda: policy(x), repeats) / m * 1e6,
                "policy_us_per_waypoint_single": float(
                    np.median([_time(lambda xi=xi: policy(xi), 1) for xi in xs]) * 1e6
                ),
            }
        )
    out["device"] = jax.devices()[0].device_kind
    return out
