"""Behavioural cloning: train the policy on the expert dataset.

    python -m bcjax.train [--data data/default.npz] [--out runs/default]
        [--epochs 10000] [--lr 3e-3] [--hidden 64,64,64] [--loss mse|nll|task|position]
        [--seed 0] [--batch-size 1024] [--no-normalize] [--resume]
        [--lam 0 --sigma 0.05 --horizon 50 --sde-batch 256 --sde-every 1
         --sde-start 0 --sde-samples 4]

The loop is compiled in chunks of ``log_every`` epochs (lax.scan) and reports
through a callback: ``Epoch N, Loss: L`` every 100 epochs as in the paper, with
the validation joint MSE and task-space error of a held-out split.
The objective is the imitation term (MSE, Gaussian NLL, or MSE plus a
task-space term through the kinematics) plus, with ``--lam > 0``, lambda times
the SDE term of bcjax.sde evaluated on ``--sde-batch`` targets.

The default recipe keeps the paper's network, Adam constants and 10,000 epochs,
and differs from the paper's loop (full batch, lr 1e-3, MSE) where that bought
precision (experiments/train_recipe.md): minibatches of 1024, lr 3e-3 with
cosine decay, and the task-space term (weight 100). The paper's loop itself:
``--batch-size 0 --lr 1e-3 --lr-schedule constant --loss mse``.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import sys
import time
from pathlib import Path
from typing import Callable, Literal, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from tqdm import tqdm

from bcjax import checkpoint, cli, mlp_kernel, parallel, sde
from bcjax.data import Dataset, limit_warnings, load_dataset
from bcjax import loss as bc_loss
from bcjax.ik import check_refine_steps, refine
from bcjax.loss import LOSSES
from bcjax.model import NET_PRECISIONS, architecture, fit_norm, identity_norm, init_params, policy
from bcjax.robot import Robot, default_robot, fk
from bcjax.stats import error_stats_mm


#: How the imitation term's network runs (TrainConfig.net_kernel).
NET_KERNELS = ("xla", "pallas")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Train the policy on an expert dataset (behavioural cloning, + lambda * SDE term).

    Attributes:
        data: Dataset file: the paper's JSON schema or NPZ with x (N, 3) and q (N, 7).
        out: Checkpoint directory to write (replaced only if it already holds a bcjax checkpoint).
        epochs: Passes over the training split.
        lr: Adam learning rate (the start of the cosine schedule).
        lr_schedule: 'constant' (the paper) or 'cosine' decay from lr to lr * lr_final.
        lr_final: Final learning rate of the cosine schedule, as a fraction of lr.
        b1: Adam's first-moment decay, in [0, 1).
        b2: Adam's second-moment decay, in [0, 1).
        eps: Adam's epsilon, > 0.
        hidden: Widths of the hidden ReLU layers, comma-separated.
        loss: Imitation term: 'mse' (the paper), 'nll' (Gaussian, learned std), 'task' (MSE + task-space term)
            or 'position' (the task-space term alone: the posture in the null space is left free).
        task_weight: Weight of |fk(pi(s)) - s|^2 in the task loss [rad^2 / m^2].
        normalize: Normalise inputs and outputs by the training split's mean and std.
        batch_size: Minibatch size; 0 (or at least the training split) is full batch, as in the paper.
        val_frac: Fraction of the data held out for validation, in (0, 1).
        seed: Seed of the split, the initialisation and the minibatches.
        log_every: Epochs per compiled chunk and per log line.
        resume: Continue the checkpoint in --out (same config and data) from its last epoch.
        init_from: Start from this checkpoint's parameters with a fresh optimizer (fine-tuning); '' for none.
        lam: Weight lambda of the SDE term; 0 turns it off.
        sde: The SDE term's rollouts and loss (bcjax.sde.SDEConfig).
        sde_batch: Targets per SDE-term evaluation.
        sde_every: Evaluate the SDE term every this many epochs.
        sde_start: First epoch with the SDE term.
        sde_smooth: Weight of the posture-continuity term on the SDE batch: the mean of
            |pi(s + d) - pi(s)|^2 / |d|^2 for random offsets |d| = 1 mm [rad^2/m^2] (bcjax.loss.roughness), so
            that the postures the SDE term chooses stay a smooth function of the target; 0: off.
        refine: Damped Gauss-Newton steps on fk (bcjax.refine) after the network in the SDE term: the term
            then sees postures held on their targets and moves the network only along the null space.
            Saved with the checkpoint: load_policy and eval apply the same steps. 0: the network alone.
        save_every_s: Write an intermediate checkpoint at least this often [s] of wall time; 0: never.
        save_every_frac: Write an intermediate checkpoint at least every this fraction of the epochs; 0: never.
        prepare: Inspect the data first and apply what it needs (labels shifted into the limits, redundancy
            switches re-solved onto one IK branch with the task loss; bcjax.audit.prepare_for_training);
            --no-prepare trains on the data as given.
        seeds: Train this many models at once, seeds seed..seed+N-1, in one vmapped program (bcjax.sweep);
            each is saved to OUT/seed_S. 1: one model in OUT.
        net_precision: Matmul precision of the network in the imitation term: 'highest' (float32), or
            'high' / 'default' (TF32 on GPUs, no effect on CPUs), or 'tf32x3' (with net_kernel 'pallas'
            only: three TF32 products per product, float32-grade; bcjax.mlp_kernel); kinematics and the SDE
            term stay 'highest'.
        net_kernel: How the imitation term's forward and backward pass run: 'xla' (XLA's products), or
            'pallas' (one fused GPU kernel per epoch, bcjax.mlp_kernel) for the paper's loop only: the mse
            term, lambda 0, full batch, net_precision 'highest', 'high' or 'tf32x3', one device. The
            paper's 10k epochs on an H100: 0.43 s at 'tf32x3' and 0.34 s at 'high', against 0.97 s and
            0.73 s through XLA (bench/nvidia-h100-80gb-hbm3.md). On CPUs it runs through Pallas's
            interpreter, slowly.
    """

    data: str = "data/default.npz"
    out: str = "runs/default"
    epochs: int = 10_000
    lr: float = 3e-3
    lr_schedule: Literal["constant", "cosine"] = "cosine"
    lr_final: float = 0.01
    b1: float = 0.9
    b2: float = 0.999
    eps: float = 1e-8
    hidden: tuple[int, ...] = (64, 64, 64)
    loss: Literal["mse", "nll", "task", "position"] = "task"
    task_weight: float = 100.0
    normalize: bool = True
    batch_size: int = 1024
    val_frac: float = 0.1
    seed: int = 0
    log_every: int = 100
    resume: bool = False
    init_from: str = ""
    lam: float = 0.0
    sde: sde.SDEConfig = cli.nested(sde.SDEConfig(), prefix="sde-",
                                    flags={"sigma": "sigma", "horizon": "horizon", "start": "sde-init"})
    sde_batch: int = 256
    sde_every: int = 1
    sde_start: int = 0
    sde_smooth: float = 0.0
    refine: int = 0
    save_every_s: float = 60.0
    save_every_frac: float = 0.1
    prepare: bool = True
    net_precision: Literal["highest", "high", "default", "tf32x3"] = "highest"
    net_kernel: Literal["xla", "pallas"] = "xla"
    seeds: int = 1

    def __post_init__(self):
        if self.loss not in LOSSES:
            raise ValueError(f"loss must be one of {LOSSES}, got {self.loss!r}")
        allowed = tuple(dict.fromkeys((*NET_PRECISIONS, *mlp_kernel.PRODUCTS)))
        if self.net_precision not in allowed:
            raise ValueError(f"net_precision must be one of {allowed}, got {self.net_precision!r}")
        if self.net_kernel not in NET_KERNELS:
            raise ValueError(f"net_kernel must be one of {NET_KERNELS}, got {self.net_kernel!r}")
        if self.net_precision not in NET_PRECISIONS and self.net_kernel != "pallas":
            raise ValueError(f"net_precision {self.net_precision!r} runs in the fused kernel only: "
                             "--net-kernel pallas")
        if self.net_kernel == "pallas":
            mlp_kernel.require(self)
        if self.epochs < 1 or self.log_every < 1:
            raise ValueError("epochs and log_every must be positive")
        if not self.hidden or not all(h > 0 for h in self.hidden):
            raise ValueError(f"hidden widths must be positive, got {self.hidden}")
        if self.lr_schedule not in ("constant", "cosine"):
            raise ValueError(f"lr_schedule must be 'constant' or 'cosine', got {self.lr_schedule!r}")
        if not 0.0 < self.val_frac < 1.0:
            raise ValueError(f"val_frac must be in (0, 1), got {self.val_frac}")
        _positive(self, "lr", "eps", "lr_final")
        _finite(self, "task_weight", "lam", "sde_smooth")
        for name in ("b1", "b2"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v < 1.0):
                raise ValueError(f"{name} must be in [0, 1), got {v!r}")
        if self.task_weight < 0 or self.lam < 0 or self.sde_smooth < 0:
            raise ValueError(f"task_weight, lam and sde_smooth must be >= 0, got {self.task_weight!r}, "
                             f"{self.lam!r}, {self.sde_smooth!r}")
        if self.batch_size < 0:
            raise ValueError(f"batch_size must be >= 0 (0: full batch), got {self.batch_size!r}")
        for name in ("sde_batch", "sde_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be a positive integer, got {getattr(self, name)!r}")
        if not (math.isfinite(self.save_every_s) and self.save_every_s >= 0):
            raise ValueError(f"save_every_s must be >= 0, got {self.save_every_s!r}")
        if not 0.0 <= self.save_every_frac <= 1.0:
            raise ValueError(f"save_every_frac must be in [0, 1], got {self.save_every_frac!r}")
        if isinstance(self.seeds, bool) or not isinstance(self.seeds, int) or self.seeds < 1:
            raise ValueError(f"seeds must be a positive integer, got {self.seeds!r}")
        if self.seeds > 1 and (self.resume or self.init_from):
            raise ValueError("--seeds trains fresh models: it takes neither --resume nor --init-from")
        if self.sde_start < 0:
            raise ValueError(f"sde_start must be >= 0, got {self.sde_start!r}")
        if self.sde_smooth > 0 and self.lam <= 0:
            raise ValueError("sde_smooth regularises the SDE term's postures: it needs lam > 0")
        check_refine_steps(self.refine)


