"""The options of a benchmark run."""

from __future__ import annotations

import dataclasses
from typing import Literal

from bcjax._util.errors import InvalidArgumentError
from bcjax.sim.options import CONTROLLERS

#: The paper's training length: bcjax_s and torch_s of the train target are for this many epochs.
PAPER_EPOCHS = 10_000
#: The benchmark targets, in the order ``all`` runs them (``scaling`` only with --with-scaling, ``cache`` only
#: when named).
TARGETS = ("fk", "ik", "train", "policy", "rollout", "scaling", "cache")


@dataclasses.dataclass(frozen=True)
class Config:
    """Throughput benchmarks and peer comparisons; prints one JSON object of figures.

    Sizes left at none take the target's default for the platform (CPU or GPU).

    Attributes:
        what: Target to run, or all.
        batch: Main batch size (none: the target's default for the platform).
        repeats: Timed repeats per figure (the median is reported).
        seed: PRNG seed of the sampled configurations and targets.
        tol_m: IK success tolerance on the hand position [m] (our check and pk's pos_tolerance).
        mjx_batch: Batch of the fk_mjx figure (none: min(batch, 100000 on CPU, 1000000 on GPU)).
        pk_fk_batch: Batch of the pytorch-kinematics FK figure (none: min(batch, 200000)).
        fk_large: Further fk batch sizes to time, comma-separated (none: 10M and 50M on a GPU, none on CPU).
        mj_cpu_n: Configurations in the CPU mujoco.mj_kinematics loop.
        pk_ik_n: Targets given to pytorch-kinematics IK (a subset of the random set).
        pk_retries: pytorch-kinematics IK num_retries settings to try, comma-separated.
        pk_iters: pytorch-kinematics IK max_iterations.
        torch_threads: Torch intra-op thread counts to time the peers at, comma-separated; the fastest is
            reported (none: 1 and torch's default).
        pk_budget_s: Time budget of the timed pytorch-kinematics IK repeats per setting [s].
        data: train: dataset file (all of it, or its first --n-samples); built with bcjax.data.build where missing.
        checkpoint: policy: checkpoint directory (a fresh network where missing).
        epochs: train: full-batch epochs of each loop; bcjax_s and torch_s are always for 10,000 epochs,
            extrapolated from the per-epoch time when fewer ran.
        torch_epochs: train: epochs of the PyTorch loop (none: --epochs).
        n_samples: train: samples (none: all of --data, or 10000 built where it is missing).
        train_chunk: train: epochs per compiled bcjax chunk (none: 1000 on CPU, 10000 on GPU).
        train_budget_s: train: wall-time budget of each timed loop [s] (none: 75 on CPU, none on GPU; 0: none).
        train_seeds: train: models trained at once (bcjax.train.sweep) for the model-epochs/s rows (none: 64 on GPU,
            none on CPU).
        policy_calls: policy: timed single calls per latency figure.
        horizon: rollout: steps per trajectory.
        mj_step_traj: rollout: trajectories of the Python mujoco.mj_step loop (at most --batch).
        controllers: rollout: the controllers timed, each against CPU MuJoCo running the same law.
        fused: rollout and scaling: also time the impedance rollouts with the fused step (BCJAX_FUSE=1: bcjax.sim.fuse).
        scaling_cap: scaling: largest IK / FK / training batch (none: 1e5 on CPU, 1e7 on GPU).
        scaling_rollout_cap: scaling: largest rollout batch (none: 1e4 on CPU, 1e6 on GPU).
        scaling_budget_s: scaling: a figure stops growing after a batch size whose measurement took longer [s].
        markdown: Also write the figures as markdown to this file ('' with the bare flag: bench/<device-name>.md);
            with scaling also its plot scaling_<device-name>.png beside it.
        with_scaling: Make `all` run the scaling target too.
        cache_runs: cache: cold/warm pairs of the evaluation, each with a fresh cache folder (the median is reported).
    """

    what: Literal["fk", "ik", "train", "policy", "rollout", "scaling", "cache", "all"] = dataclasses.field(
        default="all", metadata={"positional": True}
    )
    batch: int | None = None
    repeats: int = 5
    seed: int = 0
    tol_m: float = dataclasses.field(default=1e-4, metadata={"flag": "tol", "aliases": ("tol-m",)})
    mjx_batch: int | None = None
    pk_fk_batch: int | None = None
    fk_large: tuple[int, ...] | None = None
    mj_cpu_n: int = 20_000
    pk_ik_n: int = 500
    pk_retries: tuple[int, ...] = (1, 10)
    pk_iters: int = 50
    torch_threads: tuple[int, ...] | None = None
    pk_budget_s: float = 6.0
    data: str = "data/default.npz"
    checkpoint: str = "runs/default"
    epochs: int = PAPER_EPOCHS
    torch_epochs: int | None = None
    n_samples: int | None = None
    train_chunk: int | None = None
    train_budget_s: float | None = None
    train_seeds: int | None = None
    policy_calls: int = 2000
    horizon: int = 50
    mj_step_traj: int = 200
    controllers: tuple[str, ...] = ("servo", "impedance")
    fused: bool = True
    scaling_cap: int | None = None
    scaling_rollout_cap: int | None = None
    scaling_budget_s: float = 20.0
    markdown: str | None = dataclasses.field(
        default=None, metadata={"argparse": {"nargs": "?", "const": ""}, "metavar": "PATH"}
    )
    with_scaling: bool = False
    cache_runs: int = 1

    def __post_init__(self):
        counts = (
            "batch",
            "repeats",
            "mjx_batch",
            "pk_fk_batch",
            "mj_cpu_n",
            "pk_ik_n",
            "pk_iters",
            "epochs",
            "torch_epochs",
            "n_samples",
            "train_chunk",
            "train_seeds",
            "policy_calls",
            "horizon",
            "mj_step_traj",
            "scaling_cap",
            "scaling_rollout_cap",
            "cache_runs",
        )
        for name in counts:
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
                raise InvalidArgumentError(f"--{name.replace('_', '-')} must be a positive integer, got {v!r}")
        for name in ("pk_retries", "torch_threads", "fk_large"):
            v = getattr(self, name)
            if v is not None and (not v or any(int(t) < 1 for t in v)):
                raise InvalidArgumentError(f"--{name.replace('_', '-')} must be positive integers, got {v!r}")
        for name in ("tol_m", "pk_budget_s", "scaling_budget_s"):
            if not getattr(self, name) > 0:
                raise InvalidArgumentError(f"--{name.replace('_', '-')} must be > 0, got {getattr(self, name)!r}")
        if not self.controllers or any(c not in CONTROLLERS for c in self.controllers):
            raise InvalidArgumentError(
                f"--controllers must name some of {', '.join(CONTROLLERS)}, got {self.controllers!r}"
            )
        if self.train_budget_s is not None and not self.train_budget_s >= 0:
            raise InvalidArgumentError(f"--train-budget-s must be >= 0, got {self.train_budget_s!r}")
