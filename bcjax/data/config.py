"""The dataset builder's options (``python -m bcjax.data``), importable without JAX: ``--help`` needs no more."""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

from bcjax._util import cli
from bcjax._util.errors import InvalidArgumentError
from bcjax.robot.workspace import Workspace


@dataclasses.dataclass(frozen=True)
class DataConfig:
    """Build an expert dataset: workspace targets labelled by batched IK.

    Attributes:
        n: Number of targets to sample.
        seed: PRNG seed of the targets.
        out: Output file: .npz (arrays x, q) or .json (the paper's schema), written in one atomic step.
        workspace: The box the targets are sampled from.
        chunk: Targets solved per compiled IK call.
        tol: IK tolerance [m]: targets not solved to it are dropped.
        continuity_pairs: Target pairs of the label-continuity check.
        continuity_dist: Distance of the continuity check's pairs [m].
        orientation: Hand orientation the labels hold: 'none' (position only) or 'down' (hand z axis along
            the base's -z, as a pen or gripper over a table).
    """

    n: int = 10_000
    seed: int = 0
    out: str = "data/default.npz"
    workspace: Workspace = cli.nested(Workspace(), flags={"x": "x", "y": "y", "z": "z"})
    chunk: int = 2_000
    tol: float = 1e-4
    continuity_pairs: int = 1_000
    continuity_dist: float = 0.01
    orientation: Literal["none", "down"] = "none"

    def __post_init__(self):
        for name in ("n", "chunk", "continuity_pairs"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise InvalidArgumentError(f"{name} must be a positive integer, got {v!r}")
        for name in ("tol", "continuity_dist"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InvalidArgumentError(f"{name} must be a finite number > 0, got {v!r}")
