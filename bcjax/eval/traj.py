"""Reference paths for evaluation: SquareTraj, circles, random splines, freehand.

Every generator returns a ``Trajectory``: points ``x`` (T, 3) [m] in the robot
base frame, evenly spaced along the path, with timestamps ``t`` (T,) [s] from
the arc length at a constant speed (0.1 m/s unless told otherwise), so
``|x[i+1] - x[i]| / (t[i+1] - t[i]) == speed`` for every segment.

- ``square``: the paper's SquareTraj. A square of side ``side`` in the XY
  plane at the height of its centre, with rounded corners (quarter circles of
  radius ``corner_radius``, so the path is tangent-continuous), rotated by
  ``yaw`` about z and tilted by ``tilt`` about its own (yawed) x axis through
  the centre. A closed loop: the last point repeats the first.
- ``circle``: a closed circle about any normal.
- ``random_path``: a centripetal Catmull-Rom spline through random waypoints,
  guaranteed inside a workspace box.
- ``load_freehand``: a path drawn with ``python -m bcjax.draw`` (or any CSV /
  JSON list of points), resampled to even spacing.

These are numpy path generators, not jitted code; ``from_spec`` dispatches on
a kind name for command lines.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import math
from pathlib import Path

import numpy as np

from bcjax._util import atomic
from bcjax._util.errors import InvalidArgumentError
from bcjax.robot import workspace

#: The dataset's sampling box [m] as ((x_lo, x_hi), (y_lo, y_hi), (z_lo, z_hi)) (bcjax.robot.workspace.DEFAULT).
DEFAULT_WORKSPACE = workspace.DEFAULT.box
#: The default box of ``random_path`` [m]: DEFAULT_WORKSPACE shrunk by 5 cm a side (bcjax.robot.workspace.RANDOM).
RANDOM_WORKSPACE = workspace.RANDOM.box
#: The kinds ``from_spec`` knows.
KINDS = ("square", "circle", "random", "freehand")
#: Default path speed [m/s].
SPEED = 0.1


@dataclasses.dataclass(frozen=True, eq=False)
class Trajectory:
    """A timed reference path.

    Attributes:
        t: Timestamps, shape (T,) [s], starting at 0, non-decreasing.
        x: Hand-origin targets, shape (T, 3) [m], base frame.
        name: What the path is ("square", "circle", "random", "freehand").
    """

    t: np.ndarray
    x: np.ndarray
    name: str = ""

    def __post_init__(self):
        t = np.array(self.t, dtype=np.float64)
        x = np.array(self.x, dtype=np.float64)
        if t.ndim != 1 or x.shape != (t.shape[0], 3):
            raise InvalidArgumentError(f"Trajectory needs t (T,) and x (T, 3); got t {t.shape} and x {x.shape}")
        t.flags.writeable = False
        x.flags.writeable = False
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "x", x)

    @property
    def n_points(self) -> int:
        """Number of samples T."""
        return int(self.t.shape[0])

    @property
    def length(self) -> float:
        """Polyline length of ``x`` [m]."""
        return float(arc_length(self.x)[-1])

    @property
    def duration(self) -> float:
        """Time from the first to the last sample [s]."""
        return float(self.t[-1] - self.t[0])


# ---------------------------------------------------------------------------
# Polylines: arc length, resampling, timing


def _polyline(x, what: str = "x") -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[0] < 2:
        raise InvalidArgumentError(f"{what} must be a polyline of shape (N >= 2, D), got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise InvalidArgumentError(f"{what} contains NaN or inf")
    return x


def arc_length(x) -> np.ndarray:
    """Cumulative polyline length at each point.

    Args:
        x: Points, shape (N, D) [m].

    Returns:
        Arc length from ``x[0]`` to each point, shape (N,) [m]; ``[0] == 0``.
    """
    x = np.asarray(x, dtype=np.float64)
    seg = np.linalg.norm(np.diff(x, axis=0), axis=-1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def resample_n(x, n: int) -> np.ndarray:
    """Resample a polyline to ``n`` points evenly spaced in arc length.

    The first and last points are kept; the others are linearly interpolated
    on the polyline. Repeated consecutive points are dropped first.

    Args:
        x: Points, shape (N, D), N >= 2 [m].
        n: Number of output points, >= 2.

    Returns:
        Points, shape (n, D) [m].

    Raises:
        ValueError: If x is not (N >= 2, D), holds NaN/inf, has zero length
            (all points identical), or n < 2.
    """
    x = _polyline(x)
    if int(n) != n or n < 2:
        raise InvalidArgumentError(f"n must be an integer >= 2, got {n!r}")
    seg = np.linalg.norm(np.diff(x, axis=0), axis=-1)
    x = x[np.concatenate([[True], seg > 0])]
    if x.shape[0] < 2:
        raise InvalidArgumentError("cannot resample a polyline whose points are all identical")
    s = arc_length(x)
    s_new = np.linspace(0.0, s[-1], int(n))
    out = np.stack([np.interp(s_new, s, x[:, k]) for k in range(x.shape[1])], axis=-1)
    out[-1] = x[-1]
    return out


def resample(x, spacing: float) -> np.ndarray:
    """Resample a polyline to points spaced ``spacing`` apart in arc length.

    The spacing is adjusted to ``L / round(L / spacing)`` (L the polyline
    length) so that both endpoints are kept and all gaps are equal.

    Args:
        x: Points, shape (N, D), N >= 2 [m].
        spacing: Desired arc-length gap, > 0 [m].

    Returns:
        Points, shape (M, D) [m], M = max(2, round(L / spacing) + 1).
    """
    if not spacing > 0:
        raise InvalidArgumentError(f"spacing must be > 0 m, got {spacing!r}")
    length = arc_length(_polyline(x))[-1]
    return resample_n(x, max(2, int(round(length / spacing)) + 1))


def from_points(x, speed: float = SPEED, name: str = "") -> Trajectory:
    """Time a polyline at constant speed: ``t = arc_length(x) / speed``.

    Args:
        x: Points, shape (T, 3) [m].
        speed: Path speed, > 0 [m/s].
        name: Trajectory name.

    Returns:
        The Trajectory with t (T,) [s].
    """
    if not speed > 0:
        raise InvalidArgumentError(f"speed must be > 0 m/s, got {speed!r}")
    x = np.asarray(x, dtype=np.float64)
    return Trajectory(t=arc_length(x) / speed, x=x, name=name)


# ---------------------------------------------------------------------------
# Workspace boxes


def _box(workspace) -> np.ndarray:
    """Workspace as an array (3, 2) of [lo, hi] rows [m].

    Accepts ((x_lo, x_hi), (y_lo, y_hi), (z_lo, z_hi)) or any object with
    ``lo`` and ``hi`` arrays (3,) such as ``bcjax.data.Workspace``.
    """
    if hasattr(workspace, "lo") and hasattr(workspace, "hi"):
        box = np.stack([np.asarray(workspace.lo, float), np.asarray(workspace.hi, float)], axis=-1)
    else:
        box = np.asarray(workspace, dtype=np.float64)
    if box.shape != (3, 2) or not np.all(np.isfinite(box)) or not np.all(box[:, 0] < box[:, 1]):
        raise InvalidArgumentError(
            f"workspace must be ((x_lo, x_hi), (y_lo, y_hi), (z_lo, z_hi)) with lo < hi, got {workspace!r}"
        )
    return box


def outside_workspace(x, workspace=DEFAULT_WORKSPACE) -> np.ndarray:
    """Mask of points outside a workspace box (its faces count as inside).

    Args:
        x: Points, shape (..., 3) [m].
        workspace: ((x_lo, x_hi), (y_lo, y_hi), (z_lo, z_hi)) [m].

    Returns:
        Bool mask, shape (...): True where any coordinate leaves the box.
    """
    box = _box(workspace)
    x = np.asarray(x, dtype=np.float64)
    if x.shape[-1:] != (3,):
        raise InvalidArgumentError(f"x must have shape (..., 3), got {x.shape}")
    return np.any((x < box[:, 0]) | (x > box[:, 1]), axis=-1)


# ---------------------------------------------------------------------------
# SquareTraj


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def square_frame(yaw: float = 0.0, tilt: float = 0.0) -> np.ndarray:
    """Rotation from the square's own frame to the base frame.

    ``R = Rz(yaw) @ Rx(tilt)``: yaw about the base z axis, then tilt about
    the square's own (yawed) x axis. Column 2 is the normal of its plane.

    Args:
        yaw: Rotation about z [rad].
        tilt: Rotation of the plane about the square's x axis [rad].

    Returns:
        Rotation matrix, shape (3, 3).
    """
    return _rot_z(yaw) @ _rot_x(tilt)


def square_corners(center=(0.4, 0.0, 0.5), side: float = 0.15, yaw: float = 0.0, tilt: float = 0.0) -> np.ndarray:
    """The four corners of the unrounded square, in the order ``square`` visits them.

    Args:
        center: Square centre, shape (3,) [m].
        side: Side length [m].
        yaw: Rotation about z [rad].
        tilt: Tilt of the plane about the square's x axis [rad].

    Returns:
        Corners, shape (4, 3) [m]: own-frame (+,-), (+,+), (-,+), (-,-).
    """
    h = side / 2
    local = np.array([[h, -h, 0.0], [h, h, 0.0], [-h, h, 0.0], [-h, -h, 0.0]])
    return np.asarray(center, float) + local @ square_frame(yaw, tilt).T


def _rounded_square_2d(s: np.ndarray, side: float, r: float) -> np.ndarray:
    """Point at arc length s on a rounded square, centred at the origin.

    Starts at (-side/2 + r, -side/2) and runs counter-clockwise: each quarter
    of the perimeter is a straight side of length side - 2r then a quarter
    circle of radius r; quarter k is quarter 0 rotated by k * 90 degrees.
    """
    h = side / 2
    a = side - 2 * r
    quarter = a + math.pi * r / 2
    k = np.minimum(np.floor(s / quarter), 3).astype(int)
    sig = s - k * quarter
    on_side = sig < a
    phi = np.where(on_side, 0.0, (sig - a) / r if r > 0 else 0.0)
    u = np.where(on_side, -h + r + sig, h - r + r * np.sin(phi))
    v = np.where(on_side, -h, -h + r - r * np.cos(phi))
    c = np.cos(k * np.pi / 2).round()
    sn = np.sin(k * np.pi / 2).round()
    return np.stack([c * u - sn * v, sn * u + c * v], axis=-1)


def square(
    center=(0.4, 0.0, 0.5),
    side: float = 0.15,
    yaw: float = 0.0,
    tilt: float = 0.0,
    points_per_side: int = 100,
    corner_radius: float = 0.01,
    speed: float = SPEED,
) -> Trajectory:
    """The paper's SquareTraj: a square loop with rounded corners.

    Before rotation the square is axis-aligned in the XY plane at the centre's
    height; it is then rotated by ``square_frame(yaw, tilt)`` about its
    centre. Corners are quarter circles of radius ``corner_radius`` tangent to
    both sides (0 gives sharp corners that the path passes through). The path
    starts on the own-frame -y side next to the (-,-) corner, runs
    counter-clockwise about the plane normal, and ends where it started.
    Points are evenly spaced in arc length, ``points_per_side`` intervals per
    side (each side being a straight part and the corner after it).

    Args:
        center: Square centre, shape (3,) [m].
        side: Side length of the unrounded square, > 0 [m].
        yaw: Rotation about z [rad].
        tilt: Tilt of the plane about the square's own x axis [rad].
        points_per_side: Arc-length intervals per side, >= 1.
        corner_radius: Corner rounding radius, 0 <= r <= side / 2 [m].
        speed: Path speed, > 0 [m/s].

    Returns:
        Trajectory with T = 4 * points_per_side + 1 samples, x[-1] == x[0].
    """
    if not side > 0:
        raise InvalidArgumentError(f"side must be > 0 m, got {side!r}")
    if not 0 <= corner_radius <= side / 2:
        raise InvalidArgumentError(f"corner_radius must be in [0, side / 2] = [0, {side / 2}] m, got {corner_radius!r}")
    if int(points_per_side) != points_per_side or points_per_side < 1:
        raise InvalidArgumentError(f"points_per_side must be an integer >= 1, got {points_per_side!r}")
    perimeter = 4 * (side - 2 * corner_radius) + 2 * math.pi * corner_radius
    s = np.linspace(0.0, perimeter, 4 * int(points_per_side) + 1)
    uv = _rounded_square_2d(s, side, corner_radius)
    local = np.concatenate([uv, np.zeros_like(uv[:, :1])], axis=-1)
    x = np.asarray(center, float) + local @ square_frame(yaw, tilt).T
    x[-1] = x[0]
    return from_points(x, speed, "square")


# ---------------------------------------------------------------------------
# Circle


def _plane_basis(normal) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Right-handed orthonormal (u, v, n) with n along ``normal``."""
    n = np.asarray(normal, dtype=np.float64)
    norm = np.linalg.norm(n)
    if n.shape != (3,) or not np.isfinite(norm) or norm == 0:
        raise InvalidArgumentError(f"normal must be a non-zero finite 3-vector, got {normal!r}")
    n = n / norm
    ref = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = ref - (ref @ n) * n
    u /= np.linalg.norm(u)
    return u, np.cross(n, u), n


