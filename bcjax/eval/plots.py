"""The evaluation's figures: reference vs predicted vs simulated paths, joints, task-space error.

matplotlib with the Agg backend, each figure rendered to PNG bytes before
anything is written (the evaluation writes its files only once all of them exist).

Task-space errors are shown in millimetres, or in micrometres where they are
below ``MICRO_BELOW_MM`` (a refined policy's error is a few micrometres, which
"0.00 mm" would hide); metrics.json keeps millimetres whatever is shown.
"""

from __future__ import annotations

import io
import math

import numpy as np

from bcjax.robot.chain import N_JOINTS

#: The files ``make_plots`` returns.
PLOTS = ("path3d.png", "top_view.png", "joints.png", "task_error.png")
#: Errors [mm] below this are shown in micrometres.
MICRO_BELOW_MM = 0.1
#: The smallest y-range of a joint panel [rad]: a joint that barely moves stays a flat line, not
#: float noise magnified to fill the panel.
JOINT_MIN_SPAN_RAD = 0.05


def error_unit(scale_mm: float) -> tuple[str, float]:
    """The unit to show errors of typical size ``scale_mm`` [mm] in, and the factor from mm to it.

    Returns:
        ``("mm", 1.0)``, or ``("µm", 1e3)`` where ``scale_mm`` is finite and below MICRO_BELOW_MM.
    """
    if isinstance(scale_mm, (int, float, np.floating)) and math.isfinite(scale_mm) and abs(scale_mm) < MICRO_BELOW_MM:
        return "µm", 1e3
    return "mm", 1.0


def format_mm(v_mm: float) -> str:
    """An error given in mm as text with its unit: '1.234 mm', or '3.21 µm' below MICRO_BELOW_MM."""
    unit, f = error_unit(v_mm)
    return f"{v_mm * f:.2f} {unit}" if unit == "µm" else f"{v_mm:.3f} {unit}"


def joint_ylim(*series: np.ndarray, min_span: float = JOINT_MIN_SPAN_RAD) -> tuple[float, float] | None:
    """The y-range of a joint panel holding ``series`` [rad]: None (matplotlib's own) where their finite values
    span at least ``min_span``, else ``min_span`` centred on the middle of their range."""
    v = np.concatenate([np.ravel(np.asarray(s, np.float64)) for s in series if s is not None])
    v = v[np.isfinite(v)]
    if v.size == 0:
        return None
    lo, hi = float(v.min()), float(v.max())
    if hi - lo >= min_span:
        return None
    mid = (lo + hi) / 2
    return mid - min_span / 2, mid + min_span / 2


def _figure_bytes(fig) -> bytes:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def _title(metrics: dict) -> str:
    s = f"{metrics['traj']}: {metrics['n_points']} points, open loop mean {format_mm(metrics['task_err_mean_mm'])}"
    if metrics.get("closed_loop"):
        s += f", closed loop (sigma {metrics['sigma']:g}) mean {format_mm(metrics['sim_err_mean_mm'])}"
    return s


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def joints_figure(metrics: dict, arrays: dict):
    """The joints figure: q_ref, q_pred (and q_sim) against t, one panel per joint, each at least
    JOINT_MIN_SPAN_RAD high."""
    plt = _pyplot()
    t = arrays["t"]
    fig, axes = plt.subplots(N_JOINTS, 1, figsize=(8, 12), sharex=True)
    for j, ax in enumerate(axes):
        ax.plot(t, arrays["q_ref"][:, j], color="k", lw=2.0, label="ground truth (IK)")
        ax.plot(t, arrays["q_pred"][:, j], color="tab:blue", lw=1.2, ls="--", label="predicted")
        q_sim = arrays.get("q_sim")
        if q_sim is not None:
            ax.plot(t, q_sim[:, j], color="tab:red", lw=1.0, label="simulated")
        lim = joint_ylim(arrays["q_ref"][:, j], arrays["q_pred"][:, j], None if q_sim is None else q_sim[:, j])
        if lim is not None:
            ax.set_ylim(*lim)
        ax.set_ylabel(f"q{j + 1} [rad]")
        ax.ticklabel_format(axis="y", useOffset=False)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(
        f"{metrics['traj']}: joint MSE {metrics['joint_mse']:.3g} rad^2, "
        f"max step {metrics['max_joint_step_rad']:.3g} rad",
        fontsize=9,
        y=0.995,
    )
    fig.legend(
        *axes[0].get_legend_handles_labels(), loc="upper center", ncol=3, fontsize=8, bbox_to_anchor=(0.5, 0.975)
    )
    fig.tight_layout(rect=(0, 0, 1, 0.955))
    return fig


def _peak(e: np.ndarray) -> float:
    return float(np.nanmax(e)) if np.isfinite(e).any() else 0.0