def _positive(cfg, *names: str) -> None:
    for name in names:
        v = getattr(cfg, name)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be a finite number > 0, got {v!r}")


def _finite(cfg, *names: str) -> None:
    for name in names:
        v = getattr(cfg, name)
        if not (isinstance(v, (int, float)) and math.isfinite(v)):
            raise ValueError(f"{name} must be a finite number, got {v!r}")


class TrainState(NamedTuple):
    params: dict
    opt_state: optax.OptState
    epoch: jax.Array


def split(ds: Dataset, val_frac: float, seed: int) -> tuple[Dataset, Dataset]:
    """Seeded train / held-out split (at least one sample in each)."""
    if len(ds.x) < 2:
        raise ValueError(f"cannot split {len(ds.x)} sample(s) into training and held-out sets")
    perm = np.random.default_rng(seed).permutation(len(ds.x))
    n_val = min(len(ds.x) - 1, max(1, int(round(val_frac * len(ds.x)))))
    v, t = perm[:n_val], perm[n_val:]
    return Dataset(ds.x[t], ds.q[t]), Dataset(ds.x[v], ds.q[v])


def imitation_loss(cfg: TrainConfig, robot: Robot, params, x, q):
    """The imitation term of the configuration (bcjax.loss.imitation_loss with cfg's loss, weight, precision)."""
    return bc_loss.imitation_loss(cfg.loss, robot, params, x, q, task_weight=cfg.task_weight,
                                  precision=cfg.net_precision)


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
    return dataclasses.replace(cfg, data="", out="", resume=False, init_from="", seed=0,
                               save_every_s=0.0, save_every_frac=0.0, seeds=1, lam=float(cfg.lam > 0),
                               sde=dataclasses.replace(cfg.sde, sigma=0.0))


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
    (bcjax.sweep); the fused kernel's schedule depends on it (bcjax.mlp_kernel.steps_for), nothing else.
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
            (loss, (imit, term)), g = grad_fn(net, fixed, robot, x, x[sl], q[sl], jax.random.fold_in(key, i), use_sde, hp)
            upd, opt_state = opt.update(g, opt_state, net)
            return ({**fixed, "net": optax.apply_updates(net, upd)}, opt_state), (loss, imit, term)

        (params, opt_state), (loss, imit, term) = jax.lax.scan(step, (state.params, state.opt_state), jnp.arange(n_batches))
        return TrainState(params, opt_state, state.epoch + 1), (loss.mean(), imit.mean(), term.mean())

    def chunk(state, key, x, q, robot, hp: Hyper):
        def one(st, _):
            return epoch(st, jax.random.fold_in(key, st.epoch), x, q, robot, hp)

        return jax.lax.scan(one, state, None, length=length)

    return jax.jit(chunk, donate_argnums=0)