def circle(
    center=(0.4, 0.0, 0.5),
    radius: float = 0.1,
    normal=(0.0, 0.0, 1.0),
    points: int = 400,
    speed: float = SPEED,
) -> Trajectory:
    """A closed circle, counter-clockwise about ``normal``.

    It starts at ``center + radius * u``, u the projection of the base x axis
    (or y, when the normal is close to x) onto the circle's plane.

    Args:
        center: Circle centre, shape (3,) [m].
        radius: Radius, > 0 [m].
        normal: Plane normal, shape (3,), any non-zero length.
        points: Number of samples T >= 3, the last repeating the first.
        speed: Path speed, > 0 [m/s].

    Returns:
        Trajectory with T = points samples.
    """
    if not radius > 0:
        raise InvalidArgumentError(f"radius must be > 0 m, got {radius!r}")
    if int(points) != points or points < 3:
        raise InvalidArgumentError(f"points must be an integer >= 3, got {points!r}")
    u, v, _ = _plane_basis(normal)
    a = np.linspace(0.0, 2 * np.pi, int(points))
    x = np.asarray(center, float) + radius * (np.cos(a)[:, None] * u + np.sin(a)[:, None] * v)
    x[-1] = x[0]
    return from_points(x, speed, "circle")


# ---------------------------------------------------------------------------
# Random spline


