"""Behavioural cloning: train the policy on the expert dataset.

    python -m bcjax.train [--data data/default.npz] [--out runs/default]
        [--epochs 10000] [--lr 3e-3] [--hidden 64,64,64] [--loss mse|nll|task|position]
        [--seed 0] [--batch-size 1024] [--no-normalize] [--resume]
        [--lam 0 --sigma 0.05 --horizon 50 --sde-batch 256 --sde-every 1
         --sde-start 0 --sde-samples 4]

The loop is compiled in chunks (lax.scan) of at most ``log_every`` epochs, cut
shorter where one would run for more than about a second, and reports
through a callback: ``Epoch N, Loss: L`` every 100 epochs as in the paper, with
the validation joint MSE and task-space error of a held-out split.
The objective is the imitation term (MSE, Gaussian NLL, or MSE plus a
task-space term through the kinematics) plus, with ``--lam > 0``, lambda times
the SDE term of bcjax.sim.sde evaluated on ``--sde-batch`` targets.

The default recipe keeps the paper's network, Adam constants and 10,000 epochs,
and differs from the paper's loop (full batch, lr 1e-3, MSE) where that bought
precision (experiments/train_recipe.md): minibatches of 1024, lr 3e-3 with
cosine decay, and the task-space term (weight 100). The paper's loop itself:
``--batch-size 0 --lr 1e-3 --lr-schedule constant --loss mse``.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

from bcjax._util import lock, parallel
from bcjax._util.errors import InvalidArgumentError
from bcjax.data.dataset import Dataset, dataset_hash, limit_warnings, load_dataset
from bcjax.model import checkpoint
from bcjax.model import kernel as mlp_kernel
from bcjax.model.network import fit_norm, freeze, identity_norm, init_params, thaw
from bcjax.robot.chain import Robot, default_robot
from bcjax.train.chunk import TrainState, evaluate, hyper, make_chunk, make_optimizer, split, steps_per_epoch
from bcjax.train.config import Diverged, Interrupted, TrainConfig, config_dict

logger = logging.getLogger(__name__)


def data_warnings(ds: Dataset, robot: Robot, limits: bool = True) -> list[str]:
    """What training should say about a dataset before it starts: planar axes and (``limits``) labels
    outside the limits (left out where the data preparation says what it did with them)."""
    out = []
    spread = ds.x.max(0) - ds.x.min(0)
    for i, ax in enumerate("xyz"):
        if spread[i] < 1e-3:
            out.append(
                f"every target has {ax} = {float(np.median(ds.x[:, i])):.4g} m (spread {spread[i] * 1e3:.3g} mm): "
                f"the policy only knows that plane, and off it it extrapolates"
            )
    return out + (limit_warnings(ds) if limits else [])


def _tool_axis(robot: Robot, q: np.ndarray):
    """The base-frame axis the training labels hold the hand's z along (eval reports the tilt from it), or None."""
    from bcjax.data.audit import infer_tool_axis

    axis = infer_tool_axis(robot, q)
    return None if axis is None else [float(v) for v in axis]


def _first_bad(losses: np.ndarray, epoch0: int) -> int | None:
    bad = np.flatnonzero(~np.isfinite(losses))
    return None if bad.size == 0 else int(epoch0 + bad[0])


class _StopFlag:
    """SIGINT, SIGTERM and SIGHUP set a flag that the loop reads after each chunk; a second one stops at once.

    A preemption (``docker stop``, a batch system, a closed terminal) is treated as Ctrl-C: the run
    saves a resumable checkpoint. The second signal raises KeyboardInterrupt (SIGINT) or
    bcjax._util.lock.Terminated; the last periodic checkpoint is then what is left. Main thread only.
    """

    def __init__(self):
        self.set = False
        self.signum: int | None = None
        self._old: dict = {}

    def __enter__(self):
        import signal
        import threading

        if threading.current_thread() is threading.main_thread():
            self._old = {s: signal.signal(s, self._handler) for s in lock.STOP_SIGNALS}
        return self

    def _handler(self, signum, frame):
        import signal

        if self.set:
            if lock._swallowing(frame):  # an exception here would be dropped: the signal again, shortly
                threading.Timer(0.05, os.kill, (os.getpid(), signum)).start()
                return
            self._restore()
            if signum == signal.SIGINT:
                raise KeyboardInterrupt
            raise lock.Terminated(signum)
        self.set, self.signum = True, signum

    def _restore(self):
        import signal

        for s, h in self._old.items():
            signal.signal(s, h if h is not None else signal.SIG_DFL)
        self._old = {}

    def __exit__(self, *exc):
        self._restore()
        return False