def task_error_figure(metrics: dict, arrays: dict):
    """The task-space error against t (open loop, closed loop, the noise floor), in mm or, where every curve
    stays below MICRO_BELOW_MM, in µm. Where the closed-loop curves are millimetres and the open-loop one is
    micrometres (a refined policy), the open loop gets its own µm axis on the right, so that it is not a flat
    line at zero."""
    plt = _pyplot()
    t, x_ref, x_pred = arrays["t"], arrays["x_ref"], arrays["x_pred"]
    x_sim, x_nofb = arrays.get("x_sim"), arrays.get("x_sim_nofb")
    open_loop = (
        np.linalg.norm(x_pred - x_ref, axis=-1) * 1e3,
        dict(color="tab:blue", label="open loop |fk(q_pred) - x_ref|"),
    )
    closed = []
    if x_nofb is not None:
        closed.append(
            (np.linalg.norm(x_nofb - x_ref, axis=-1) * 1e3, dict(color="tab:orange", label="closed loop, no feedback"))
        )
    if x_sim is not None:
        closed.append(
            (
                np.linalg.norm(x_sim - x_ref, axis=-1) * 1e3,
                dict(
                    color="tab:red",
                    label="closed loop with feedback |x_sim - x_ref|"
                    if x_nofb is not None
                    else "closed loop |x_sim - x_ref|",
                ),
            )
        )
    floor = metrics.get("sim_floor_mean_mm")
    closed_peak = max([_peak(e) for e, _ in closed] + ([floor] if floor is not None else []), default=None)
    own_axis = (
        closed_peak is not None and error_unit(_peak(open_loop[0]))[0] == "µm" and error_unit(closed_peak)[0] == "mm"
    )
    curves = closed if own_axis else [open_loop, *closed]
    unit, f = error_unit(max([_peak(e) for e, _ in curves] + ([floor] if floor is not None else [])))
    fig, ax = plt.subplots(figsize=(8, 4))
    for e, kw in curves:
        ax.plot(t, e * f, **kw)
    if floor is not None:
        ax.axhline(floor * f, color="gray", ls=":", label="noise floor (exact IK commands), mean")
    ax.set_xlabel("t [s]"), ax.set_ylabel(f"task-space error [{unit}]")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    handles, labels = ax.get_legend_handles_labels()
    if own_axis:
        right = ax.twinx()
        e, kw = open_loop
        right.plot(t, e * 1e3, **{**kw, "label": kw["label"] + " [µm], right axis"})
        right.set_ylabel("open loop error [µm]", color="tab:blue")
        right.tick_params(axis="y", colors="tab:blue")
        right.set_ylim(bottom=0)
        h, lab = right.get_legend_handles_labels()
        handles, labels = h + handles, lab + labels
    ax.legend(handles, labels, fontsize=8)
    ax.set_title(_title(metrics), fontsize=9)
    return fig


def make_plots(metrics: dict, arrays: dict) -> dict[str, bytes]:
    """PNG bytes of the four figures, keyed by file name (PLOTS)."""
    plt = _pyplot()
    x_ref, x_pred = arrays["x_ref"], arrays["x_pred"]
    x_sim = arrays.get("x_sim")
    x_nofb = arrays.get("x_sim_nofb")
    out = {}
    style = {
        "ref": dict(color="k", lw=2.0, label="reference"),
        "pred": dict(color="tab:blue", lw=1.2, ls="--", label="predicted (open loop)"),
        "sim": dict(
            color="tab:red",
            lw=1.2,
            label="closed loop with feedback" if x_nofb is not None else "simulated (closed loop)",
        ),
        "nofb": dict(color="tab:orange", lw=1.0, label="closed loop, no feedback"),
    }

    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    for key, x in (("ref", x_ref), ("pred", x_pred), ("nofb", x_nofb), ("sim", x_sim)):
        if x is not None:
            ax.plot(x[:, 0], x[:, 1], x[:, 2], **style[key])
    ax.scatter(*x_ref[0], color="k", marker="o", s=20)
    ax.set_xlabel("x [m]"), ax.set_ylabel("y [m]"), ax.set_zlabel("z [m]")
    allx = np.concatenate([a for a in (x_ref, x_pred, x_sim, x_nofb) if a is not None])
    mid, half = (allx.max(0) + allx.min(0)) / 2, max((allx.max(0) - allx.min(0)).max() / 2, 0.01) * 1.1
    (
        ax.set_xlim(mid[0] - half, mid[0] + half),
        ax.set_ylim(mid[1] - half, mid[1] + half),
        ax.set_zlim(mid[2] - half, mid[2] + half),
    )
    ax.set_title(_title(metrics), fontsize=9)
    ax.legend(fontsize=8)
    out["path3d.png"] = _figure_bytes(fig)

    fig, ax = plt.subplots(figsize=(6, 6))
    for key, x in (("ref", x_ref), ("pred", x_pred), ("nofb", x_nofb), ("sim", x_sim)):
        if x is not None:
            ax.plot(x[:, 0], x[:, 1], **style[key])
    ax.plot(*x_ref[0, :2], "ko", ms=4)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]"), ax.set_ylabel("y [m]")
    ax.set_title("top view (XY)\n" + _title(metrics), fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    out["top_view.png"] = _figure_bytes(fig)

    out["joints.png"] = _figure_bytes(joints_figure(metrics, arrays))
    out["task_error.png"] = _figure_bytes(task_error_figure(metrics, arrays))

    if metrics.get("adapt_curve"):
        curve = metrics["adapt_curve"]
        fig, ax = plt.subplots(figsize=(6, 4))
        ax.plot(
            [c["s"] for c in curve],
            [c["task_err_mean_mm"] for c in curve],
            "o-",
            color="tab:green",
            label="open-loop mean error on the path",
        )
        ax.axhline(0.3, color="gray", ls=":", label="0.3 mm")
        ax.set(
            xlabel="adaptation time [s]",
            ylabel="task-space error [mm]",
            yscale="log",
            title=f"online adaptation: {metrics['traj']}",
        )
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
        out["adapt.png"] = _figure_bytes(fig)
    return out
