"""Throughput benchmarks and peer comparisons: ``python -m bcjax.bench <what>``.

One module per target (``fk``, ``ik``, ``train``, ``policy``, ``rollout``,
``scaling``), shared timing (``timing``) and reporting (``report``), the
peers (``peers``) and the options (``config``).

Prints ONE JSON object of figures to stdout (progress goes to stderr); with
``what = all`` the object is keyed by target (every target but ``scaling``,
unless ``--with-scaling``, and ``cache``). ``--markdown [PATH]`` also writes
the figures as markdown tables (default ``bench/<device-name>.md``, the file
``make bench`` keeps per machine).

Timing rules, the same for every target unless its entry below says otherwise: the first call traces and compiles
(``compile_s`` is its time less one steady call), a second call is a warm-up
that is not counted, then ``repeats`` calls are timed with
``block_until_ready``; the figure is the median. Peers (pytorch-kinematics on
CPU torch, timed at 1 thread and at torch's default, the faster reported; CPU
MuJoCo) get a warm-up call too. Rates are items per second at the reported
batch size. Every result records the host's CPU pressure: on a shared CPU
host, timings taken under load are low and noisy. Unlike the other command lines,
the benchmarks run without bcjax's persistent compilation cache, so that every
``compile_s`` is a compile (``compile_cache_dir`` in each result says which cache,
if any, JAX used: one a user set through JAX's own variables is still honoured);
the ``cache`` target measures the cache itself.

Targets (each ``bcjax.bench.<name>.bench_<name>(cfg) -> dict``, listed in
``TARGETS``; adding one is a module plus a line there):

* ``fk``: bcjax.fk (chain FK on the MJX model), bcjax.fk_mjx (the full
  mjx.kinematics path), pytorch-kinematics FK and a Python loop of CPU
  ``mujoco.mj_kinematics``, with the largest position difference to each peer.
* ``ik``: bcjax.ik_jit with default options on targets from fk of random
  in-limit configurations and on workspace-uniform targets, and
  pytorch-kinematics' ``PseudoInverseIK`` on a subset of the same random
  configurations (full poses), its success judged by our own position check.
* ``train``: the paper's run (3-64-64-64-7 ReLU MLP, MSE, Adam 1e-3, full
  batch, 10,000 epochs) with bcjax.train's compiled chunks (make_chunk, AOT
  compiled: ``compile_s`` is the compile alone) vs the paper's eager PyTorch
  loop on the same data (CUDA where JAX runs on a GPU and torch has it, else
  CPU). ``bcjax_s`` and ``torch_s`` are always for 10,000 epochs: on CPU each
  loop stops once ``--train-budget-s`` is spent and the figure is its
  per-epoch time times 10,000 (``*_extrapolated``, ``*_epochs_run``). On a
  GPU also the same loop at TF32 (``xla_tf32_s``) and through the fused
  Pallas kernel (bcjax.model.kernel: ``fused_s``, ``fused_tf32_s``, and ``fused_tf32x3_s``,
  float32-grade products on the tensor cores), each with
  its final loss from the same initialisation; and 64 models at once
  (bcjax.train.sweep, ``--train-seeds``) through XLA and the kernel, as
  ``seeds_*_model_epochs_per_s``.
* ``policy``: batch-1 latency of the jitted policy (Policy object, pure
  ``jit(policy)``, numpy in and out) and batched throughput, vs the same
  weights in a PyTorch module on CPU.
* ``rollout``: bcjax.sim.sde.rollout steps/s (forward) and the gradient of
  sde_loss w.r.t. the commands, vs a Python ``mujoco.mj_step`` loop and
  ``mujoco.rollout`` (C++, threads) on the same constraint-free model, with
  the deterministic trajectories compared; with ``--fused`` (the default)
  also the impedance rows through the fused step (``impedance_fused_*``,
  BCJAX_FUSE=1).
* ``scaling`` (only when named, or ``all --with-scaling``): IK, FK, rollout
  (MJX's step as written and, with ``--fused``, the fused step) and training
  throughput at batch 1e3, 1e4, ... up to a cap, each as a fraction of the
  bound it is up against where the device is known; with ``--markdown`` also
  a log-log plot ``scaling_<device-name>.png``.
* ``cache`` (only when named): wall times of the same ``python -m bcjax.eval
  --traj square --closed-loop`` in fresh processes, with the compilation cache
  off, cold (an empty cache folder) and warm, and ``warm_over_cold``
  (bcjax.bench.cache).
"""

from __future__ import annotations

import contextlib
import importlib
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

from bcjax._util.cache import active_dir
from bcjax.bench import report
from bcjax.bench.config import Config


def _lazy(module: str, name: str) -> Callable:
    """bcjax.bench.<module>.<name>, imported at its first call: ``--help`` imports no target (and no JAX)."""

    def call(*args, **kwargs):
        return getattr(importlib.import_module(f"bcjax.bench.{module}"), name)(*args, **kwargs)

    call.__name__ = call.__qualname__ = name
    return call


#: Benchmark targets: name -> bench_<name>(cfg) -> dict of figures.
TARGETS: dict[str, Callable[[Config], dict]] = {
    name: _lazy(name, f"bench_{name}") for name in ("fk", "ik", "train", "policy", "rollout", "scaling", "cache")
}
plot_scaling = _lazy("scaling", "plot_scaling")
#: Targets that ``all`` leaves out: scaling unless ``--with-scaling`` is given, cache always (it runs
#: several evaluations in fresh processes, minutes on a CPU).
ON_REQUEST = ("scaling", "cache")


def run(cfg: Config, command: str = report.COMMAND) -> dict:
    """Run ``cfg.what`` (or every target for 'all'): the figures of one target, or a dict keyed by target."""
    names = (
        [t for t in TARGETS if t not in ON_REQUEST or (t == "scaling" and cfg.with_scaling)]
        if cfg.what == "all"
        else [cfg.what]
    )
    pressure = report.cpu_pressure()
    if pressure is not None and pressure > 20:
        report.log(
            f"warning: CPU pressure {pressure:.0f}% over the last minute: other jobs share this host's cores, "
            "CPU timings (torch's at 2+ threads above all) will be low and noisy"
        )
    results = {}
    # Anything a library prints goes to stderr: stdout carries the JSON only.
    with contextlib.redirect_stdout(sys.stderr):
        for name in names:
            t0 = time.perf_counter()
            figs = TARGETS[name](cfg)
            # The 1-minute load average as the target ends: on a shared CPU host, a load above
            # host_cpus means the timings were contended (other processes took cores).
            figs["host_load_1m"] = os.getloadavg()[0]
            figs["host_cpu_pressure_avg60"] = report.cpu_pressure()
            figs["compile_cache_dir"] = active_dir()  # a compile_s figure is a cache read where it held the program
            results[name] = report.clean(figs)
            report.log(f"{name}: done in {time.perf_counter() - t0:.1f} s")
    if cfg.markdown is not None:
        path = Path(cfg.markdown) if cfg.markdown else Path("bench") / f"{report.device_name()}.md"
        report.write_markdown(path, results, command)
        report.log(f"markdown written to {path}")
        if "scaling" in results:
            png = path.parent / f"scaling_{report.device_name()}.png"
            plot_scaling(results["scaling"], png)
            report.log(f"scaling plot written to {png}")
    return results if cfg.what == "all" else results[cfg.what]


__all__ = ["Config", "ON_REQUEST", "TARGETS", "run"]
