"""The train target: the paper's run in bcjax's compiled loop against the paper's eager PyTorch loop, and the
wall time each takes to the paper loop's final accuracy (bcjax's default recipe against the paper's loop)."""

from __future__ import annotations

import dataclasses
import statistics
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from bcjax.bench import peers, report
from bcjax.bench.config import PAPER_EPOCHS, Config
from bcjax.robot.chain import default_robot


def _train_data(cfg: Config) -> tuple[np.ndarray, np.ndarray, str]:
    """(x, q, source): data/default.npz (all of it, or its first n_samples), else IK-labelled targets built now."""
    from bcjax.data.builder import DataConfig, build
    from bcjax.data.dataset import load_dataset

    path = Path(cfg.data)
    if path.is_file():
        ds = load_dataset(path)
        if cfg.n_samples is None or cfg.n_samples <= len(ds.x):
            n = len(ds.x) if cfg.n_samples is None else cfg.n_samples
            return ds.x[:n], ds.q[:n], f"{path} (first {n} of {len(ds.x)} samples)"
    n = cfg.n_samples or 10_000
    report.log(f"train: building {n} IK-labelled workspace targets (bcjax.data.build)")
    ds, summary = build(DataConfig(n=n, seed=cfg.seed, continuity_pairs=10), progress=False)
    return (
        ds.x,
        ds.q,
        (f"bcjax.data.build(DataConfig(n={n}, seed={cfg.seed})): {len(ds.x)} solved targets (unsolved dropped)"),
    )


def _paper_train_config(chunk: int):
    from bcjax.train.config import TrainConfig

    return TrainConfig(
        lr_schedule="constant",
        lr=1e-3,
        b1=0.9,
        b2=0.999,
        eps=1e-8,
        hidden=(64, 64, 64),
        loss="mse",
        normalize=False,
        batch_size=0,
        log_every=chunk,
    )


def _paper_state(robot, cfg_t, opt, seed: int):
    """A fresh TrainState (identity normalisation, as the paper's net), copied: the chunk donates its state."""
    from bcjax.model.network import identity_norm, init_params, thaw
    from bcjax.train.chunk import TrainState

    params = init_params(jax.random.PRNGKey(seed), cfg_t.hidden, False, identity_norm(), robot.q_min, robot.q_max)
    state = TrainState(
        thaw(params), opt.init(params["net"]), jnp.asarray(0, jnp.int32)
    )  # as train(): only the net trains
    return jax.tree_util.tree_map(jnp.copy, state)


def compiled_chunk(robot, x, q, chunk: int, seed: int, **over):
    """(compiled chunk, state, compile seconds) of bcjax.train.make_chunk for the paper's setup.

    ``over``: TrainConfig fields to change (net_precision, net_kernel).
    """
    from bcjax.train.chunk import hyper, make_chunk, make_optimizer

    cfg_t = dataclasses.replace(_paper_train_config(chunk), **over)
    opt = make_optimizer(cfg_t)
    state = _paper_state(robot, cfg_t, opt, seed)
    fn = make_chunk(cfg_t, x.shape[0])
    key = jax.random.PRNGKey(seed + 1)
    t0 = time.perf_counter()
    hp = hyper(cfg_t)
    compiled = fn.lower(state, key, x, q, robot, hp).compile()
    return (lambda st, k: compiled(st, k, x, q, robot, hp)), state, time.perf_counter() - t0


def _torch_train(
    torch,
    x: np.ndarray,
    q: np.ndarray,
    epochs: int,
    device: str,
    seed: int,
    budget_s: float | None,
    model_out: list | None = None,
) -> tuple[int, float, float, list[float]]:
    """The paper's eager PyTorch loop: (epochs run, seconds, final loss, loss every 100 epochs).

    ``model_out``, where given, receives the trained model.

    zero_grad, forward, nn.MSELoss, backward, Adam step, full batch; the loss
    is read (``.item()``, a device sync) every 100 epochs, as the paper prints it.
    """
    torch.manual_seed(seed)
    model = peers.torch_mlp((64, 64, 64)).to(device)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3, betas=(0.9, 0.999), eps=1e-8)
    criterion = torch.nn.MSELoss()
    xt = torch.from_numpy(np.ascontiguousarray(x, np.float32)).to(device)
    qt = torch.from_numpy(np.ascontiguousarray(q, np.float32)).to(device)
    losses = []
    sync = torch.cuda.synchronize if device == "cuda" else (lambda: None)
    sync()
    t0 = time.perf_counter()
    done = 0
    for epoch in range(epochs):
        optimizer.zero_grad()
        loss = criterion(model(xt), qt)
        loss.backward()
        optimizer.step()
        done = epoch + 1
        if done % 100 == 0:
            losses.append(loss.item())
            if budget_s and time.perf_counter() - t0 > budget_s:
                break
    final = loss.item()
    sync()
    sec = time.perf_counter() - t0
    if model_out is not None:
        model_out.append(model)
    return done, sec, final, losses


