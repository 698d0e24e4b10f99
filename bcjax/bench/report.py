"""What every benchmark result carries (device, versions, host load) and its markdown form."""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import re
import time
from pathlib import Path
from typing import Any

import numpy as np

#: The benchmark command line; markdown headers name it with the arguments of the run.
COMMAND = "python -m bcjax.bench"


logger = logging.getLogger("bcjax.bench")


def platform() -> str:
    import jax  # in each function, not at import: ``python -m bcjax.bench --help`` starts no JAX

    return jax.devices()[0].platform


def size(cfg_value: int | None, cpu: int, gpu: int) -> int:
    """A size from the command line, else the platform default."""
    if cfg_value is not None:
        return int(cfg_value)
    return cpu if platform() == "cpu" else gpu


def device_info() -> dict[str, str]:
    import jax

    d = jax.devices()[0]
    return {"kind": d.device_kind, "platform": d.platform}


def device_name() -> str:
    """jax.devices()[0].device_kind as a file name: 'NVIDIA H100 80GB HBM3' -> 'nvidia-h100-80gb-hbm3'."""
    import jax

    name = re.sub(r"[^A-Za-z0-9._]+", "-", jax.devices()[0].device_kind).strip("-._").lower()
    return name or "unknown"


#: Memory bandwidth [bytes/s] of the devices bcjax is measured on (vendor figures), for "fraction of the bound".
BANDWIDTH = {"NVIDIA H100 80GB HBM3": 3.35e12, "NVIDIA H200": 4.8e12}


#: Dense FP32 peak [FLOP/s] of those devices (vendor figures, SXM parts, no sparsity), for the training bound.
PEAK_FP32 = {"NVIDIA H100 80GB HBM3": 67e12, "NVIDIA H200": 67e12}


def fraction_of_bandwidth(items_per_s: float, bytes_per_item: float) -> float | None:
    """items/s x bytes/item as a fraction of this device's memory bandwidth; None where it is not known."""
    import jax as _jax

    bw = BANDWIDTH.get(_jax.devices()[0].device_kind)
    return None if bw is None else items_per_s * bytes_per_item / bw


def fraction_of_fp32_peak(items_per_s: float, flop_per_item: float) -> float | None:
    """items/s x FLOP/item as a fraction of this device's FP32 peak; None where it is not known."""
    import jax as _jax

    peak = PEAK_FP32.get(_jax.devices()[0].device_kind)
    return None if peak is None else items_per_s * flop_per_item / peak


def common() -> dict[str, Any]:
    """Fields of every result: the device and versions (``main`` adds the host load)."""
    import jax

    return {
        "device": device_info(),
        "jax_version": jax.__version__,
        "host_cpus": os.cpu_count(),
    }


def cpu_pressure() -> float | None:
    """Linux PSI 'some' CPU pressure over the last 60 s [%]: the share of time tasks waited for a core."""
    try:
        line = Path("/proc/pressure/cpu").read_text().splitlines()[0]
        return float(dict(kv.split("=") for kv in line.split()[1:])["avg60"])
    except (OSError, ValueError, KeyError, IndexError):
        return None


@contextlib.contextmanager
def environ(name: str, value: str):
    """The environment variable ``name`` set to ``value`` inside the block, restored after it."""
    old = os.environ.get(name)
    os.environ[name] = value
    try:
        yield
    finally:
        if old is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = old


def log(*args) -> None:
    """A progress line on stderr through logging (``bcjax.bench: ...``); one starting 'warning: ' is a warning."""
    text = " ".join(str(a) for a in args)
    if text.startswith("warning: "):
        logger.warning("%s", text[len("warning: ") :])
    else:
        logger.info("%s", text)


def clean(v):
    """JSON-safe figures: numpy scalars to Python, floats to 4 significant digits, non-finite to None."""
    if isinstance(v, dict):
        return {str(k): clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [clean(x) for x in v]
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        v = float(v)
        return float(f"{v:.4g}") if math.isfinite(v) else None
    return v


def _flat(d: dict, prefix: str = "") -> list[tuple[str, Any]]:
    rows = []
    for k, v in d.items():
        if isinstance(v, dict):
            rows += _flat(v, f"{prefix}{k}.")
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            for i, x in enumerate(v):
                rows += _flat(x, f"{prefix}{k}[{i}].")
        else:
            rows.append((prefix + k, v))
    return rows


def cell(v) -> str:
    if isinstance(v, float) and abs(v) >= 1000:
        s = f"{v:,.0f}"
    elif isinstance(v, (list, tuple, bool, dict)) or v is None:
        s = json.dumps(v)
    else:
        s = str(v)
    return s.replace("|", chr(92) + "|")


def _is_rows(v) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def write_markdown(path: Path, results: dict[str, dict], command: str = COMMAND) -> None:
    """Write ``to_markdown(results, command)`` to ``path`` atomically."""
    from bcjax._util.atomic import write_text

    write_text(path, to_markdown(results, command))


def to_markdown(results: dict[str, dict], command: str = COMMAND) -> str:
    """Markdown tables, one per target, of the (cleaned) figures; a list of rows (dicts) gets its own table.

    The header names the device, jax's version, the command that made the figures and the time.
    """
    import jax

    dev = device_info()
    lines = [
        f"# bcjax benchmarks: {dev['kind']} ({dev['platform']})",
        "",
        f"jax {jax.__version__}; `{command}`; {time.strftime('%Y-%m-%d %H:%M %Z')}.",
        "",
    ]
    for name, figs in results.items():
        lines += [f"## {name}", "", "| figure | value |", "|---|---|"]
        tables = {k: v for k, v in figs.items() if _is_rows(v)}
        for k, v in _flat({k: v for k, v in figs.items() if k not in tables}):
            if k.startswith("device.") or k == "jax_version":
                continue
            lines.append(f"| {k} | {cell(v)} |")
        lines.append("")
        for k, rows in tables.items():
            cols = list(dict.fromkeys(c for r in rows for c in r))
            lines += [f"### {name}: {k}", "", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
            lines += ["| " + " | ".join(cell(r.get(c)) if c in r else "" for c in cols) + " |" for r in rows]
            lines.append("")
    return "\n".join(lines)