def random_waypoints(
    seed: int, n_waypoints: int = 6, workspace=RANDOM_WORKSPACE, max_turn: float = math.pi / 2
) -> np.ndarray:
    """Waypoints of ``random_path``: uniform in the workspace box inset by 10% a side.

    Each waypoint after the first is the first of 256 uniform draws that is
    at least a quarter of the inset box's diagonal from the previous one and
    makes the path turn by at most ``max_turn`` there (so the spline has
    neither tiny wiggles nor hairpins); where the box edge leaves no such
    draw, the far-enough draw with the gentlest turn.

    Args:
        seed: Seed of ``np.random.default_rng``.
        n_waypoints: Number of waypoints, >= 2.
        workspace: ((x_lo, x_hi), (y_lo, y_hi), (z_lo, z_hi)) [m].
        max_turn: Largest angle between consecutive legs [rad].

    Returns:
        Waypoints, shape (n_waypoints, 3) [m].
    """
    if int(n_waypoints) != n_waypoints or n_waypoints < 2:
        raise InvalidArgumentError(f"n_waypoints must be an integer >= 2, got {n_waypoints!r}")
    box = _box(workspace)
    inset = 0.1 * (box[:, 1] - box[:, 0])
    lo, hi = box[:, 0] + inset, box[:, 1] - inset
    min_gap = 0.25 * np.linalg.norm(hi - lo)
    rng = np.random.default_rng(seed)
    pts = [rng.uniform(lo, hi)]
    for _ in range(int(n_waypoints) - 1):
        cand = rng.uniform(lo, hi, size=(256, 3))
        step = cand - pts[-1]
        dist = np.linalg.norm(step, axis=-1)
        far = dist >= min_gap
        if len(pts) >= 2:
            prev = pts[-1] - pts[-2]
            cos_turn = step @ prev / (np.maximum(dist, 1e-12) * np.linalg.norm(prev))
        else:
            cos_turn = np.ones(len(cand))
        ok = far & (cos_turn >= math.cos(max_turn))
        if ok.any():
            i = int(np.argmax(ok))  # the first acceptable draw
        elif far.any():
            i = int(np.argmax(np.where(far, cos_turn, -np.inf)))  # cornered: the gentlest turn
        else:
            i = int(np.argmax(dist))
        pts.append(cand[i])
    return np.stack(pts)


