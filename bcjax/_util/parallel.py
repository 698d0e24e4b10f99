"""Data parallelism over all local devices with jax.sharding.

The batch axis of targets (dataset generation) and of training samples is
sharded over a 1-D mesh of the local devices; parameters and optimizer state
are replicated. XLA's SPMD partitioner inserts the reductions (for example
the mean of the loss). On one device this is a no-op. For several hosts, call
``jax.distributed.initialize()`` first (see README): ``jax.devices()`` then
spans all hosts, and the same code shards over them.
"""

from __future__ import annotations

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from bcjax._util.errors import InvalidArgumentError

AXIS = "batch"


def batch_mesh(devices=None) -> Mesh:
    """A 1-D mesh named 'batch' over ``devices`` (all devices by default)."""
    devices = jax.devices() if devices is None else devices
    return Mesh(np.asarray(devices), (AXIS,))


def shard_batch(a, mesh: Mesh | None = None) -> jax.Array:
    """Place ``a`` with its axis 0 split over the mesh (its size must divide evenly)."""
    mesh = mesh or batch_mesh()
    if a.shape[0] % mesh.size:
        raise InvalidArgumentError(f"batch of {a.shape[0]} does not split over {mesh.size} devices; pad it first")
    spec = P(AXIS, *([None] * (np.ndim(a) - 1)))
    return jax.device_put(a, NamedSharding(mesh, spec))


def replicate(tree, mesh: Mesh | None = None):
    """Place every leaf of ``tree`` on all devices of the mesh."""
    mesh = mesh or batch_mesh()
    return jax.device_put(tree, NamedSharding(mesh, P()))
