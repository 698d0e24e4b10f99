"""What the view plays: one evaluated run (paths, joint trajectories, figures).

A ``Replay`` comes either from ``bcjax.eval.evaluate`` (computed in the page)
or from a finished eval directory (``trajectory.npz`` + ``metrics.json``,
read with no recomputation: ``load_eval``). ``metrics_markdown`` renders the
figures of metrics.json for the GUI panel.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from bcjax._util.errors import InvalidArgumentError, MissingFileError
from bcjax.robot.chain import N_JOINTS

#: Joint trajectories the arm can follow, in order of preference for the default.
ARMS = ("simulated", "predicted", "ground truth")
_ARM_KEYS = {"simulated": "q_sim", "predicted": "q_pred", "ground truth": "q_ref"}


@dataclasses.dataclass(frozen=True, eq=False)
class Replay:
    """One run to show.

    Attributes:
        t: Timestamps (T,) [s].
        x_ref: Reference path (T, 3) [m].
        x_pred: Open-loop hand trace fk(q_pred) (T, 3) [m].
        x_sim: Simulated hand trace (T, 3) [m], or None where the run was open loop.
        q: Joint trajectories (T, 7) [rad] by ARMS name ("predicted",
            "ground truth" and, closed loop, "simulated").
        metrics: The run's metrics.json dict.
        source: Where it came from (a directory, or "computed in the page").
    """

    t: np.ndarray
    x_ref: np.ndarray
    x_pred: np.ndarray
    x_sim: np.ndarray | None
    q: dict[str, np.ndarray]
    metrics: dict
    source: str

    @property
    def n_frames(self) -> int:
        return int(self.t.shape[0])

    @property
    def default_arm(self) -> str:
        """The simulated arm where there is one, else the predicted one."""
        return next(a for a in ARMS if a in self.q)


def from_arrays(metrics: dict, arrays: dict[str, Any], source: str) -> Replay:
    """A Replay of evaluate()'s (metrics, arrays), or of a trajectory.npz's arrays.

    Raises:
        ValueError: Naming the array that is missing or has the wrong shape.
    """

    def arr(key, width, required=True):
        if key not in arrays:
            if required:
                raise InvalidArgumentError(f"{source}: array {key!r} is missing")
            return None
        a = np.asarray(arrays[key], np.float64)
        if a.ndim != 2 or a.shape[1] != width:
            raise InvalidArgumentError(f"{source}: array {key!r} must have shape (T, {width}), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise InvalidArgumentError(f"{source}: array {key!r} holds NaN or inf")
        return a

    x_ref = arr("x_ref", 3)
    n = len(x_ref)
    if n < 1:
        raise InvalidArgumentError(f"{source}: the run has no points")
    found = {"x_ref": x_ref, "x_pred": arr("x_pred", 3), "x_sim": arr("x_sim", 3, False)}
    q = {name: arr(key, N_JOINTS, name == "predicted") for name, key in _ARM_KEYS.items()}
    q = {k: v for k, v in q.items() if v is not None}
    for k, v in list(found.items()) + [(f"q ({name})", v) for name, v in q.items()]:
        if v is not None and len(v) != n:
            raise InvalidArgumentError(f"{source}: {k} has {len(v)} rows, x_ref has {n}")
    if "t" in arrays:
        t = np.asarray(arrays["t"], np.float64).reshape(-1)
        if t.shape != (n,) or not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0):
            raise InvalidArgumentError(f"{source}: t must be {n} finite non-decreasing timestamps [s]")
    else:  # older runs: spread the recorded duration evenly
        dur = float(metrics.get("duration_s", 0.01 * (n - 1))) if isinstance(metrics, dict) else 0.01 * (n - 1)
        t = np.linspace(0.0, dur, n)
    return Replay(
        t=t,
        x_ref=x_ref,
        x_pred=found["x_pred"],
        x_sim=found["x_sim"],
        q=q,
        metrics=metrics if isinstance(metrics, dict) else {},
        source=source,
    )


def load_eval(directory) -> Replay:
    """Read a finished eval directory (``python -m bcjax.eval --out DIR``): trajectory.npz and metrics.json.

    Raises:
        FileNotFoundError: If the directory or either file is missing.
        ValueError: If a file is corrupt or its arrays malformed (naming which).
    """
    d = Path(directory)
    if not d.is_dir():
        raise MissingFileError(f"eval directory not found: {d}")
    npz, mj = d / "trajectory.npz", d / "metrics.json"
    for f in (npz, mj):
        if not f.is_file():
            raise MissingFileError(
                f"{d} is not a finished eval: {f.name} is missing (run python -m bcjax.eval --out {d})"
            )
    try:
        metrics = json.loads(mj.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise InvalidArgumentError(f"{mj} is corrupt: {e}") from e
    if not isinstance(metrics, dict):
        raise InvalidArgumentError(f"{mj} must hold a JSON object, got {type(metrics).__name__}")
    try:
        with np.load(npz, allow_pickle=False) as f:
            arrays = {k: f[k] for k in f.files}
    except Exception as e:  # zipfile / pickle / OSError variants
        raise InvalidArgumentError(f"{npz} is corrupt: {e}") from e
    return from_arrays(metrics, arrays, str(d))


# ---------------------------------------------------------------------------
# The figures panel

#: The format of an error in mm: two decimals, or three significant digits below 0.1 mm (a refined
#: policy's few micrometres would read 0.00).
_MM = "mm"
#: (metrics key, label, format) shown first, in this order; every other scalar follows.
_MAIN = (
    ("traj", "path", "{}"),
    ("n_points", "points", "{:d}"),
    ("path_length_m", "length [m]", "{:.3f}"),
    ("duration_s", "duration [s]", "{:.2f}"),
    ("joint_mse", "joint MSE [rad^2]", "{:.3g}"),
    ("task_err_mean_mm", "open loop mean [mm]", _MM),
    ("task_err_median_mm", "open loop median [mm]", _MM),
    ("task_err_max_mm", "open loop max [mm]", _MM),
    ("sigma", "sigma [rad/s/sqrt(s)]", "{:g}"),
    ("sim_err_mean_mm", "closed loop mean [mm]", _MM),
    ("sim_err_median_mm", "closed loop median [mm]", _MM),
    ("sim_err_max_mm", "closed loop max [mm]", _MM),
    ("max_joint_vel_rad_s", "max joint velocity [rad/s]", "{:.3f}"),
    ("n_outside_workspace", "points outside workspace", "{:d}"),
)
_SKIP = {"config", "workspace", "warnings", "qd_max_rad_s", "checkpoint", "baseline"}


def _fmt(v, fmt: str = "{:.4g}") -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    if isinstance(v, (list, tuple)):
        return ", ".join(_fmt(x, "{:.3g}") for x in v)
    if fmt == _MM and isinstance(v, (int, float)):
        return f"{v:.2f}" if abs(v) >= 0.1 else f"{v:.3g}"
    try:
        return fmt.format(v)
    except (ValueError, TypeError):
        return str(v)


def metrics_markdown(metrics: dict) -> str:
    """The figures of a metrics.json as a markdown table (main figures first, then the rest), plus its warnings."""
    rows, seen = [], set()
    for key, label, fmt in _MAIN:
        if key in metrics:
            rows.append((label, _fmt(metrics[key], fmt)))
            seen.add(key)
    for key, v in metrics.items():
        if key in seen or key in _SKIP or isinstance(v, dict):
            continue
        rows.append((key, _fmt(v)))
    for key, v in (metrics.get("baseline") or {}).items():
        rows.append((f"baseline {key}", _fmt(v)))
    ws = metrics.get("workspace")
    lines = ["| figure | value |", "| --- | --- |"] + [f"| {a} | {b} |" for a, b in rows]
    if isinstance(ws, dict) and all(k in ws for k in "xyz"):
        lines.insert(
            2,
            "| workspace [m] | "
            + ", ".join(f"{k} {_fmt(ws[k][0], '{:.3f}')}..{_fmt(ws[k][1], '{:.3f}')}" for k in "xyz")
            + " |",
        )
    warnings = metrics.get("warnings") or []
    if warnings:
        lines += ["", "**warnings**", ""] + [f"- {w}" for w in warnings]
    return "\n".join(lines)