class _Reached(Exception):
    """Raised by the time-to-accuracy callback to stop bcjax.train once the target is met."""


def time_to_accuracy(torch, robot, x_np: np.ndarray, q_np: np.ndarray, epochs: int, device: str, seed: int) -> dict:
    """Wall time to the paper loop's final accuracy: bcjax's default recipe against the paper's PyTorch loop.

    Both train on the same training split (bcjax.train.split, 10% held out). The target is the
    held-out median task error |fk(pi(x)) - x| [mm] the paper's loop (``_torch_train``, ``epochs``
    epochs) ends at; bcjax.train with TrainConfig's defaults (``epochs`` epochs at most) is timed
    from the call until its first validation (every log_every epochs) at or under that median,
    compile and data preparation included. tta_speedup is the PyTorch loop's seconds over bcjax's.
    """
    from bcjax._util.stats import error_stats_mm
    from bcjax.data.dataset import Dataset
    from bcjax.robot.kinematics import fk
    from bcjax.train.chunk import split
    from bcjax.train.config import TrainConfig
    from bcjax.train.loop import train

    ds = Dataset(np.asarray(x_np, np.float32), np.asarray(q_np, np.float32))
    cfg = TrainConfig(
        out="", epochs=epochs, seed=seed, log_every=min(100, epochs), save_every_s=0.0, save_every_frac=0.0
    )
    tr, va = split(ds, cfg.val_frac, cfg.seed)  # the split bcjax.train makes of ds
    model = []
    done, t_sec, _, _ = _torch_train(torch, tr.x, tr.q, epochs, device, seed, None, model_out=model)
    with torch.no_grad():
        q_hat = model[0](torch.from_numpy(np.ascontiguousarray(va.x)).to(device)).cpu().numpy()
    target = error_stats_mm(np.linalg.norm(np.asarray(fk(robot, jnp.asarray(q_hat))) - va.x, axis=-1))["median_mm"]
    hit: dict[str, Any] = {}

    def progress(info: dict) -> None:
        if info["val_task_err_median_mm"] <= target:
            hit.update(s=time.perf_counter() - t0, epoch=int(info["epoch"]), median=info["val_task_err_median_mm"])
            raise _Reached

    t0 = time.perf_counter()
    try:
        train(cfg, ds=ds, robot=robot, progress_fn=progress, save=False)
    except _Reached:
        pass
    return {
        "tta_target_median_mm": target,
        "tta_torch_epochs": done,
        "tta_torch_s": t_sec,
        "tta_bcjax_s": hit.get("s"),
        "tta_bcjax_epoch": hit.get("epoch"),
        "tta_bcjax_median_mm": hit.get("median"),
        "tta_speedup": t_sec / hit["s"] if hit else None,
        "tta_setting": "bcjax: TrainConfig's defaults (minibatches of 1024, lr 3e-3 cosine, task loss w100, "
        "normalised); PyTorch: the paper's loop (full batch, MSE, lr 1e-3, no normalisation)",
    }


#: The paper loop's variants a GPU also times: (key, TrainConfig fields).
GPU_VARIANTS = (
    ("xla_tf32", {"net_precision": "high"}),
    ("fused", {"net_kernel": "pallas"}),
    ("fused_tf32", {"net_kernel": "pallas", "net_precision": "high"}),
    ("fused_tf32x3", {"net_kernel": "pallas", "net_precision": "tf32x3"}),
)


