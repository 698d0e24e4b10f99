"""The workspace: the axis-aligned box of hand-origin targets the policy is trained on.

One home for the box: the dataset builder samples it, the random paths stay
inside it shrunk by 5 cm a side, evaluation warns outside it, and the
benchmarks draw their workspace targets from it.
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import jax
from bcjax._util.errors import InvalidArgumentError


@dataclasses.dataclass(frozen=True)
class Workspace:
    """An axis-aligned box of hand-origin targets [m], base frame.

    Attributes:
        x: x range LO,HI [m].
        y: y range LO,HI [m].
        z: z range LO,HI [m].
    """

    x: tuple[float, float] = (0.2, 0.6)
    y: tuple[float, float] = (-0.3, 0.3)
    z: tuple[float, float] = (0.3, 0.7)

    def __post_init__(self):
        for ax in "xyz":
            r = tuple(float(v) for v in getattr(self, ax))
            if len(r) != 2 or not all(math.isfinite(v) for v in r) or not r[0] < r[1]:
                raise InvalidArgumentError(
                    f"workspace {ax} range must be two finite numbers LO,HI with LO < HI [m], got {getattr(self, ax)!r}"
                )
            object.__setattr__(self, ax, r)

    @property
    def lo(self) -> np.ndarray:
        """Lower corner (3,) [m]."""
        return np.array([self.x[0], self.y[0], self.z[0]])

    @property
    def hi(self) -> np.ndarray:
        """Upper corner (3,) [m]."""
        return np.array([self.x[1], self.y[1], self.z[1]])

    @property
    def box(self) -> tuple[tuple[float, float], ...]:
        """((x_lo, x_hi), (y_lo, y_hi), (z_lo, z_hi)) [m]."""
        return (self.x, self.y, self.z)

    def shrunk(self, margin: float) -> Workspace:
        """The box with ``margin`` [m] taken off every side."""
        return Workspace(*((round(lo + margin, 12), round(hi - margin, 12)) for lo, hi in self.box))

    def sample(self, key: jax.Array, n: int) -> jax.Array:
        """n uniform targets, shape (n, 3) [m]."""
        import jax  # here: the box itself (a command line's options) needs no JAX
        import jax.numpy as jnp

        u = jax.random.uniform(key, (n, 3))
        return jnp.asarray(self.lo + (self.hi - self.lo) * u, jnp.float32)

    def contains(self, x, margin: float = 0.0) -> np.ndarray:
        """Mask (...) of points inside the box grown by ``margin`` [m]."""
        x = np.asarray(x)
        return np.all((x >= self.lo - margin) & (x <= self.hi + margin), axis=-1)

    def as_dict(self) -> dict[str, list[float]]:
        """{'x': [lo, hi], 'y': ..., 'z': ...} [m], as checkpoints and metrics.json record it."""
        return {ax: list(getattr(self, ax)) for ax in "xyz"}


#: The default box (the dataset builder's): x 0.2..0.6, y -0.3..0.3, z 0.3..0.7 m.
DEFAULT = Workspace()
#: The box of random evaluation paths: DEFAULT shrunk by 5 cm a side.
RANDOM = DEFAULT.shrunk(0.05)
