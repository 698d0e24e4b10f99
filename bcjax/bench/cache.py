"""The cache target: what JAX's persistent compilation cache saves a command line's second run.

``python -m bcjax.bench cache`` runs the same closed-loop evaluation (``python -m bcjax.eval --traj
square --closed-loop``) in fresh processes: once with the cache off, then ``--cache-runs`` times a pair
with a fresh, empty cache folder, cold (it compiles and writes) and warm (it reads). Each time is the
wall time of the whole process, as a user waits for it (``*_cpu_s``: its CPU time, steadier on a shared
host). The goal (issue 33): ``warm_over_cold`` at most ``goal_warm_over_cold``.

The checkpoint is ``--checkpoint`` where it holds one, else a fresh network of the paper's layout saved
in a temporary folder (what is compiled depends on the network's layout, not on its weights).
"""

from __future__ import annotations

import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from bcjax._util.cache import ENV_SWITCH, JAX_ENV
from bcjax._util.errors import BcjaxError
from bcjax.bench import report
from bcjax.bench.config import Config

#: The evaluation timed, as a user types it (the checkpoint, the output and the cache are added).
EVAL = ("--traj", "square", "--closed-loop")
#: The most a warm run may take, as a fraction of the cold one (issue 33).
GOAL_WARM_OVER_COLD = 0.4


def tiny_checkpoint(path: Path, seed: int = 0) -> Path:
    """A checkpoint of a fresh (untrained) network of the default layout at ``path``."""
    import jax

    from bcjax.model import checkpoint
    from bcjax.model.network import init_params
    from bcjax.robot.chain import default_robot

    robot = default_robot()
    params = init_params(jax.random.PRNGKey(seed), q_min=robot.q_min, q_max=robot.q_max)
    return checkpoint.save(path, params, {}, {}, {})


def _env() -> dict[str, str]:
    """This process's environment without the settings of a compilation cache: the runs get bcjax's own."""
    drop = {*JAX_ENV.values(), ENV_SWITCH}
    return {k: v for k, v in os.environ.items() if k not in drop}


def _children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def timed_eval(checkpoint: Path, out: Path, cache: list[str]) -> tuple[float, float]:
    """(wall, CPU) time of one ``python -m bcjax.eval`` process [s]; ``cache``: its compilation-cache flags.

    The CPU time (user + system, all threads) is the steadier figure on a host whose cores other jobs share.
    """
    cmd = [
        sys.executable,
        "-m",
        "bcjax.eval",
        *EVAL,
        "--checkpoint",
        str(checkpoint),
        "--out",
        str(out),
        "--quiet",
        *cache,
    ]
    cpu0, t0 = _children_cpu_s(), time.perf_counter()
    r = subprocess.run(cmd, env=_env(), capture_output=True, text=True, check=False)
    wall, cpu = time.perf_counter() - t0, _children_cpu_s() - cpu0
    if r.returncode != 0:
        tail = " | ".join(r.stderr.strip().splitlines()[-3:])
        raise BcjaxError(f"bench cache: {' '.join(cmd)} exited {r.returncode}: {tail}")
    return wall, cpu


def _entries(folder: Path) -> tuple[int, int]:
    """(files, bytes) of a cache folder, JAX's entries only."""
    files = [p for p in folder.rglob("*") if p.is_file() and not p.name.startswith(".")]
    return len(files), sum(p.stat().st_size for p in files)


def bench_cache(cfg: Config) -> dict[str, Any]:
    """Wall times of the same evaluation with the cache off, cold and warm, and warm / cold."""
    from bcjax.model.checkpoint import is_checkpoint

    res: dict[str, Any] = {
        **report.common(),
        "command": " ".join(["python -m bcjax.eval", *EVAL]),
        "goal_warm_over_cold": GOAL_WARM_OVER_COLD,
    }
    with tempfile.TemporaryDirectory(prefix="bcjax-bench-cache-") as tmp:
        tmp = Path(tmp)
        if is_checkpoint(cfg.checkpoint):
            ckpt, res["checkpoint"] = Path(cfg.checkpoint), cfg.checkpoint
        else:
            ckpt, res["checkpoint"] = tiny_checkpoint(tmp / "ckpt", cfg.seed), "fresh network (no --checkpoint)"
        report.log("cache: the evaluation with the cache off")
        res["off_s"], res["off_cpu_s"] = timed_eval(ckpt, tmp / "out-off", ["--no-compile-cache"])
        cold, warm = [], []
        for i in range(cfg.cache_runs):
            folder = tmp / f"jax-{i}"
            flags = ["--compile-cache-dir", str(folder)]
            report.log(f"cache: run {i + 1}/{cfg.cache_runs}, cold (an empty cache folder)")
            cold.append(timed_eval(ckpt, tmp / f"out-cold-{i}", flags))
            res["cache_entries"], res["cache_bytes"] = _entries(folder)
            report.log(f"cache: run {i + 1}/{cfg.cache_runs}, warm")
            warm.append(timed_eval(ckpt, tmp / f"out-warm-{i}", flags))
    res.update(
        runs=cfg.cache_runs,
        cold_s=statistics.median(w for w, _ in cold),
        warm_s=statistics.median(w for w, _ in warm),
        cold_cpu_s=statistics.median(c for _, c in cold),
        warm_cpu_s=statistics.median(c for _, c in warm),
        cold_all_s=[w for w, _ in cold],
        warm_all_s=[w for w, _ in warm],
    )
    res["warm_over_cold"] = res["warm_s"] / res["cold_s"]
    res["warm_over_cold_cpu"] = res["warm_cpu_s"] / res["cold_cpu_s"]
    res["warm_over_off"] = res["warm_s"] / res["off_s"]
    res["cold_over_off"] = res["cold_s"] / res["off_s"]  # what writing the entries costs
    res["saved_s"] = res["cold_s"] - res["warm_s"]
    return res