def catmull_rom(p: np.ndarray, samples_per_segment: int = 64, alpha: float = 0.5) -> np.ndarray:
    """Catmull-Rom spline through points (centripetal for alpha = 0.5).

    Evaluated with the Barry-Goldman pyramid; the end tangents come from
    mirrored phantom points ``2 p[0] - p[1]`` and ``2 p[-1] - p[-2]``. The
    centripetal form has no cusps or self-intersections within a segment.

    Args:
        p: Control points, shape (N >= 2, D), consecutive points distinct.
        samples_per_segment: Samples per segment (excluding its end point).
        alpha: Knot exponent: 0 uniform, 0.5 centripetal, 1 chordal.

    Returns:
        Points, shape ((N - 1) * samples_per_segment + 1, D), through every p.
    """
    p = _polyline(p, "control points")
    if np.any(np.linalg.norm(np.diff(p, axis=0), axis=-1) == 0):
        raise InvalidArgumentError("consecutive control points must be distinct")
    q = np.concatenate([2 * p[:1] - p[1:2], p, 2 * p[-1:] - p[-2:-1]])
    knots = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(q, axis=0), axis=-1) ** alpha)])
    out = []
    for i in range(1, len(q) - 2):
        p0, p1, p2, p3 = q[i - 1 : i + 3]
        t0, t1, t2, t3 = knots[i - 1 : i + 3]
        t = np.linspace(t1, t2, samples_per_segment, endpoint=False)[:, None]
        a1 = ((t1 - t) * p0 + (t - t0) * p1) / (t1 - t0)
        a2 = ((t2 - t) * p1 + (t - t1) * p2) / (t2 - t1)
        a3 = ((t3 - t) * p2 + (t - t2) * p3) / (t3 - t2)
        b1 = ((t2 - t) * a1 + (t - t0) * a2) / (t2 - t0)
        b2 = ((t3 - t) * a2 + (t - t1) * a3) / (t3 - t1)
        out.append(((t2 - t) * b1 + (t - t1) * b2) / (t2 - t1))
    out.append(p[-1:])
    return np.concatenate(out)


