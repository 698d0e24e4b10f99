"""One compiled chunk of training epochs: the optimiser, the loss, the held-out figures.

A chunk is ``log_every`` epochs as one jitted call (lax.scan), cached by the options that shape the
program, so runs of the same shapes share one compile (bcjax.train.loop and bcjax.train.sweep use it).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from bcjax._util.errors import InvalidArgumentError
from bcjax._util.stats import error_stats_mm
from bcjax.data.dataset import Dataset
from bcjax.ik_solver.solve import refine
from bcjax.model import kernel as mlp_kernel
from bcjax.model import loss as bc_loss
from bcjax.model.network import policy, thaw
from bcjax.robot.chain import Robot
from bcjax.robot.kinematics import fk
from bcjax.sim import sde
from bcjax.train.config import TrainConfig


class TrainState(NamedTuple):
    params: dict
    opt_state: optax.OptState
    epoch: jax.Array


def split(ds: Dataset, val_frac: float, seed: int) -> tuple[Dataset, Dataset]:
    """Seeded train / held-out split (at least one sample in each)."""
    if len(ds.x) < 2:
        raise InvalidArgumentError(f"cannot split {len(ds.x)} sample(s) into training and held-out sets")
    perm = np.random.default_rng(seed).permutation(len(ds.x))
    n_val = min(len(ds.x) - 1, max(1, int(round(val_frac * len(ds.x)))))
    v, t = perm[:n_val], perm[n_val:]
    return Dataset(ds.x[t], ds.q[t]), Dataset(ds.x[v], ds.q[v])


def imitation_loss(cfg: TrainConfig, robot: Robot, params, x, q):
    """The imitation term of the configuration (bcjax.model.loss.imitation_loss with cfg's loss, weight, precision)."""
    return bc_loss.imitation_loss(
        cfg.loss, robot, params, x, q, task_weight=cfg.task_weight, precision=cfg.net_precision
    )


def make_optimizer(cfg: TrainConfig, steps_per_epoch: int = 1) -> optax.GradientTransformation:
    """Adam with the paper's constants; the learning rate constant or cosine-decayed."""
    lr = cfg.lr
    if cfg.lr_schedule == "cosine":
        lr = optax.cosine_decay_schedule(cfg.lr, cfg.epochs * steps_per_epoch, alpha=cfg.lr_final)
    return optax.adam(lr, b1=cfg.b1, b2=cfg.b2, eps=cfg.eps)


class Hyper(NamedTuple):
    """The numbers a compiled training chunk takes as arguments, not constants: lambda and sigma."""

    lam: jax.Array
    sigma: jax.Array


def hyper(cfg: TrainConfig) -> Hyper:
    """``Hyper`` of a configuration (float32 scalars)."""
    return Hyper(jnp.float32(cfg.lam), jnp.float32(cfg.sde.sigma))


def program_key(cfg: TrainConfig) -> TrainConfig:
    """The options that shape the compiled training program.

    Paths, seed and resume do not; lambda and sigma are arguments (``Hyper``), so only
    whether lambda > 0 does.
    """
    return dataclasses.replace(
        cfg,
        data="",
        out="",
        resume=False,
        init_from="",
        seed=0,
        save_every_s=0.0,
        save_every_frac=0.0,
        seeds=1,
        lam=float(cfg.lam > 0),
        sde=dataclasses.replace(cfg.sde, sigma=0.0),
    )


def steps_per_epoch(cfg: TrainConfig, n: int) -> int:
    """Optimizer steps per epoch on n training samples."""
    return n // cfg.batch_size if 0 < cfg.batch_size < n else 1


def make_chunk(cfg: TrainConfig, n: int, length: int | None = None, models: int = 1):
    """The compiled training chunk: ``length`` epochs (default log_every) as one jitted call.

    ``chunk(state, key, x, q, robot, hyper) -> (state, (loss, imit, sde))`` with the
    data x (n, 3), q (n, 7), the robot and ``hyper(cfg)`` (lambda, sigma) as arguments,
    not constants folded into the program; epoch e uses the key ``fold_in(key, e)``, so any split
    of a run into chunks (a resume, a shorter last chunk) gives the same
    result. The function is cached: runs with the same program options and
    shapes share one compile. ``models``: how many networks the caller trains at once under jax.vmap
    (bcjax.train.sweep); the fused kernel's schedule depends on it (bcjax.model.kernel.steps_for), nothing else.
    """
    models = int(models) if cfg.net_kernel == "pallas" else 1
    return _make_chunk(program_key(cfg), int(n), int(length or cfg.log_every), models)


@functools.lru_cache(maxsize=16)
def _make_chunk(cfg: TrainConfig, n: int, length: int, models: int):
    if cfg.net_kernel == "pallas":
        return _make_fused_chunk(cfg, n, length, models)
    bs = cfg.batch_size if 0 < cfg.batch_size < n else n
    n_batches = n // bs
    scfg = cfg.sde
    opt = make_optimizer(cfg, steps_per_epoch(cfg, n))

    # The SDE term every epoch from the start needs no runtime branch (a
    # lax.cond around the rollout gradient doubles its compile time).
    always_sde = cfg.sde_every == 1 and cfg.sde_start == 0

    def objective(net, fixed, robot, x, xb, qb, key, use_sde, hp: Hyper):
        params = {**fixed, "net": net}  # normalisation and limits are not trained
        imit = imitation_loss(cfg, robot, params, xb, qb)
        if cfg.lam <= 0:
            return imit, (imit, jnp.zeros(()))
        idx = jax.random.choice(key, n, (cfg.sde_batch,), replace=n < cfg.sde_batch)
        s = x[idx]
        k2 = jax.random.fold_in(key, 1)

        def posture(s_):
            q_s = policy(params, s_)
            return refine(robot, s_, q_s, steps=cfg.refine) if cfg.refine else q_s

        def term_fn():
            q_s = posture(s)
            term = sde.sde_loss(robot, q_s, s, k2, dataclasses.replace(scfg, sigma=hp.sigma))
            if cfg.sde_smooth <= 0:
                return term, jnp.zeros(())
            return term, bc_loss.roughness(posture, s, jax.random.fold_in(key, 2))

        zero = (jnp.zeros(()), jnp.zeros(()))
        term, rough = term_fn() if always_sde else jax.lax.cond(use_sde, term_fn, lambda: zero)
        return imit + hp.lam * term + cfg.sde_smooth * rough, (imit, term)

    grad_fn = jax.value_and_grad(objective, has_aux=True)

    def epoch(state: TrainState, key, x, q, robot, hp):
        use_sde = (state.epoch >= cfg.sde_start) & (state.epoch % cfg.sde_every == 0)
        perm = jax.random.permutation(key, n) if n_batches > 1 else jnp.arange(n)

        def step(carry, i):
            params, opt_state = carry
            sl = jax.lax.dynamic_slice_in_dim(perm, i * bs, bs)
            net, fixed = params["net"], {k: v for k, v in params.items() if k != "net"}
            (loss, (imit, term)), g = grad_fn(
                net, fixed, robot, x, x[sl], q[sl], jax.random.fold_in(key, i), use_sde, hp
            )
            upd, opt_state = opt.update(g, opt_state, net)
            return ({**fixed, "net": optax.apply_updates(net, upd)}, opt_state), (loss, imit, term)

        (params, opt_state), (loss, imit, term) = jax.lax.scan(
            step, (state.params, state.opt_state), jnp.arange(n_batches)
        )
        return TrainState(params, opt_state, state.epoch + 1), (loss.mean(), imit.mean(), term.mean())

    def chunk(state, key, x, q, robot, hp: Hyper):
        def one(st, _):
            return epoch(st, jax.random.fold_in(key, st.epoch), x, q, robot, hp)

        return jax.lax.scan(one, state, None, length=length)

    return jax.jit(chunk, donate_argnums=0)


def _make_fused_chunk(cfg: TrainConfig, n: int, length: int, models: int):
    """``_make_chunk`` for ``net_kernel='pallas'``: the same epochs, the gradient from bcjax.model.kernel.

    The network and Adam's moments are packed into the kernel's layout (one array each) for the chunk and
    cut back after it; the padding's gradient is zero, so the real entries take exactly Adam's update of
    the XLA path (Adam acts entry by entry).
    """
    mlp_kernel.require(cfg, n)
    opt = make_optimizer(cfg, 1)
    steps = mlp_kernel.steps_for(cfg.net_precision, models)

    def chunk(state, key, x, q, robot, hp: Hyper):
        del key, robot, hp  # full batch, the mse term alone: no randomness, no kinematics, no SDE term
        xn, t, w = mlp_kernel.prepare(state.params["norm"], x, q, block=mlp_kernel.TILE * steps)
        dims = mlp_kernel.net_dims(state.params["net"])

        def one(carry, _):
            net, opt_state = carry
            loss, g = mlp_kernel.loss_and_grad(net, xn, t, w, dims=dims, n=n, precision=cfg.net_precision, steps=steps)
            upd, opt_state = opt.update(g, opt_state, net)
            return (optax.apply_updates(net, upd), opt_state), loss

        carry = (mlp_kernel.pack(state.params["net"]), mlp_kernel.pack_tree(state.opt_state))
        (net, opt_state), loss = jax.lax.scan(one, carry, None, length=length)
        params = {**state.params, "net": mlp_kernel.unpack(net, state.params["net"])}
        new = TrainState(params, mlp_kernel.unpack_tree(opt_state, state.opt_state), state.epoch + length)
        return new, (loss, loss, jnp.zeros_like(loss))

    return jax.jit(chunk, donate_argnums=0)


@jax.jit
def _val_errors(robot: Robot, params, x, q):
    q_hat = policy(params, x)
    return jnp.mean((q_hat - q) ** 2), jnp.linalg.norm(fk(robot, q_hat) - x, axis=-1)


def evaluate(robot: Robot, params, ds: Dataset) -> dict:
    """Held-out joint MSE [rad^2] and task-space error |fk(pi(x)) - x| [mm]."""
    mse, err = _val_errors(robot, thaw(params), ds.x, ds.q)  # one compile for every norm
    return {"val_joint_mse": float(mse), **error_stats_mm(np.asarray(err), "val_task_err_")}
