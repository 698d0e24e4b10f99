"""Timing helpers shared by every benchmark target: medians of wall time, with JAX's async dispatch accounted for.

The rule for JAX callables (``time_jax``): the first call traces and compiles
(``compile_s`` is its time less one steady call), a second call is an
uncounted warm-up, then ``repeats`` calls are timed, each ended by
``block_until_ready``; the figure is the median.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from typing import Any

import jax
import numpy as np


def median_time(call: Callable[[], Any], repeats: int, budget_s: float | None = None) -> float:
    """Median seconds of ``repeats`` calls; stops early (after at least one) once ``budget_s`` is spent."""
    times = []
    t_start = time.perf_counter()
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        call()
        times.append(time.perf_counter() - t0)
        if budget_s is not None and time.perf_counter() - t_start > budget_s:
            break
    return statistics.median(times)


def time_jax(fn: Callable, args: tuple, repeats: int) -> tuple[float, float, Any]:
    """(median seconds per call, compile seconds, output) of a JAX callable.

    ``fn`` is called as users call it (a jitted function, or a wrapper such as
    ``ik_jit`` that validates its inputs and then calls a jitted one). The
    first call traces and compiles: ``compile_s`` is its time less one steady
    call. A second, untimed call is the warm-up; then ``repeats`` timed calls,
    each ended by ``block_until_ready``.
    """
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    first_s = time.perf_counter() - t0
    jax.block_until_ready(fn(*args))
    sec = median_time(lambda: jax.block_until_ready(fn(*args)), repeats)
    return sec, max(first_s - sec, 0.0), out


def latencies_us(call: Callable[[], Any], n: int) -> np.ndarray:
    """Wall time of n back-to-back calls [us] (each call blocks until its result is ready)."""
    call()
    call()
    out = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        call()
        out[i] = time.perf_counter() - t0
    return out * 1e6


def latency_figures(prefix: str, us: np.ndarray) -> dict:
    return {f"{prefix}latency_us_median": float(np.median(us)), f"{prefix}latency_us_p99": float(np.quantile(us, 0.99))}


def is_oom(e: Exception) -> bool:
    return "RESOURCE_EXHAUSTED" in str(e) or "Out of memory" in str(e) or isinstance(e, MemoryError)


def time_budgeted(fn: Callable, args: tuple, repeats: int, budget_s: float) -> tuple[float, float]:
    """time_jax's rule within a budget: (median seconds, compile seconds).

    The warm-up call is skipped where the first (compiling) call alone took a
    quarter of the budget, and the timed repeats stop (after at least one)
    once half the budget is spent: a large batch costs two or three calls, not
    ``repeats + 2``.
    """
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first_s = time.perf_counter() - t0
    if first_s < budget_s / 4:
        jax.block_until_ready(fn(*args))
    sec = median_time(lambda: jax.block_until_ready(fn(*args)), repeats, budget_s=budget_s / 2)
    return sec, max(first_s - sec, 0.0)