def random_path(
    seed: int,
    n_waypoints: int = 6,
    workspace=RANDOM_WORKSPACE,
    points: int = 500,
    speed: float = SPEED,
) -> Trajectory:
    """A smooth open path through random waypoints, inside a workspace box.

    A centripetal Catmull-Rom spline (tangent-continuous) through
    ``random_waypoints(seed, n_waypoints, workspace)``. The waypoints lie in
    the box inset by 10% a side, which leaves room for the spline's overshoot;
    should the spline still leave the box, it is scaled per axis about the
    box centre just enough to fit (an affine map, so it stays smooth, but then
    passes near rather than through the waypoints). Deterministic for a seed.

    Args:
        seed: Seed of ``np.random.default_rng``.
        n_waypoints: Number of waypoints, >= 2.
        workspace: ((x_lo, x_hi), (y_lo, y_hi), (z_lo, z_hi)) [m].
        points: Number of samples T >= 2, evenly spaced in arc length.
        speed: Path speed, > 0 [m/s].

    Returns:
        Trajectory with T = points samples, all inside ``workspace``.
    """
    box = _box(workspace)
    dense = catmull_rom(random_waypoints(seed, n_waypoints, box), samples_per_segment=256)
    mid, half = box.mean(axis=1), (box[:, 1] - box[:, 0]) / 2
    reach = np.max(np.abs(dense - mid), axis=0)
    dense = mid + (dense - mid) * np.minimum(1.0, half / reach)
    x = np.clip(resample_n(dense, points), box[:, 0], box[:, 1])  # only float rounding to clip
    return from_points(x, speed, "random")


# ---------------------------------------------------------------------------
# Freehand files


