"""Paths padded to buckets of points, so that paths of similar length share one compiled function."""

from __future__ import annotations

import jax
import numpy as np

from bcjax.robot.kinematics import fk

#: Paths are padded (repeating their last point) to a multiple of this many
#: points (and simulations to a multiple of bcjax.sim.SIM_BUCKET steps), so
#: that paths of similar length share one compiled function.
PATH_BUCKET = 256

#: fk jitted once for the evaluation's padded paths.
fk_jit = jax.jit(fk)


def pad_rows(a: np.ndarray, bucket: int) -> np.ndarray:
    """Repeat the last row of ``a`` up to a multiple of ``bucket`` rows."""
    n = a.shape[0]
    m = -(-n // bucket) * bucket
    return np.concatenate([a, np.repeat(a[-1:], m - n, axis=0)]) if m > n else a
