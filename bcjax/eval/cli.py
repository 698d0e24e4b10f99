"""``python -m bcjax.eval``: the command line over bcjax.eval.evaluation."""

from __future__ import annotations

import sys

import bcjax  # noqa: F401  (first: sets the fast XLA CPU flags before JAX starts)
from bcjax._util.errors import BcjaxError
from bcjax.eval.config import UnreachableError, parse_args

# The evaluation (JAX, MJX, matplotlib) is imported after the arguments are parsed: --help answers at once.


def _limits(qd_max) -> str:
    """'2.175 / 2.61': the distinct joint velocity limits [rad/s], in joint order."""
    seen = []
    for v in qd_max:
        s = f"{float(v):g}"
        if s not in seen:
            seen.append(s)
    return " / ".join(seen)


def summary(metrics: dict) -> str:
    """A short text table of a run's figures.

    Each row of task-space errors is in mm, or in µm where its mean is below plots.MICRO_BELOW_MM (a refined
    policy's few micrometres would read 0.000 mm); metrics.json keeps mm.
    """
    from bcjax.eval.plots import error_unit, format_mm
    from bcjax.robot.chain import QD_MAX

    rows = [
        (
            "open loop |fk(q_pred) - x_ref|",
            metrics["task_err_mean_mm"],
            metrics["task_err_median_mm"],
            metrics["task_err_max_mm"],
        )
    ]
    if metrics.get("closed_loop"):
        rows.append(
            (
                f"closed loop |x_sim - x_ref| (sigma {metrics['sigma']:g})",
                metrics["sim_err_mean_mm"],
                metrics["sim_err_median_mm"],
                metrics["sim_err_max_mm"],
            )
        )
    w = max(len(r[0]) for r in rows)
    lines = [
        f"{metrics['traj']}: {metrics['n_points']} points, {metrics['path_length_m']:.3f} m in {metrics['duration_s']:.2f} s "
        f"({metrics['checkpoint']})",
        f"{'task-space error':<{w}}  {'mean':>8}  {'median':>8}  {'max':>8}",
    ]
    for name, *vals in rows:
        unit, f = error_unit(vals[0])
        spec = "8.2f" if unit == "µm" else "8.3f"
        lines.append(f"{name:<{w}}  " + "  ".join(f"{v * f:{spec}}" for v in vals) + f"  {unit}")
    qd_max = metrics.get("qd_max_rad_s", QD_MAX)
    line = (
        f"joint MSE {metrics['joint_mse']:.4g} rad^2; max joint step {metrics['max_joint_step_rad']:.4f} rad; "
        f"max joint velocity {metrics['max_joint_vel_rad_s']:.3f} rad/s (limits {_limits(qd_max)})"
    )
    if "ik_ref_err_max_mm" in metrics:
        line += f"; IK ground truth max err {format_mm(metrics['ik_ref_err_max_mm'])}"
    lines.append(line)
    if "baseline" in metrics:
        b = metrics["baseline"]
        lines.append(
            f"baseline: IK per waypoint {format_mm(b['ik_err_mean_mm'])} mean, {b['ik_us_per_waypoint_batched']:.2f} us/waypoint "
            f"batched, {b['ik_us_per_waypoint_single']:.0f} us single; policy {format_mm(b['policy_err_mean_mm'])} mean, "
            f"{b['policy_us_per_waypoint_batched']:.3f} us/waypoint batched, {b['policy_us_per_waypoint_single']:.0f} us single"
        )
    return "\n".join(lines)


def main(argv=None) -> None:
    cfg = parse_args(argv)
    from bcjax._util.lock import Terminated, exit_on_signal
    from bcjax.eval.evaluation import run
    from bcjax.eval.render import RenderError
    from bcjax.model.checkpoint import CheckpointError

    try:
        with exit_on_signal():  # SIGTERM/SIGHUP as an exception: temporaries and the lock file cleaned up
            metrics, _, written = run(cfg)
    except (BcjaxError, CheckpointError, UnreachableError, RenderError, ValueError, FileNotFoundError) as e:
        raise SystemExit(f"error: {e}") from None
    except KeyboardInterrupt as e:
        name = str(e) if isinstance(e, Terminated) else "SIGINT"
        print(
            f"bcjax.eval: stopped by {name}; {cfg.out_dir()} holds no part of this run's result "
            "(or all of it, if it came while the files were written)",
            file=sys.stderr,
        )
        raise SystemExit(128 + getattr(e, "signum", 2)) from None
    print(summary(metrics))
    print(f"wrote {cfg.out_dir()}/: {', '.join(p.name for p in written)}")
    if metrics["warnings"]:
        print("warnings:")
        for w in metrics["warnings"]:
            print(f"  - {w}")