def _make_fused_chunk(cfg: TrainConfig, n: int, length: int, models: int):
    """``_make_chunk`` for ``net_kernel='pallas'``: the same epochs, the gradient from bcjax.mlp_kernel.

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
            loss, g = mlp_kernel.loss_and_grad(net, xn, t, w, dims=dims, n=n, precision=cfg.net_precision,
                                               steps=steps)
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
    mse, err = _val_errors(robot, params, ds.x, ds.q)
    return {"val_joint_mse": float(mse), **error_stats_mm(np.asarray(err), "val_task_err_")}


def config_dict(cfg: TrainConfig) -> dict:
    return dataclasses.asdict(cfg)


def _check_resume(cfg: TrainConfig, saved: dict, meta: dict, data_hash: str) -> None:
    keep = {"hidden", "loss", "normalize", "val_frac", "seed", "batch_size"}
    diff = {k: (saved.get(k), v) for k, v in config_dict(cfg).items() if k in keep and saved.get(k) != (list(v) if isinstance(v, tuple) else v)}
    if diff:
        raise checkpoint.CheckpointError(f"cannot resume {cfg.out}: config differs in {diff} (saved, requested)")
    if meta.get("dataset_sha256") != data_hash:
        raise checkpoint.CheckpointError(f"cannot resume {cfg.out}: it was trained on another dataset (hash mismatch)")


class TrainingError(RuntimeError):
    """Training stopped: a non-finite loss (``Diverged``) or an interrupt (``Interrupted``)."""


class Diverged(TrainingError):
    """The loss became non-finite; nothing of the diverged state is saved."""


class Interrupted(TrainingError):
    """Ctrl-C: the state after the last finished chunk was saved (if saving)."""


def data_warnings(ds: Dataset, robot: Robot, limits: bool = True) -> list[str]:
    """What training should say about a dataset before it starts: planar axes and (``limits``) labels
    outside the limits (left out where the data preparation says what it did with them)."""
    out = []
    spread = ds.x.max(0) - ds.x.min(0)
    for i, ax in enumerate("xyz"):
        if spread[i] < 1e-3:
            out.append(f"every target has {ax} = {float(np.median(ds.x[:, i])):.4g} m (spread {spread[i] * 1e3:.3g} mm): "
                       f"the policy only knows that plane, and off it it extrapolates")
    return out + (limit_warnings(ds) if limits else [])


def _tool_axis(robot: Robot, q: np.ndarray):
    """The base-frame axis the training labels hold the hand's z along (eval reports the tilt from it), or None."""
    from bcjax.audit import infer_tool_axis

    axis = infer_tool_axis(robot, q)
    return None if axis is None else [float(v) for v in axis]