def _number(v, where: str) -> float:
    """A finite float from a CSV cell (str) or JSON value, else ValueError naming ``where``."""
    if isinstance(v, bool) or not isinstance(v, (int, float, str)):
        raise InvalidArgumentError(f"{where}: non-numeric value {v!r}")
    try:
        f = float(v)
    except ValueError:
        raise InvalidArgumentError(f"{where}: non-numeric value {v!r}") from None
    if not math.isfinite(f):
        raise InvalidArgumentError(f"{where}: non-finite value {v!r} (NaN or inf)")
    return f


def _is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def _read_csv(text: str, src: str) -> tuple[list[list[float]], list[str]]:
    """Rows of floats and their column names (x, y[, z]) from CSV text."""
    columns: list[str] | None = None
    rows: list[list[float]] = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        cells = [c.strip() for c in line.split(",")]
        if columns is None:
            if not any(_is_number(c) for c in cells):  # a header row
                names = [c.lower() for c in cells]
                if sorted(names) not in (["x", "y"], ["x", "y", "z"]):
                    raise InvalidArgumentError(f"{src}: line {lineno}: header must be x,y or x,y,z, got {line!r}")
                columns = names
                continue
            if len(cells) not in (2, 3):
                raise InvalidArgumentError(
                    f"{src}: line {lineno}: expected 2 columns (x,y) or 3 (x,y,z), got {len(cells)}"
                )
            columns = ["x", "y", "z"][: len(cells)]
        if len(cells) != len(columns):
            raise InvalidArgumentError(
                f"{src}: line {lineno}: expected {len(columns)} columns ({','.join(columns)}), got {len(cells)}"
            )
        rows.append([_number(c, f"{src}: line {lineno}, column {j + 1}") for j, c in enumerate(cells)])
    return rows, columns or ["x", "y"]


def _read_json(text: str, src: str) -> tuple[list[list[float]], list[str]]:
    """Rows of floats and their column names from a JSON list of points."""
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise InvalidArgumentError(f"{src}: invalid JSON: {e}") from None
    if not isinstance(data, list):
        raise InvalidArgumentError(
            f"{src}: expected a JSON list of points ([x, y], [x, y, z] or {{x, y[, z]}}), got {type(data).__name__}"
        )
    rows, columns = [], None
    for i, item in enumerate(data):
        where = f"{src}: item {i}"
        if isinstance(item, dict):
            missing = [k for k in ("x", "y") if k not in item]
            if missing:
                raise InvalidArgumentError(f"{where}: missing key(s) {', '.join(missing)}")
            names = ["x", "y", "z"] if "z" in item else ["x", "y"]
            vals = [item[k] for k in names]
        elif isinstance(item, list):
            if len(item) not in (2, 3):
                raise InvalidArgumentError(f"{where}: expected [x, y] or [x, y, z], got {len(item)} values")
            names, vals = ["x", "y", "z"][: len(item)], item
        else:
            raise InvalidArgumentError(f"{where}: expected [x, y], [x, y, z] or an object with x, y[, z], got {item!r}")
        if columns is None:
            columns = names
        elif names != columns:
            raise InvalidArgumentError(f"{where}: has {len(names)} coordinates but item 0 has {len(columns)}")
        rows.append([_number(v, f"{where}, {k}") for k, v in zip(names, vals)])
    return rows, columns or ["x", "y"]


def read_points(path, z: float = 0.5) -> np.ndarray:
    """Points of a freehand file, as stored (not resampled).

    CSV: one point a line, columns x,y or x,y,z; an optional header row naming
    them (any order, any case); blank lines and lines starting with '#' are
    skipped. JSON: a list of [x, y], [x, y, z] or objects with keys x, y and
    optionally z. Files ending in .json are JSON, others are CSV unless their
    text starts with '[' or '{'.

    Args:
        path: The file.
        z: Height for points given as x, y only [m].

    Returns:
        Points, shape (N, 3) [m].

    Raises:
        ValueError: Naming the file (and line or item) if it has fewer than 2
            points, NaN/inf, non-numeric values, the wrong number of columns,
            or only identical points.
    """
    path = Path(path)
    text = path.read_text()
    src = str(path)
    if not text.strip():
        raise InvalidArgumentError(f"{src}: file is empty (no points)")
    is_json = path.suffix.lower() == ".json" or text.lstrip()[:1] in ("[", "{")
    rows, columns = (_read_json if is_json else _read_csv)(text, src)
    if len(rows) < 2:
        raise InvalidArgumentError(f"{src}: need at least 2 points, got {len(rows)}")
    pts = np.full((len(rows), 3), float(z))
    for j, name in enumerate(columns):
        pts[:, "xyz".index(name)] = [r[j] for r in rows]
    if np.all(pts == pts[0]):
        where = ", ".join(f"{v:g}" for v in pts[0])
        raise InvalidArgumentError(f"{src}: all {len(pts)} points are identical ({where}); a path needs extent")
    return pts


