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
from collections.abc import Callable, Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from bcjax._util.errors import InvalidArgumentError
from bcjax.data.dataset import Dataset, load_dataset
from bcjax.model.network import fit_norm, freeze, identity_norm, init_params, thaw
from bcjax.robot.chain import Robot, default_robot
from bcjax.train.chunk import TrainState, evaluate, hyper, make_chunk, make_optimizer, split, steps_per_epoch
from bcjax.train.config import TrainConfig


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
        raise InvalidArgumentError("seeds must name at least one seed")
    if len(set(seeds)) != len(seeds):
        raise InvalidArgumentError(f"seeds must be distinct, got {seeds}")
    if cfg.resume or cfg.init_from:
        raise InvalidArgumentError("train_seeds starts every model fresh: resume and init_from are not supported")
    return seeds


def _seed_setup(cfg: TrainConfig, robot: Robot, ds: Dataset, seed: int, opt):
    """train()'s set-up for one seed: (state, chunk key, train split, held-out split)."""
    tr, va = split(ds, cfg.val_frac, seed)
    k_init, key = jax.random.split(jax.random.PRNGKey(seed))
    norm = fit_norm(tr.x, tr.q) if cfg.normalize else identity_norm()
    params = init_params(k_init, cfg.hidden, cfg.loss == "nll", norm, robot.q_min, robot.q_max)
    # thaw: each seed's norm as arrays (leaves), so that the seeds stack and vmap
    state = TrainState(thaw(params), opt.init(params["net"]), jnp.asarray(0, jnp.int32))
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
    ds = ds if ds is not None else load_dataset(cfg.data, warn=False)
    if cfg.prepare:  # what bcjax.train.train does to the data, so that each seed equals its own train() run
        from bcjax.data import audit

        ds, over, _ = audit.prepare_for_training(ds, robot)
        if over and cfg.loss == "mse":
            cfg = dataclasses.replace(cfg, **over)
    n_tr = len(split(ds, cfg.val_frac, seeds[0])[0].x)  # the same for every seed
    opt = make_optimizer(cfg, steps_per_epoch(cfg, n_tr))
    setups = [_seed_setup(cfg, robot, ds, s, opt) for s in seeds]
    stack = lambda *xs: jnp.stack([jnp.asarray(x) for x in xs])  # noqa: E731
    state = jax.tree_util.tree_map(stack, *[s[0] for s in setups])
    keys = jnp.stack([s[1] for s in setups])
    x_tr = jnp.stack([jnp.asarray(s[2].x, jnp.float32) for s in setups])
    q_tr = jnp.stack([jnp.asarray(s[2].q, jnp.float32) for s in setups])
    vmapped = {}  # chunk length -> the vmapped program (the last chunk may be shorter)

    def chunk(length: int):
        if length not in vmapped:
            # (state, key, x, q, robot, hyper); epoch e keyed fold_in(key, e)
            one = make_chunk(cfg, n_tr, length, models=len(seeds))
            vmapped[length] = jax.jit(jax.vmap(one, in_axes=(0, 0, 0, 0, None, None)), donate_argnums=0)
        return vmapped[length]

    t0 = time.perf_counter()
    first_s, epoch, n_chunks = 0.0, 0, 0
    while epoch < cfg.epochs:
        length = min(cfg.log_every, cfg.epochs - epoch)
        state, (loss, _, _) = chunk(length)(state, keys, x_tr, q_tr, robot, hyper(cfg))
        epoch, n_chunks = epoch + length, n_chunks + 1
        if n_chunks == 1:
            jax.block_until_ready(state)
            first_s, first_len = time.perf_counter() - t0, length
        if progress_fn is not None:
            progress_fn({"epoch": epoch, "loss": np.asarray(loss[:, -1]), "elapsed_s": time.perf_counter() - t0})
    jax.block_until_ready(state)
    total_s = time.perf_counter() - t0
    params = [freeze(jax.tree_util.tree_map(lambda a, i=i: a[i], state.params)) for i in range(len(seeds))]
    metrics = [evaluate(robot, p, s[3]) for p, s in zip(params, setups)]
    rest = cfg.epochs - first_len
    rate = len(seeds) * rest / (total_s - first_s) if rest else None
    return SweepResult(seeds, params, metrics, total_s, first_s, rate)