def _first_bad(losses: np.ndarray, epoch0: int) -> int | None:
    bad = np.flatnonzero(~np.isfinite(losses))
    return None if bad.size == 0 else int(epoch0 + bad[0])


class _StopFlag:
    """SIGINT sets a flag that the loop reads after each chunk; a second Ctrl-C interrupts at once."""

    def __init__(self):
        self.set = False
        self._old = None

    def __enter__(self):
        import signal
        import threading

        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._handler)
        return self

    def _handler(self, signum, frame):
        import signal

        if self.set:
            signal.signal(signal.SIGINT, self._old or signal.default_int_handler)
            raise KeyboardInterrupt
        self.set = True

    def __exit__(self, *exc):
        import signal

        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)
        return False


def train(
    cfg: TrainConfig,
    ds: Dataset | None = None,
    robot: Robot | None = None,
    progress_fn: Callable[[dict], None] | None = None,
    save: bool = True,
    mesh=None,
) -> tuple[dict, dict]:
    """Train (or resume) a policy; returns (params, metrics).

    The checkpoint directory ``cfg.out`` is checked before any work (it must
    be new, empty or a bcjax checkpoint, and writable), written atomically
    every ``save_every_s`` seconds and every ``save_every_frac`` of the run,
    and at the end. A non-finite loss stops the run (``Diverged``) and keeps
    the last good checkpoint; Ctrl-C saves the state after the current chunk
    (``Interrupted``); ``--resume`` continues either bitwise.

    Args:
        cfg: The run's configuration.
        ds: The dataset; loaded from ``cfg.data`` if None.
        robot: The Panda; the default model if None.
        progress_fn: Called after every chunk with a dict (epoch, epoch0,
            losses of the chunk's epochs, loss, imit, sde, val metrics, elapsed_s).
        save: Write the checkpoint directory ``cfg.out``.
        mesh: Devices to shard the training batch over (bcjax.parallel; all
            local devices by default). With several devices the training split
            is cut to a multiple of their number (at most n_devices - 1
            samples dropped); parameters are replicated.

    Raises:
        Diverged, Interrupted: see above.
        ValueError, FileNotFoundError, CheckpointError, OutputError: bad data,
            paths or checkpoints, before the work starts.
    """
    if save:
        checkpoint.check_out(cfg.out)
    if cfg.init_from and cfg.resume:
        raise ValueError("use either --resume or --init-from, not both")
    robot = robot or default_robot()
    ds = ds if ds is not None else load_dataset(cfg.data, warn=False)
    if len(ds.x) < 2:
        raise ValueError(f"the dataset has {len(ds.x)} entry: training needs at least 2 (one is held out)")
    data_hash = checkpoint.dataset_hash(ds.x, ds.q)  # of the data as given: --resume checks it
    warnings = data_warnings(ds, robot, limits=not cfg.prepare)
    notes: list[str] = []
    if cfg.prepare:
        from bcjax import audit

        ds, over, notes = audit.prepare_for_training(ds, robot)
        if over and cfg.loss == "mse" and cfg.net_kernel == "pallas":
            raise ValueError(f"the data's preparation trains it with the task loss ({'; '.join(notes)}), which "
                             "net_kernel 'pallas' does not compute; --no-prepare trains mse on the data as given")
        if over and cfg.loss == "mse":  # the user's own choice of a loss stands
            cfg = dataclasses.replace(cfg, **over)
        for n in notes:
            print(f"bcjax.train: data: {n}", file=sys.stderr)
    for w in warnings:
        print(f"bcjax.train: warning: {w}", file=sys.stderr)
    tr, va = split(ds, cfg.val_frac, cfg.seed)
    key = jax.random.PRNGKey(cfg.seed)
    k_init, key = jax.random.split(key)
    norm = fit_norm(tr.x, tr.q) if cfg.normalize else identity_norm()
    params = init_params(k_init, cfg.hidden, cfg.loss == "nll", norm, robot.q_min, robot.q_max)
    if cfg.init_from:
        params, _, _ = checkpoint.load_params(cfg.init_from)
        if architecture(params) != (tuple(cfg.hidden), cfg.loss == "nll"):
            raise checkpoint.CheckpointError(
                f"{cfg.init_from} has architecture {architecture(params)}, the run asks for {(tuple(cfg.hidden), cfg.loss == 'nll')}")
    mesh = mesh or parallel.batch_mesh()
    n_use = len(tr.x) - len(tr.x) % mesh.size
    if n_use < 1:
        raise ValueError(f"the training split has {len(tr.x)} samples, fewer than the {mesh.size} devices")
    if cfg.net_kernel == "pallas":
        mlp_kernel.require(cfg, n_use, mesh.size)
    opt = make_optimizer(cfg, steps_per_epoch(cfg, n_use))
    opt_state = opt.init(params["net"])  # only the network is trained
    epoch0 = 0
    if cfg.resume:
        saved_params, saved_cfg, meta = checkpoint.load_params(cfg.out)
        _check_resume(cfg, saved_cfg, meta, data_hash)
        params = saved_params
        opt_state = checkpoint.load_opt_state(cfg.out, opt_state)
        epoch0 = int(meta["epochs_done"])
        if epoch0 >= cfg.epochs:
            raise checkpoint.CheckpointError(f"{cfg.out} already has {epoch0} epochs; ask for more with --epochs")
    x_tr, q_tr = (parallel.shard_batch(a[:n_use], mesh) for a in (tr.x, tr.q))
    state = parallel.replicate(TrainState(params, opt_state, jnp.asarray(epoch0, jnp.int32)), mesh)
    state = jax.tree_util.tree_map(jnp.copy, state)  # the chunk donates its state: never alias caller arrays
    lo, hi = ds.x.min(0), ds.x.max(0)
    base_meta = {"dataset_sha256": data_hash, "dataset": str(cfg.data),
                 "workspace": {ax: [float(lo[i]), float(hi[i])] for i, ax in enumerate("xyz")},  # the data's box [m]
                 "jax_version": jax.__version__, "warnings": warnings, "data_notes": notes,
                 "loss_used": cfg.loss, "tool_axis": _tool_axis(robot, tr.q)}

    def write(state, done: bool, metrics: dict | None = None) -> None:
        meta = {**base_meta, "epochs_done": int(state.epoch), "complete": done, "metrics": metrics or {}}
        checkpoint.save(cfg.out, state.params, state.opt_state, config_dict(cfg), meta)

    t0 = time.perf_counter()
    compile_s, last_save_t, last_save_epoch = 0.0, t0, epoch0
    every_epochs = max(1, int(math.ceil(cfg.save_every_frac * cfg.epochs))) if cfg.save_every_frac > 0 else None
    epoch = epoch0
    with _StopFlag() as stop:
        while epoch < cfg.epochs:
            length = min(cfg.log_every, cfg.epochs - epoch)
            chunk = make_chunk(cfg, n_use, length)
            tc = time.perf_counter()
            new_state, (loss, imit, term) = chunk(state, key, x_tr, q_tr, robot, hyper(cfg))
            losses = np.asarray(loss)  # blocks until the chunk is done
            if compile_s == 0.0:
                compile_s = time.perf_counter() - tc  # includes one chunk of work
            bad = _first_bad(losses, epoch)
            if bad is not None:
                kept = (f"the last good checkpoint (epoch {last_save_epoch}) is kept in {cfg.out}"
                        if save and last_save_epoch > epoch0 or (save and cfg.resume) else "nothing was saved")
                raise Diverged(f"the loss became non-finite at epoch {bad} (lr {cfg.lr:g}); {kept}")
            state, epoch = new_state, epoch + length
            if progress_fn is not None:
                info = {"epoch": epoch, "epoch0": epoch - length, "losses": losses, "sde_terms": np.asarray(term),
                        "loss": float(losses[-1]),
                        "imit": float(imit[-1]), "sde": float(term[-1]), "elapsed_s": time.perf_counter() - t0,
                        "epochs_left": cfg.epochs - epoch}
                info.update(evaluate(robot, state.params, va))
                progress_fn(info)
            now = time.perf_counter()
            due = (cfg.save_every_s > 0 and now - last_save_t >= cfg.save_every_s) or (
                every_epochs is not None and epoch - last_save_epoch >= every_epochs)
            if save and epoch < cfg.epochs and (due or stop.set):
                write(state, done=False)
                last_save_t, last_save_epoch = time.perf_counter(), epoch
            if stop.set:
                raise Interrupted(f"interrupted at epoch {epoch} of {cfg.epochs}" + (
                    f"; saved {cfg.out}: continue with `python -m bcjax.train ... --out {cfg.out} --resume`"
                    if save else ""))
    jax.block_until_ready(state.params)
    total_s = time.perf_counter() - t0
    metrics = evaluate(robot, state.params, va)
    bad = [k for k, v in metrics.items() if not math.isfinite(v)]
    if bad:
        raise Diverged(f"the trained policy gives non-finite {', '.join(bad)}; nothing of it was saved")
    metrics.update({"train_s": total_s, "first_chunk_s": compile_s, "n_train": int(n_use), "n_val": int(len(va.x))})
    if save:
        write(state, done=True, metrics=metrics)
    return state.params, metrics


