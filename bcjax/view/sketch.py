"""Drawing a path in the page: clicks on the scene become points on a horizontal plane.

The browser reports a click as a ray in world coordinates (viser's scene
pointer event: ``ray_origin``, ``ray_direction``). ``ray_plane`` intersects it
with the drawing plane z = ``height``; ``Sketch`` keeps the points in click
order and saves them in the CSV format of ``python -m bcjax.draw``
(``bcjax.eval.traj.save_points``: header x,y,z [m]), which ``bcjax.eval.traj.load_freehand``
reads back.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from bcjax._util.errors import InvalidArgumentError
from bcjax.eval.traj import DEFAULT_WORKSPACE, save_points


def ray_plane(origin, direction, height: float) -> np.ndarray | None:
    """Where a ray meets the horizontal plane z = height.

    Args:
        origin: Ray origin (3,) [m], world frame.
        direction: Ray direction (3,), any length > 0.
        height: Plane height [m].

    Returns:
        The point (3,) [m] with z = height exactly, or None when the ray is
        parallel to the plane or the plane lies behind the origin.
    """
    o = np.asarray(origin, np.float64)
    d = np.asarray(direction, np.float64)
    if o.shape != (3,) or d.shape != (3,) or not (np.all(np.isfinite(o)) and np.all(np.isfinite(d))):
        raise InvalidArgumentError(f"ray origin and direction must be 3 finite numbers, got {origin!r}, {direction!r}")
    if abs(d[2]) < 1e-9 * max(np.linalg.norm(d), 1e-300):
        return None
    s = (height - o[2]) / d[2]
    if s <= 0:
        return None
    p = o + s * d
    p[2] = float(height)
    return p


@dataclasses.dataclass
class Sketch:
    """Points clicked on the drawing plane, in click order.

    Attributes:
        height: Height of the plane [m]; every point has this z.
        xlim: Accepted x range (lo, hi) [m].
        ylim: Accepted y range (lo, hi) [m].
        points: The points so far, each (x, y, z) [m].
    """

    height: float = 0.5
    xlim: tuple[float, float] = DEFAULT_WORKSPACE[0]
    ylim: tuple[float, float] = DEFAULT_WORKSPACE[1]
    points: list[tuple[float, float, float]] = dataclasses.field(default_factory=list)

    def __post_init__(self):
        if not math.isfinite(self.height):
            raise InvalidArgumentError(f"height must be finite, got {self.height!r}")
        if not (self.xlim[0] < self.xlim[1] and self.ylim[0] < self.ylim[1]):
            raise InvalidArgumentError(
                f"limits must be (lo, hi) with lo < hi, got xlim {self.xlim} and ylim {self.ylim}"
            )

    def set_height(self, height: float) -> None:
        """Move the plane (and every point on it) to z = height [m]."""
        if not math.isfinite(height):
            raise InvalidArgumentError(f"height must be finite, got {height!r}")
        self.height = float(height)
        self.points = [(x, y, self.height) for x, y, _ in self.points]

    def add_ray(self, origin, direction) -> tuple[float, float, float] | str:
        """Add the point where a click ray meets the plane.

        Returns:
            The point added, or a message saying why none was (the ray misses
            the plane, or meets it outside xlim x ylim).
        """
        p = ray_plane(origin, direction, self.height)
        if p is None:
            return f"the click ray does not meet the plane z = {self.height:g} m; turn the view to look at it"
        return self.add_xy(p[0], p[1])

    def add_xy(self, x: float, y: float) -> tuple[float, float, float] | str:
        """Add (x, y, height); returns it, or a message if it lies outside the drawing area."""
        if not (self.xlim[0] <= x <= self.xlim[1] and self.ylim[0] <= y <= self.ylim[1]):
            return (
                f"({x:.3f}, {y:.3f}) lies outside the drawing area x {self.xlim[0]:g}..{self.xlim[1]:g}, "
                f"y {self.ylim[0]:g}..{self.ylim[1]:g} m"
            )
        pt = (float(x), float(y), self.height)
        self.points.append(pt)
        return pt

    def undo(self) -> None:
        """Drop the last point."""
        if self.points:
            self.points.pop()

    def clear(self) -> None:
        """Drop every point."""
        self.points.clear()

    def array(self) -> np.ndarray:
        """The points, shape (N, 3) [m]."""
        return np.array(self.points, np.float64).reshape(-1, 3)

    def save(self, path) -> Path:
        """Write the points as CSV (x,y,z header; bcjax.eval.traj.save_points).

        Raises:
            ValueError: With fewer than 2 distinct points (not a path).
        """
        x = self.array()
        if len(x) < 2 or np.all(x == x[0]):
            raise InvalidArgumentError(
                f"a drawn path needs at least 2 distinct points, got {len(x)}; click on the plane to add some"
            )
        return save_points(path, x)
