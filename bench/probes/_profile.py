"""The probes' profile: one call traced with jax.profiler, the device's kernel events summed by name."""
import glob
import tempfile
import time
from collections import defaultdict

import jax
from jax.profiler import ProfileData


def device_kernels(call, top: int = 25) -> dict:
    """Trace one ``call()`` (blocking on its result); the GPU streams' kernels, busiest first.

    Returns {wall_us_traced, device_busy_us, kernel_launches, distinct_kernels, gpu_lines, top: [{name,
    count, us, share, us_per_launch}]}; with no GPU planes (a CPU) the sums are zero.
    """
    with tempfile.TemporaryDirectory() as d:
        with jax.profiler.trace(d):
            t0 = time.perf_counter()
            jax.block_until_ready(call())
            wall = time.perf_counter() - t0
        path = glob.glob(f"{d}/**/*.xplane.pb", recursive=True)[-1]
        data = ProfileData.from_file(path)
    by_name = defaultdict(lambda: [0, 0.0])
    busy, lines = 0.0, []
    for plane in data.planes:
        if not plane.name.startswith("/device:GPU"):
            continue
        for line in plane.lines:
            lines.append(line.name)
            if "Stream" not in line.name:
                continue
            for e in line.events:
                by_name[e.name][0] += 1
                by_name[e.name][1] += e.duration_ns / 1e3
                busy += e.duration_ns / 1e3
    ranked = sorted(by_name.items(), key=lambda kv: -kv[1][1])
    return {"wall_us_traced": wall * 1e6, "device_busy_us": busy,
            "kernel_launches": sum(c for c, _ in by_name.values()), "distinct_kernels": len(by_name),
            "gpu_lines": sorted(set(lines)),
            "top": [{"name": k[:120], "count": c, "us": round(us, 1), "share": round(us / busy, 4) if busy else None,
                     "us_per_launch": round(us / c, 2)} for k, (c, us) in ranked[:top]]}