class PaperLog:
    """Progress callback: the paper's ``Epoch N, Loss: L`` lines, a bar and an ETA."""

    def __init__(self, cfg: TrainConfig, stream=None):
        self.cfg, self.stream = cfg, stream if stream is not None else sys.stdout
        self.bar = None  # made at the first report, after anything training says before it starts

    def __call__(self, info: dict) -> None:
        if self.bar is None:
            self.bar = tqdm(total=self.cfg.epochs, initial=info["epoch0"], desc="train", unit="ep", file=sys.stderr,
                            dynamic_ncols=True)
        self.bar.n = info["epoch"]
        post = dict(loss=f"{info['loss']:.3g}", val_median_mm=f"{info['val_task_err_median_mm']:.2f}")
        if self.cfg.lam > 0:
            post["sde"] = f"{info['sde']:.3g}"
        self.bar.set_postfix(post)
        self.bar.refresh()
        # The paper's loop prints the loss of every 100th epoch (before that epoch's update) in full precision.
        for i, loss in enumerate(info["losses"]):
            e = info["epoch0"] + i
            if e % 100 == 0:
                tqdm.write(f"Epoch {e}, Loss: {float(loss)!r}", file=self.stream)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def parse_args(argv=None) -> TrainConfig:
    """TrainConfig from command-line arguments: one flag per field, help from its documentation."""
    return cli.parse(TrainConfig, argv, prog="python -m bcjax.train")