def _gpu_variants(robot, x, q, chunk: int, seed: int) -> dict:
    """The paper loop at TF32 and through the fused kernel (bcjax.model.kernel): seconds for PAPER_EPOCHS
    epochs (from one chunk after the compiling one) and the final loss, from the same initialisation."""
    res = {}
    for name, over in GPU_VARIANTS:
        try:
            compiled, state, compile_s = compiled_chunk(robot, x, q, chunk, seed, **over)
            key = jax.random.PRNGKey(seed + 1)
            _, (loss, _, _) = compiled(jax.tree_util.tree_map(jnp.copy, state), key)  # a first run
            jax.block_until_ready(loss)
            t0 = time.perf_counter()
            _, (loss, _, _) = compiled(state, key)
            jax.block_until_ready(loss)
            sec = time.perf_counter() - t0
            res.update(
                {
                    f"{name}_s": sec / chunk * PAPER_EPOCHS,
                    f"{name}_compile_s": compile_s,
                    f"{name}_final_loss": float(loss[-1]),
                }
            )
        except Exception as e:  # a backend without the kernel's compiler: say so, keep the rest of the section
            res.update({f"{name}_s": None, f"{name}_reason": f"{type(e).__name__}: {str(e)[:200]}"})
        report.log(f"train: {name} {res.get(f'{name}_s')}")
    return res


#: The seed sweep's rows (bench train on a GPU): name, (net_kernel, net_precision).
SEED_VARIANTS = (
    ("xla", ("xla", "highest")),
    ("xla_tf32", ("xla", "high")),
    ("fused_tf32x3", ("pallas", "tf32x3")),
    ("fused_tf32", ("pallas", "high")),
)


def _seed_rows(x, q, n_seeds: int, chunk: int) -> dict:
    """``n_seeds`` paper loops at once (bcjax.train.sweep.train_seeds, 10% held out), two chunks of ``chunk``
    epochs per variant: model-epochs/s of the second chunk, and the held-out task error across seeds."""
    from bcjax.data.dataset import Dataset
    from bcjax.train.sweep import train_seeds

    ds = Dataset(np.asarray(x), np.asarray(q))
    res: dict[str, Any] = {"seeds_n": n_seeds, "seeds_epochs": 2 * chunk}
    for name, (kernel, precision) in SEED_VARIANTS:
        cfg = dataclasses.replace(
            _paper_train_config(chunk),
            net_kernel=kernel,
            net_precision=precision,
            epochs=2 * chunk,
            val_frac=0.1,
            prepare=False,
        )
        try:
            r = train_seeds(cfg, seeds=range(n_seeds), ds=ds)
            med = [m["val_task_err_median_mm"] for m in r.metrics]
            res.update(
                {
                    f"seeds_{name}_model_epochs_per_s": r.model_epochs_per_s,
                    f"seeds_{name}_val_task_err_median_mm": float(np.median(med)),
                }
            )
        except Exception as e:  # a backend without the kernel's compiler: say so, keep the rest of the section
            res.update(
                {
                    f"seeds_{name}_model_epochs_per_s": None,
                    f"seeds_{name}_reason": f"{type(e).__name__}: {str(e)[:200]}",
                }
            )
        report.log(f"train: {n_seeds} seeds, {name}: {res.get(f'seeds_{name}_model_epochs_per_s')} model-epochs/s")
    return res


