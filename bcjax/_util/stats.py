"""Error statistics, the one definition every report uses (training, evaluation, benchmarks)."""

from __future__ import annotations

import numpy as np

from bcjax._util.errors import InvalidArgumentError


def error_stats_mm(err_m, prefix: str = "") -> dict[str, float]:
    """Mean, median, p95 and max of distances, in millimetres.

    Args:
        err_m: Distances, any shape [m]; NaN counts (it makes every figure NaN, never hides).
        prefix: Key prefix, e.g. ``"task_err_"`` -> ``task_err_mean_mm``.

    Returns:
        ``{prefix}mean_mm``, ``{prefix}median_mm``, ``{prefix}p95_mm``, ``{prefix}max_mm`` as floats.

    Raises:
        ValueError: for an empty input.
    """
    e = np.asarray(err_m, np.float64).ravel() * 1e3
    if e.size == 0:
        raise InvalidArgumentError("error_stats_mm of no distances")
    return {
        f"{prefix}mean_mm": float(e.mean()),
        f"{prefix}median_mm": float(np.median(e)),
        f"{prefix}p95_mm": float(np.quantile(e, 0.95)),
        f"{prefix}max_mm": float(e.max()),
    }
