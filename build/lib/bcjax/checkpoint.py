"""Checkpoints: one directory per run, written atomically.

    runs/NAME/
      params.msgpack   network, normalisation and limits (flax serialization)
      opt_state.msgpack  Adam state and epoch, for --resume
      config.json      the TrainConfig of the run
      meta.json        dataset hash, epochs done, final metrics, versions

We use flax.serialization (msgpack) rather than orbax-checkpoint: the state is
a few tens of kB, one process writes it, and a plain file pair written into a
temporary directory that is renamed into place is atomic and easy to verify;
orbax's async, multi-host machinery buys nothing at this size.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

from bcjax import atomic
from bcjax.model import architecture, policy

PARAMS = "params.msgpack"
OPT = "opt_state.msgpack"
CONFIG = "config.json"
META = "meta.json"


class CheckpointError(ValueError):
    """A checkpoint is missing, corrupt or does not match the run."""


def dataset_hash(x: np.ndarray, q: np.ndarray) -> str:
    """sha256 of the float32 bytes of a dataset (x, q)."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(x, np.float32).tobytes())
    h.update(np.ascontiguousarray(q, np.float32).tobytes())
    return h.hexdigest()


def save(path, params, opt_state, config: dict, meta: dict) -> Path:
    """Write a checkpoint directory atomically (old contents replaced only on success)."""
    path = Path(path)
    with atomic.atomic_dir(path) as tmp:
        (tmp / PARAMS).write_bytes(serialization.to_bytes(jax.device_get(params)))
        (tmp / OPT).write_bytes(serialization.msgpack_serialize(serialization.to_state_dict(jax.device_get(opt_state))))
        (tmp / CONFIG).write_text(json.dumps(config, indent=2) + "\n")
        (tmp / META).write_text(json.dumps(meta, indent=2) + "\n")
    return path


def _require(path: Path) -> None:
    if not path.is_dir():
        raise CheckpointError(f"checkpoint directory not found: {path} (train one with `make train`)")
    for name in (PARAMS, CONFIG, META):
        if not (path / name).is_file():
            raise CheckpointError(f"{path} is not a complete checkpoint: {name} is missing")


def read_json(path: Path, name: str) -> dict:
    try:
        return json.loads((path / name).read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CheckpointError(f"{path / name} is corrupt: {e}") from e


def load_params(path) -> tuple[dict, dict, dict]:
    """Return (params, config, meta) of a checkpoint directory."""
    path = Path(path)
    _require(path)
    try:
        params = serialization.msgpack_restore((path / PARAMS).read_bytes())
    except Exception as e:  # msgpack raises several unrelated types
        raise CheckpointError(f"{path / PARAMS} is corrupt: {e}") from e
    if not isinstance(params, dict) or not {"net", "norm", "limits"} <= set(params):
        raise CheckpointError(f"{path / PARAMS} does not hold bcjax policy parameters")
    params = jax.tree_util.tree_map(jnp.asarray, params)
    try:
        architecture(params)
    except (KeyError, TypeError, AttributeError) as e:
        raise CheckpointError(f"{path / PARAMS} has an unexpected layout: {e}") from e
    return params, read_json(path, CONFIG), read_json(path, META)


def load_opt_state(path, template) -> Any:
    """Restore the optimizer state saved beside the parameters into ``template``."""
    path = Path(path)
    if not (path / OPT).is_file():
        raise CheckpointError(f"{path} has no {OPT}: cannot resume")
    try:
        state = serialization.msgpack_restore((path / OPT).read_bytes())
        return serialization.from_state_dict(template, state)
    except Exception as e:
        raise CheckpointError(f"{path / OPT} is corrupt or from another configuration: {e}") from e


@dataclasses.dataclass(frozen=True)
class Policy:
    """A trained policy: ``pi(x)`` maps (..., 3) [m] to (..., 7) [rad], jitted, in limits.

    Attributes:
        params: Parameters for the pure ``bcjax.policy(params, x)``.
        config: The training configuration (dict).
        meta: Dataset hash, epochs and final metrics (dict).
        path: The checkpoint directory.
    """

    params: dict
    config: dict
    meta: dict
    path: Path
    _fn: Callable = dataclasses.field(repr=False, default=jax.jit(policy))

    def __call__(self, x) -> jax.Array:
        return self._fn(self.params, x)


def load_policy(path) -> Policy:
    """Load a checkpoint directory written by ``python -m bcjax.train``.

    Raises:
        CheckpointError: if the directory is missing, incomplete or corrupt.
    """
    params, config, meta = load_params(path)
    return Policy(params=params, config=config, meta=meta, path=Path(path))