def train_many(cfg: TrainConfig) -> list[Path]:
    """``--seeds N``: N models in one program (bcjax.sweep.train_seeds), saved to OUT/seed_S; returns the paths."""
    from bcjax import sweep

    seeds = list(range(cfg.seed, cfg.seed + cfg.seeds))
    outs = [Path(cfg.out) / f"seed_{s}" for s in seeds]
    for o in outs:
        checkpoint.check_out(o)
    ds = load_dataset(cfg.data, warn=False)
    res = sweep.train_seeds(cfg, seeds, ds)
    data_hash = checkpoint.dataset_hash(ds.x, ds.q)
    for s, params, metrics, out in zip(seeds, res.params, res.metrics, outs):
        one = dataclasses.replace(cfg, seed=s, out=str(out), seeds=1)
        meta = {"dataset_sha256": data_hash, "dataset": str(cfg.data), "epochs_done": cfg.epochs, "complete": True,
                "metrics": metrics, "sweep": {"seeds": seeds, "train_s": res.train_s,
                                              "model_epochs_per_s": res.model_epochs_per_s},
                "jax_version": jax.__version__}
        checkpoint.save(out, params, {}, config_dict(one), meta)
        print(f"seed {s}: val task err median {metrics['val_task_err_median_mm']:.3f} mm -> {out}")
    rate = f"{res.model_epochs_per_s:.0f}" if res.model_epochs_per_s else "n/a"
    print(f"Total training time: {res.train_s:.2f} seconds ({len(seeds)} models, {rate} model-epochs/s)")
    return outs


def main(argv=None) -> None:
    cfg = parse_args(argv)
    if cfg.seeds > 1:
        try:
            train_many(cfg)
        except (FileNotFoundError, ValueError) as e:
            sys.exit(f"error: {e}")
        print("Model training complete and saved.")
        return
    log = PaperLog(cfg)
    try:
        _, metrics = train(cfg, progress_fn=log)
    except Interrupted as e:
        log.close()
        print(f"bcjax.train: {e}", file=sys.stderr)
        sys.exit(130)
    except (FileNotFoundError, ValueError, TrainingError) as e:
        log.close()
        sys.exit(f"error: {e}")
    log.close()
    print(f"Total training time: {metrics['train_s']:.2f} seconds")
    print(json.dumps({k: round(v, 6) if isinstance(v, float) else v for k, v in metrics.items()}))
    print("Model training complete and saved.")


if __name__ == "__main__":
    main()