def bench_train(cfg: Config) -> dict:
    """The paper's training run: bcjax's compiled loop vs the paper's eager PyTorch loop."""
    robot = default_robot()
    gpu = report.platform() != "cpu"
    x_np, q_np, source = _train_data(cfg)
    n = len(x_np)
    epochs = int(cfg.epochs)
    chunk = min(epochs, report.size(cfg.train_chunk, cpu=1000, gpu=10_000))
    budget = cfg.train_budget_s if cfg.train_budget_s is not None else (None if gpu else 75.0)
    budget = budget or None
    res: dict[str, Any] = {
        **report.common(),
        "n_samples": n,
        "data": source,
        "epochs": epochs,
        "seconds_are_for_epochs": PAPER_EPOCHS,
        "train_budget_s": budget,
        "setting": "3-64-64-64-7 ReLU MLP (PyTorch default init; bcjax.model mirrors it), no normalisation, MSE, "
        "Adam lr 1e-3 constant, betas (0.9, 0.999), eps 1e-8, full batch, float32; the same data for both",
    }

    x, q = jnp.asarray(x_np), jnp.asarray(q_np)
    report.log(f"train: bcjax.train.make_chunk, {n} samples, chunks of {chunk} epochs, up to {epochs} epochs")
    compiled, state, compile_s = compiled_chunk(robot, x, q, chunk, cfg.seed)
    key = jax.random.PRNGKey(cfg.seed + 1)
    chunk_s, losses = [], []
    t_start = time.perf_counter()
    for c in range(max(1, epochs // chunk)):
        t0 = time.perf_counter()
        state, (loss, _, _) = compiled(state, jax.random.fold_in(key, c))
        jax.block_until_ready(loss)
        chunk_s.append(time.perf_counter() - t0)
        losses.append(loss)
        if budget and time.perf_counter() - t_start > budget:
            break
    losses = np.concatenate([np.asarray(v) for v in losses])  # per epoch, before its update
    bc_run = len(losses)
    bc_epoch_s = sum(chunk_s) / bc_run
    res.update(
        chunk_epochs=chunk,
        compile_s=compile_s,
        bcjax_epochs_run=bc_run,
        bcjax_extrapolated=bc_run != PAPER_EPOCHS,
        bcjax_per_epoch_ms=bc_epoch_s * 1e3,
        bcjax_chunk_s_median=statistics.median(chunk_s),
        bcjax_s=bc_epoch_s * PAPER_EPOCHS,
        bcjax_final_loss=float(losses[-1]),
    )

    if gpu:
        res.update(_gpu_variants(robot, x, q, chunk, cfg.seed))
    n_seeds = cfg.train_seeds if cfg.train_seeds is not None else (64 if gpu else 0)
    if n_seeds:
        res.update(_seed_rows(x, q, n_seeds, min(chunk, 1000)))

    torch, why = peers.torch_or_reason()
    if torch is None:
        res.update(torch_s=None, speedup_vs_torch=None, torch_final_loss=None, torch_reason=why)
        return res
    use_cuda = gpu and torch.cuda.is_available()
    device = "cuda" if use_cuda else "cpu"
    t_epochs = int(cfg.torch_epochs or epochs)
    if use_cuda:
        threads = torch.get_num_threads()
        probe = None
    else:
        # As for the other peers: the faster of torch at 1 thread and at its default count, by a short probe.
        probe = {}
        for t in peers.thread_counts(cfg.torch_threads):
            torch.set_num_threads(t)
            _torch_train(torch, x_np, q_np, 10, device, cfg.seed, None)  # warm-up
            done, sec, _, _ = _torch_train(torch, x_np, q_np, 50, device, cfg.seed, None)
            probe[t] = sec / done * 1e3
            report.log(f"train: torch probe, {t} threads: {probe[t]:.2f} ms/epoch")
        threads = min(probe, key=probe.get)
        torch.set_num_threads(threads)
    if use_cuda:
        _torch_train(torch, x_np, q_np, 20, device, cfg.seed, None)  # warm-up: CUDA context, kernels, allocator
    report.log(f"train: PyTorch eager loop on {device}, {threads} threads, up to {t_epochs} epochs")
    t_run, t_sec, t_final, t_losses = _torch_train(torch, x_np, q_np, t_epochs, device, cfg.seed, budget)
    t_epoch_s = t_sec / t_run
    # Both losses at the last epoch both loops ran (torch's is read every 100 epochs; each is the loss before
    # that epoch's update): a check that the two optimise the same problem equally well, from different inits.
    common = min(bc_run, t_run)
    common = common if common == t_run else common - common % 100
    t_at = t_final if common == t_run else (t_losses[common // 100 - 1] if common >= 100 else None)
    res.update(
        torch_version=torch.__version__,
        torch_device=device,
        torch_threads=threads,
        torch_probe_ms_per_epoch_by_threads=None if probe is None else {str(k): v for k, v in probe.items()},
        torch_epochs_run=t_run,
        torch_extrapolated=t_run != PAPER_EPOCHS,
        torch_per_epoch_ms=t_epoch_s * 1e3,
        torch_s=t_epoch_s * PAPER_EPOCHS,
        torch_final_loss=t_final,
        loss_compare_epoch=common if t_at is not None else None,
        bcjax_loss_at_compare_epoch=float(losses[common - 1]) if t_at is not None else None,
        torch_loss_at_compare_epoch=t_at,
        speedup_vs_torch=t_epoch_s / bc_epoch_s,
    )
    report.log(f"train: time to the paper loop's accuracy, up to {t_epochs} epochs each")
    res.update(time_to_accuracy(torch, robot, x_np, q_np, t_epochs, device, cfg.seed))
    return res