#: A compiled chunk runs without a look at the signals, so its length is bounded in time: a run starts
#: with a chunk of at most PROBE_EPOCHS epochs (all of log_every where it is no longer); where that was
#: a probe shorter than log_every, or where any chunk runs (its compile left out) for more than twice
#: CHUNK_TARGET_S [s], the next ones are the longest divisor of log_every that runs in CHUNK_TARGET_S.
#: A SIGTERM is then answered well before ``docker stop`` sends SIGKILL, and a run whose chunks are
#: short compiles no other length. Chunk boundaries do not change the result (make_chunk: epoch e
#: uses fold_in(key, e)).
CHUNK_TARGET_S = 1.5
PROBE_EPOCHS = 100


def _chunk_len(log_every: int, s_per_epoch: float, most: int | None = None) -> int:
    """The largest divisor of ``log_every`` (up to ``most``) whose chunk runs in CHUNK_TARGET_S at ``s_per_epoch``."""
    small = [d for d in range(1, math.isqrt(log_every) + 1) if log_every % d == 0]
    for d in sorted({*small, *(log_every // d for d in small)}, reverse=True):
        if (most is None or d <= most) and d * s_per_epoch <= CHUNK_TARGET_S:
            return d
    return 1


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
    the last good checkpoint; Ctrl-C, SIGTERM or SIGHUP saves the state after
    the current chunk (``Interrupted``); ``--resume`` continues either bitwise.
    While it writes ``cfg.out`` the run holds its lock (bcjax._util.lock).

    Args:
        cfg: The run's configuration.
        ds: The dataset; loaded from ``cfg.data`` if None.
        robot: The Panda; the default model if None.
        progress_fn: Called after every chunk with a dict (epoch, epoch0,
            losses of the chunk's epochs, loss, imit, sde, val metrics, elapsed_s).
        save: Write the checkpoint directory ``cfg.out``.
        mesh: Devices to shard the training batch over (bcjax._util.parallel; all
            local devices by default). With several devices the training split
            is cut to a multiple of their number (at most n_devices - 1
            samples dropped); parameters are replicated.

    Raises:
        Diverged, Interrupted: see above.
        ValueError, FileNotFoundError, CheckpointError, OutputError: bad data,
            paths or checkpoints, before the work starts.
        OutputLockedError: another process is writing ``cfg.out`` (bcjax._util.lock; this process may
            train into it again).
    """
    if not save:
        return _train(cfg, ds, robot, progress_fn, save, mesh)
    with lock.output_lock(cfg.out, "checkpoint"):
        return _train(cfg, ds, robot, progress_fn, save, mesh)


def _train(cfg, ds, robot, progress_fn, save, mesh) -> tuple[dict, dict]:
    start = checkpoint.open_run(
        cfg.out, config=config_dict(cfg), save=save, resume=cfg.resume, init_from=cfg.init_from
    )  # the folder checked, what the run starts from read
    robot = robot or default_robot()
    ds = ds if ds is not None else load_dataset(cfg.data, warn=False)
    if len(ds.x) < 2:
        raise InvalidArgumentError(f"the dataset has {len(ds.x)} entry: training needs at least 2 (one is held out)")
    data_hash = dataset_hash(ds.x, ds.q)  # of the data as given: --resume checks it
    if start.meta is not None and start.meta.get("dataset_sha256") != data_hash:
        raise checkpoint.CheckpointError(f"cannot resume {cfg.out}: it was trained on another dataset (hash mismatch)")
    warnings = data_warnings(ds, robot, limits=not cfg.prepare)
    notes: list[str] = []
    if cfg.prepare:
        from bcjax.data import audit

        ds, over, notes = audit.prepare_for_training(ds, robot)
        if over and cfg.loss == "mse" and cfg.net_kernel == "pallas":
            raise InvalidArgumentError(
                f"the data's preparation trains it with the task loss ({'; '.join(notes)}), which "
                "net_kernel 'pallas' does not compute; --no-prepare trains mse on the data as given"
            )
        if over and cfg.loss == "mse":  # the user's own choice of a loss stands
            cfg = dataclasses.replace(cfg, **over)
        for n in notes:
            logger.info("data: %s", n)
    for w in warnings:
        logger.warning("%s", w)
    tr, va = split(ds, cfg.val_frac, cfg.seed)
    key = jax.random.PRNGKey(cfg.seed)
    k_init, key = jax.random.split(key)
    norm = fit_norm(tr.x, tr.q) if cfg.normalize else identity_norm()
    params = init_params(k_init, cfg.hidden, cfg.loss == "nll", norm, robot.q_min, robot.q_max)
    if start.params is not None:  # --init-from or --resume
        params = start.params
    mesh = mesh or parallel.batch_mesh()
    n_use = len(tr.x) - len(tr.x) % mesh.size
    if n_use < 1:
        raise InvalidArgumentError(f"the training split has {len(tr.x)} samples, fewer than the {mesh.size} devices")
    if cfg.net_kernel == "pallas":
        mlp_kernel.require(cfg, n_use, mesh.size)
    opt = make_optimizer(cfg, steps_per_epoch(cfg, n_use))
    opt_state = opt.init(params["net"])  # only the network is trained
    epoch0 = start.epochs_done
    if start.opt_state is not None:  # --resume: the saved optimizer state in this optimizer's structure
        try:
            opt_state = serialization.from_state_dict(opt_state, start.opt_state)
        except Exception as e:
            raise checkpoint.CheckpointError(
                f"{cfg.out}: its optimizer state is from another configuration: {e}"
            ) from e
    x_tr, q_tr = (parallel.shard_batch(a[:n_use], mesh) for a in (tr.x, tr.q))
    # thaw: the norm and limits as arguments of the chunk, not constants, so runs of one shape share its compile
    state = parallel.replicate(TrainState(thaw(params), opt_state, jnp.asarray(epoch0, jnp.int32)), mesh)
    state = jax.tree_util.tree_map(jnp.copy, state)  # the chunk donates its state: never alias caller arrays
    lo, hi = ds.x.min(0), ds.x.max(0)
    base_meta = {
        "dataset_sha256": data_hash,
        "dataset": str(cfg.data),
        "workspace": {ax: [float(lo[i]), float(hi[i])] for i, ax in enumerate("xyz")},  # the data's box [m]
        "jax_version": jax.__version__,
        "warnings": warnings,
        "data_notes": notes,
        "loss_used": cfg.loss,
        "tool_axis": _tool_axis(robot, tr.q),
    }

    def write(state, done: bool, metrics: dict | None = None) -> None:
        meta = {**base_meta, "epochs_done": int(state.epoch), "complete": done, "metrics": metrics or {}}
        checkpoint.save(cfg.out, state.params, state.opt_state, config_dict(cfg), meta)

    t0 = time.perf_counter()
    compile_s, last_save_t, last_save_epoch = 0.0, t0, epoch0
    every_epochs = max(1, int(math.ceil(cfg.save_every_frac * cfg.epochs))) if cfg.save_every_frac > 0 else None
    epoch, sub, probing = epoch0, _chunk_len(cfg.log_every, 0.0, most=PROBE_EPOCHS), True
    with _StopFlag() as stop:
        while epoch < cfg.epochs:
            # a report every log_every epochs (counted from 0), run as chunks of `sub` epochs
            report_end = min(cfg.epochs, (epoch // cfg.log_every + 1) * cfg.log_every)
            report0, parts = epoch, []
            while epoch < report_end and not (stop.set and parts):
                length = min(sub, report_end - epoch)
                chunk = make_chunk(cfg, n_use, length)
                tc = time.perf_counter()
                new_state, (loss, imit, term) = chunk(state, key, x_tr, q_tr, robot, hyper(cfg))
                t_run = time.perf_counter()  # the call compiles (once per length) and dispatches
                losses = np.asarray(loss)  # blocks until the chunk has run
                now = time.perf_counter()
                if compile_s == 0.0:
                    compile_s = now - tc  # includes one chunk of work
                bad = _first_bad(losses, epoch)
                if bad is not None:
                    kept = (
                        f"the last good checkpoint (epoch {last_save_epoch}) is kept in {cfg.out}"
                        if save and last_save_epoch > epoch0 or (save and cfg.resume)
                        else "nothing was saved"
                    )
                    raise Diverged(f"the loss became non-finite at epoch {bad} (lr {cfg.lr:g}); {kept}")
                state, epoch = new_state, epoch + length
                parts.append((losses, np.asarray(imit), np.asarray(term)))
                run_s = now - t_run
                was = sub
                if probing and length < cfg.log_every:  # a probe sets the length; later chunks only shorten it
                    sub = _chunk_len(cfg.log_every, run_s / length)
                elif run_s > 2 * CHUNK_TARGET_S:
                    sub = _chunk_len(cfg.log_every, run_s / length, most=sub)
                probing = False
                if sub != was:
                    logger.debug("chunks of %d epochs from epoch %d (%d took %.2f s to run)", sub, epoch, length, run_s)
            if progress_fn is not None:
                losses, imit, term = (np.concatenate(a) for a in zip(*parts))
                info = {
                    "epoch": epoch,
                    "epoch0": report0,
                    "losses": losses,
                    "sde_terms": term,
                    "loss": float(losses[-1]),
                    "imit": float(imit[-1]),
                    "sde": float(term[-1]),
                    "elapsed_s": time.perf_counter() - t0,
                    "epochs_left": cfg.epochs - epoch,
                }
                info.update(evaluate(robot, state.params, va))
                progress_fn(info)
            now = time.perf_counter()
            due = (cfg.save_every_s > 0 and now - last_save_t >= cfg.save_every_s) or (
                every_epochs is not None and epoch - last_save_epoch >= every_epochs
            )
            if save and epoch < cfg.epochs and (due or stop.set):
                write(state, done=False)
                last_save_t, last_save_epoch = time.perf_counter(), epoch
            if stop.set:
                import signal

                name = signal.Signals(stop.signum).name
                if epoch < cfg.epochs:  # (a signal in the last chunk: the run finishes and saves as usual)
                    err = Interrupted(
                        f"interrupted ({name}) at epoch {epoch} of {cfg.epochs}"
                        + (
                            f"; saved {cfg.out}: continue with `python -m bcjax.train ... --out {cfg.out} --resume`"
                            if save
                            else ""
                        )
                    )
                    err.signum = stop.signum
                    raise err
    jax.block_until_ready(state.params)
    total_s = time.perf_counter() - t0
    metrics = evaluate(robot, state.params, va)
    bad = [k for k, v in metrics.items() if not math.isfinite(v)]
    if bad:
        raise Diverged(f"the trained policy gives non-finite {', '.join(bad)}; nothing of it was saved")
    metrics.update({"train_s": total_s, "first_chunk_s": compile_s, "n_train": int(n_use), "n_val": int(len(va.x))})
    if save:
        write(state, done=True, metrics=metrics)
    return freeze(state.params), metrics


def train_many(cfg: TrainConfig) -> list[Path]:
    """``--seeds N``: N models in one program (bcjax.train.sweep.train_seeds), saved to OUT/seed_S; returns the paths.

    Each checkpoint's meta.json holds its metrics and the sweep's figures (``sweep``: train_s,
    model_epochs_per_s), which the command line reports.
    """
    from bcjax.train import sweep

    with lock.output_lock(cfg.out, "checkpoint folder"):
        return _train_many(cfg, sweep)


def _train_many(cfg: TrainConfig, sweep) -> list[Path]:
    seeds = list(range(cfg.seed, cfg.seed + cfg.seeds))
    outs = [Path(cfg.out) / f"seed_{s}" for s in seeds]
    for o in outs:
        checkpoint.check_out(o)
    ds = load_dataset(cfg.data, warn=False)
    res = sweep.train_seeds(cfg, seeds, ds)
    data_hash = dataset_hash(ds.x, ds.q)
    for s, params, metrics, out in zip(seeds, res.params, res.metrics, outs):
        one = dataclasses.replace(cfg, seed=s, out=str(out), seeds=1)
        meta = {
            "dataset_sha256": data_hash,
            "dataset": str(cfg.data),
            "epochs_done": cfg.epochs,
            "complete": True,
            "metrics": metrics,
            "sweep": {"seeds": seeds, "train_s": res.train_s, "model_epochs_per_s": res.model_epochs_per_s},
            "jax_version": jax.__version__,
        }
        checkpoint.save(out, params, {}, config_dict(one), meta)
        logger.debug("seed %d saved to %s", s, out)
    return outs
