"""The training run's configuration (one flag per field on the command line) and its errors.

Importable without JAX (``python -m bcjax.train --help`` builds its flags from TrainConfig alone): the
checks that need the model's or the solver's constants import them when a config is made.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

from bcjax._util import cli
from bcjax._util.errors import BcjaxError, InvalidArgumentError
from bcjax.sim.options import SDEConfig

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
        log_every: Epochs per log line, and the most per compiled chunk (shorter where one runs long).
        resume: Continue the checkpoint in --out (same config and data) from its last epoch.
        init_from: Start from this checkpoint's parameters with a fresh optimizer (fine-tuning); '' for none.
        lam: Weight lambda of the SDE term; 0 turns it off.
        sde: The SDE term's rollouts and loss (bcjax.sim.sde.SDEConfig).
        sde_batch: Targets per SDE-term evaluation.
        sde_every: Evaluate the SDE term every this many epochs.
        sde_start: First epoch with the SDE term.
        sde_smooth: Weight of the posture-continuity term on the SDE batch: the mean of
            |pi(s + d) - pi(s)|^2 / |d|^2 for random offsets |d| = 1 mm [rad^2/m^2] (bcjax.model.loss.roughness), so
            that the postures the SDE term chooses stay a smooth function of the target; 0: off.
        refine: Damped Gauss-Newton steps on fk (bcjax.refine) after the network in the SDE term: the term
            then sees postures held on their targets and moves the network only along the null space.
            Saved with the checkpoint: load_policy and eval apply the same steps. 0: the network alone.
        save_every_s: Write an intermediate checkpoint at least this often [s] of wall time; 0: never.
        save_every_frac: Write an intermediate checkpoint at least every this fraction of the epochs; 0: never.
        prepare: Inspect the data first and apply what it needs (labels shifted into the limits, redundancy
            switches re-solved onto one IK branch with the task loss; bcjax.data.audit.prepare_for_training);
            --no-prepare trains on the data as given.
        seeds: Train this many models at once, seeds seed..seed+N-1, in one vmapped program (bcjax.train.sweep);
            each is saved to OUT/seed_S. 1: one model in OUT.
        net_precision: Matmul precision of the network in the imitation term: 'highest' (float32), or
            'high' / 'default' (TF32 on GPUs, no effect on CPUs), or 'tf32x3' (with net_kernel 'pallas'
            only: three TF32 products per product, float32-grade; bcjax.model.kernel); kinematics and the SDE
            term stay 'highest'.
        net_kernel: How the imitation term's forward and backward pass run: 'xla' (XLA's products), or
            'pallas' (one fused GPU kernel per epoch, bcjax.model.kernel) for the paper's loop only: the mse
            term, lambda 0, full batch, net_precision 'highest', 'high' or 'tf32x3', one device. The
            paper's 10k epochs through it and through XLA: ``python -m bcjax.bench train`` (its fused_*
            rows, bench/<device>.md). On CPUs it runs through Pallas's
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
    sde: SDEConfig = cli.nested(
        SDEConfig(), prefix="sde-", flags={"sigma": "sigma", "horizon": "horizon", "start": "sde-init"}
    )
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
        from bcjax.ik_solver.solve import check_refine_steps
        from bcjax.model import kernel as mlp_kernel
        from bcjax.model.loss import LOSSES
        from bcjax.model.network import NET_PRECISIONS

        if self.loss not in LOSSES:
            raise InvalidArgumentError(f"loss must be one of {LOSSES}, got {self.loss!r}")
        allowed = tuple(dict.fromkeys((*NET_PRECISIONS, *mlp_kernel.PRODUCTS)))
        if self.net_precision not in allowed:
            raise InvalidArgumentError(f"net_precision must be one of {allowed}, got {self.net_precision!r}")
        if self.net_kernel not in NET_KERNELS:
            raise InvalidArgumentError(f"net_kernel must be one of {NET_KERNELS}, got {self.net_kernel!r}")
        if self.net_precision not in NET_PRECISIONS and self.net_kernel != "pallas":
            raise InvalidArgumentError(
                f"net_precision {self.net_precision!r} runs in the fused kernel only: --net-kernel pallas"
            )
        if self.net_kernel == "pallas":
            mlp_kernel.require(self)
        if self.epochs < 1 or self.log_every < 1:
            raise InvalidArgumentError("epochs and log_every must be positive")
        if not self.hidden or not all(h > 0 for h in self.hidden):
            raise InvalidArgumentError(f"hidden widths must be positive, got {self.hidden}")
        if self.lr_schedule not in ("constant", "cosine"):
            raise InvalidArgumentError(f"lr_schedule must be 'constant' or 'cosine', got {self.lr_schedule!r}")
        if not 0.0 < self.val_frac < 1.0:
            raise InvalidArgumentError(f"val_frac must be in (0, 1), got {self.val_frac}")
        _positive(self, "lr", "eps", "lr_final")
        _finite(self, "task_weight", "lam", "sde_smooth")
        for name in ("b1", "b2"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v < 1.0):
                raise InvalidArgumentError(f"{name} must be in [0, 1), got {v!r}")
        if self.task_weight < 0 or self.lam < 0 or self.sde_smooth < 0:
            raise InvalidArgumentError(
                f"task_weight, lam and sde_smooth must be >= 0, got {self.task_weight!r}, "
                f"{self.lam!r}, {self.sde_smooth!r}"
            )
        if self.batch_size < 0:
            raise InvalidArgumentError(f"batch_size must be >= 0 (0: full batch), got {self.batch_size!r}")
        for name in ("sde_batch", "sde_every"):
            if getattr(self, name) < 1:
                raise InvalidArgumentError(f"{name} must be a positive integer, got {getattr(self, name)!r}")
        if not (math.isfinite(self.save_every_s) and self.save_every_s >= 0):
            raise InvalidArgumentError(f"save_every_s must be >= 0, got {self.save_every_s!r}")
        if not 0.0 <= self.save_every_frac <= 1.0:
            raise InvalidArgumentError(f"save_every_frac must be in [0, 1], got {self.save_every_frac!r}")
        if isinstance(self.seeds, bool) or not isinstance(self.seeds, int) or self.seeds < 1:
            raise InvalidArgumentError(f"seeds must be a positive integer, got {self.seeds!r}")
        if self.seeds > 1 and (self.resume or self.init_from):
            raise InvalidArgumentError("--seeds trains fresh models: it takes neither --resume nor --init-from")
        if self.sde_start < 0:
            raise InvalidArgumentError(f"sde_start must be >= 0, got {self.sde_start!r}")
        if self.sde_smooth > 0 and self.lam <= 0:
            raise InvalidArgumentError("sde_smooth regularises the SDE term's postures: it needs lam > 0")
        check_refine_steps(self.refine)


def _positive(cfg, *names: str) -> None:
    for name in names:
        v = getattr(cfg, name)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise InvalidArgumentError(f"{name} must be a finite number > 0, got {v!r}")


def _finite(cfg, *names: str) -> None:
    for name in names:
        v = getattr(cfg, name)
        if not (isinstance(v, (int, float)) and math.isfinite(v)):
            raise InvalidArgumentError(f"{name} must be a finite number, got {v!r}")


def config_dict(cfg: TrainConfig) -> dict:
    return dataclasses.asdict(cfg)


class TrainingError(BcjaxError, RuntimeError):
    """Training stopped: a non-finite loss (``Diverged``) or an interrupt (``Interrupted``)."""


class Diverged(TrainingError):
    """The loss became non-finite; nothing of the diverged state is saved."""


class Interrupted(TrainingError):
    """Ctrl-C, SIGTERM or SIGHUP: the state after the last finished chunk was saved (if saving); ``signum``
    says which signal."""
