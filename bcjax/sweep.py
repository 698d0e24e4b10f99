"""Many seeds in one program: N policies trained at once with jax.vmap.

A user sweeping seeds (or comparing runs) would otherwise run ``bcjax.train``
N times; on a GPU the paper's 9000x64 full-batch GEMMs leave most of the chip
idle, so N models vmapped into one program run at several times the
model-epochs per second of one. Each model gets exactly what
``bcjax.train.train(dataclasses.replace(cfg, seed=s))`` gives it: its own
seeded split, normalisation, initialisation and epoch keys, and the same loss
and optimizer (``bcjax.train.make_chunk``, ``make_optimizer``). Only the
order of floating-point reductions may differ (vmap batches the products).

    results = train_seeds(cfg, seeds=range(16), ds=ds)
    params_0, metrics_0 = results.params[0], results.metrics[0]

Single device only (no sharding over a mesh); nothing is written to disk.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from bcjax.data import Dataset, load_dataset
from bcjax.model import fit_norm, identity_norm, init_params
from bcjax.robot import Robot, default_robot
from bcjax.train import TrainConfig, TrainState, evaluate, make_chunk, make_optimizer, split


class SweepResult(NamedTuple):
    """What ``train_seeds`` returns.

    Attributes:
        seeds: The seeds, in order.
        params: One parameter dict per seed (as ``bcjax.train.train`` returns).
        metrics: One held-out metrics dict per seed (``bcjax.train.evaluate``).
        train_s: Wall time of all chunks, the first (compiling) one included [s].
        first_chunk_s: Wall time of the first chunk, compile included [s].
        model_epochs_per_s: N * (epochs after the first chunk) / their wall time;
            None with a single chunk.
    """

    seeds: tuple[int, ...]
    params: list
    metrics: list
    train_s: float
    first_chunk_s: float
    model_epochs_per_s: float | None


def _check(cfg: TrainConfig, seeds: Sequence[int]) -> tuple[int, ...]:
    seeds = tuple(int(s) for s in seeds)
    if not seeds:
        raise ValueError("seeds must name at least one seed")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds must be distinct, got {seeds}")
    if cfg.resume or cfg.init_from:
        raise ValueError("train_seeds starts every model fresh: resume and init_from are not supported")
    return seeds


def _seed_setup(cfg: TrainConfig, robot: Robot, ds: Dataset, seed: int, opt):
    """train()'s set-up for one seed: (state, chunk key, train split, held-out split)."""
    tr, va = split(ds, cfg.val_frac, seed)
    k_init, key = jax.random.split(jax.random.PRNGKey(seed))
    norm = fit_norm(tr.x, tr.q) if cfg.normalize else identity_norm()
    params = init_params(k_init, cfg.hidden, cfg.loss == "nll", norm, robot.q_min, robot.q_max)
    state = TrainState(params, opt.init(params["net"]), jnp.asarray(0, jnp.int32))
    return state, key, tr, va


def train_seeds(
    cfg: TrainConfig,
    seeds: Sequence[int],
    ds: Dataset | None = None,
    robot: Robot | None = None,
    progress_fn: Callable[[dict], None] | None = None,
) -> SweepResult:
    """Train one policy per seed, all in one vmapped program.

    Args:
        cfg: The configuration shared by all models (its ``seed`` is ignored).
        seeds: Distinct seeds; seed s gets what ``train(replace(cfg, seed=s))``
            would (split, normalisation, initialisation, epoch keys).
        ds: The dataset; loaded from ``cfg.data`` if None.
        robot: The Panda; the default model if None.
        progress_fn: Called after every chunk with {epoch, loss (N,), elapsed_s}.

    Returns:
        A ``SweepResult`` with per-seed parameters and held-out metrics.

    Raises:
        ValueError: for no seeds, repeated seeds, or resume / init_from set.
    """
    seeds = _check(cfg, seeds)
    robot = robot or default_robot()
    ds = ds if ds is not None else load_dataset(cfg.data)
    n_tr = len(split(ds, cfg.val_frac, seeds[0])[0].x)  # the same for every seed
    opt = make_optimizer(cfg, max(1, n_tr // cfg.batch_size) if 0 < cfg.batch_size < n_tr else 1)
    setups = [_seed_setup(cfg, robot, ds, s, opt) for s in seeds]
    stack = lambda *xs: jnp.stack([jnp.asarray(x) for x in xs])  # noqa: E731
    state = jax.tree_util.tree_map(stack, *[s[0] for s in setups])
    keys = jnp.stack([s[1] for s in setups])
    x_tr = jnp.stack([jnp.asarray(s[2].x, jnp.float32) for s in setups])
    q_tr = jnp.stack([jnp.asarray(s[2].q, jnp.float32) for s in setups])
    chunk = jax.jit(jax.vmap(make_chunk(cfg, robot, n_tr, opt)), donate_argnums=0)
    fold = jax.vmap(jax.random.fold_in, in_axes=(0, None))

    n_chunks = -(-cfg.epochs // cfg.log_every)
    t0 = time.perf_counter()
    first_s = 0.0
    for c in range(n_chunks):
        state, (loss, _, _) = chunk(state, fold(keys, c * cfg.log_every), x_tr, q_tr)
        if c == 0:
            jax.block_until_ready(state)
            first_s = time.perf_counter() - t0
        if progress_fn is not None:
            progress_fn({"epoch": (c + 1) * cfg.log_every, "loss": np.asarray(loss[:, -1]),
                         "elapsed_s": time.perf_counter() - t0})
    jax.block_until_ready(state)
    total_s = time.perf_counter() - t0
    params = [jax.tree_util.tree_map(lambda a, i=i: a[i], state.params) for i in range(len(seeds))]
    metrics = [evaluate(robot, p, s[3]) for p, s in zip(params, setups)]
    rest = n_chunks - 1
    rate = len(seeds) * rest * cfg.log_every / (total_s - first_s) if rest else None
    return SweepResult(seeds, params, metrics, total_s, first_s, rate)