def load_freehand(
    path,
    z: float = 0.5,
    n: int | None = None,
    spacing: float | None = None,
    speed: float = SPEED,
) -> Trajectory:
    """A freehand path from a CSV or JSON file, resampled to even spacing.

    See ``read_points`` for the formats. The drawn polyline is resampled to
    points evenly spaced in arc length: ``n`` of them, or ``spacing`` [m]
    apart, or (neither given) as many as the file holds.

    Args:
        path: The file.
        z: Height for points given as x, y only [m].
        n: Number of output samples, >= 2.
        spacing: Arc-length gap between samples, > 0 [m].
        speed: Path speed, > 0 [m/s].

    Returns:
        Trajectory named "freehand", first and last point as in the file.

    Raises:
        ValueError: On bad files (see ``read_points``) or if both n and
            spacing are given.
    """
    pts = read_points(path, z)
    if n is not None and spacing is not None:
        raise InvalidArgumentError("give n or spacing, not both")
    x = resample(pts, spacing) if spacing is not None else resample_n(pts, len(pts) if n is None else n)
    return from_points(x, speed, "freehand")


def save_points(path, x) -> Path:
    """Write points as CSV with header x,y,z (atomically: temp file, then os.replace).

    Args:
        path: Output file.
        x: Points, shape (N, 3) [m], written with 1 um resolution.

    Returns:
        The path written.
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3:
        raise InvalidArgumentError(f"x must have shape (N, 3), got {x.shape}")
    lines = ["x,y,z"] + [f"{a:.6f},{b:.6f},{c:.6f}" for a, b, c in x]
    atomic.write_text(path, "\n".join(lines) + "\n")
    return Path(path)


# ---------------------------------------------------------------------------
# Dispatch


_GENERATORS = {"square": square, "circle": circle, "random": random_path, "freehand": load_freehand}


def from_spec(kind: str, **kwargs) -> Trajectory:
    """Build a trajectory by kind name, for command lines.

    Keyword arguments whose value is None are dropped, so a CLI can pass its
    unset options straight through.

    Args:
        kind: One of KINDS: 'square', 'circle', 'random' (needs ``seed``) or
            'freehand' (needs ``path``).
        **kwargs: Arguments of ``square``, ``circle``, ``random_path`` or
            ``load_freehand``.

    Returns:
        The Trajectory.

    Raises:
        ValueError: For an unknown kind or arguments that kind does not take.
    """
    if kind not in _GENERATORS:
        raise InvalidArgumentError(f"unknown trajectory kind {kind!r}; expected one of {', '.join(KINDS)}")
    fn = _GENERATORS[kind]
    kwargs = {k: v for k, v in kwargs.items() if v is not None}
    try:
        inspect.signature(fn).bind(**kwargs)
    except TypeError as e:
        raise InvalidArgumentError(f"trajectory kind {kind!r}: {e} (see bcjax.eval.traj.{fn.__name__})") from None
    return fn(**kwargs)


__all__ = [
    "DEFAULT_WORKSPACE",
    "KINDS",
    "RANDOM_WORKSPACE",
    "SPEED",
    "Trajectory",
    "arc_length",
    "catmull_rom",
    "circle",
    "from_points",
    "from_spec",
    "load_freehand",
    "outside_workspace",
    "random_path",
    "random_waypoints",
    "read_points",
    "resample",
    "resample_n",
    "save_points",
    "square",
    "square_corners",
    "square_frame",
]
