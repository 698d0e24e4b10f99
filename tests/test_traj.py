"""Tests of bcjax.eval.traj: SquareTraj geometry, circles, random splines, resampling, freehand files.

Run as a script (``python tests/test_traj.py --write-example``) to regenerate
experiments/freehand_example.csv from ``figure_eight_example``.
"""

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from bcjax.eval import traj

EXAMPLE = Path(__file__).resolve().parent.parent / "experiments" / "freehand_example.csv"


def rot_z(a):
    """Rotation about z by a [rad], typed in here (independent of bcjax)."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def gaps(x):
    """Chord lengths between consecutive points, shape (N - 1,) [m]."""
    return np.linalg.norm(np.diff(x, axis=0), axis=-1)


def turning_angles(x):
    """Angle between consecutive segments, shape (N - 2,) [rad]."""
    d = np.diff(x, axis=0)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return np.arccos(np.clip(np.sum(d[1:] * d[:-1], axis=-1), -1.0, 1.0))


def figure_eight_example(seed: int = 8, n: int = 150) -> np.ndarray:
    """The bundled freehand example: a wobbly, unevenly paced figure-eight, (n, 3) [m].

    A lemniscate of Gerono (x ~ sin t cos t, y ~ sin t) in x 0.25..0.55,
    y -0.2..0.2 at z 0.5, rotated by 4 degrees, with a warped pace (a hand
    slows and speeds up), slow wobbles of a few mm, 0.5 mm jitter, and ends
    that do not quite meet; rounded to 1 um like the drawer's files.
    """
    rng = np.random.default_rng(seed)
    s = np.linspace(0.0, 1.0, n)
    th = 0.15 + 2 * np.pi * 0.985 * (s + 0.025 * np.sin(4 * np.pi * s + rng.uniform(0, 2 * np.pi)))
    u, v = 0.24 * np.sin(th) * np.cos(th), 0.17 * np.sin(th)
    for k in (2, 3, 5):
        u += rng.uniform(2e-3, 5e-3) * 2 / k * np.sin(2 * np.pi * k * s + rng.uniform(0, 2 * np.pi))
        v += rng.uniform(2e-3, 5e-3) * 2 / k * np.sin(2 * np.pi * k * s + rng.uniform(0, 2 * np.pi))
    u += rng.normal(0.0, 5e-4, n)
    v += rng.normal(0.0, 5e-4, n)
    a = np.radians(4.0)
    x = 0.40 + np.cos(a) * u - np.sin(a) * v
    y = 0.0 + np.sin(a) * u + np.cos(a) * v
    pts = np.stack([np.clip(x, 0.25, 0.55), np.clip(y, -0.2, 0.2), np.full(n, 0.5)], axis=-1)
    return np.round(pts, 6)


# ---------------------------------------------------------------------------
# Trajectory and timing


def test_trajectory_validates_shapes():
    """A Trajectory with x not (T, 3) matching t (T,) raises ValueError."""
    with pytest.raises(ValueError, match=r"t \(T,\) and x \(T, 3\)"):
        traj.Trajectory(t=np.zeros(4), x=np.zeros((5, 3)))


def test_trajectory_arrays_are_read_only():
    """A Trajectory's arrays are float64 copies that cannot be written."""
    x = np.zeros((3, 3), np.float32)
    x[1, 0], x[2, 0] = 1.0, 2.0
    tr = traj.from_points(x)
    x[0, 0] = 9.0
    assert tr.x.dtype == np.float64 and tr.x[0, 0] == 0.0
    with pytest.raises(ValueError):
        tr.x[0, 0] = 1.0


@pytest.mark.parametrize("speed", [0.05, 0.1, 0.3])
def test_timestamps_match_speed(speed):
    """Every segment of every generator is covered at the given speed (to 1e-9 relative)."""
    for tr in (
        traj.square(speed=speed),
        traj.circle(speed=speed),
        traj.random_path(3, speed=speed),
    ):
        assert tr.t[0] == 0.0
        v = gaps(tr.x) / np.diff(tr.t)
        np.testing.assert_allclose(v, speed, rtol=1e-9)
        assert tr.duration == pytest.approx(tr.length / speed, rel=1e-12)


def test_default_speed_is_0p1():
    """Without a speed argument paths run at 0.1 m/s."""
    tr = traj.square()
    assert tr.duration == pytest.approx(tr.length / 0.1, rel=1e-12)


def test_from_points_rejects_bad_speed():
    """speed <= 0 raises ValueError."""
    with pytest.raises(ValueError, match="speed"):
        traj.from_points(np.eye(3), speed=0.0)


# ---------------------------------------------------------------------------
# SquareTraj


def test_square_is_closed_and_sized():
    """The square has 4 * points_per_side + 1 samples and ends where it starts."""
    tr = traj.square(points_per_side=37)
    assert tr.x.shape == (4 * 37 + 1, 3)
    np.testing.assert_array_equal(tr.x[0], tr.x[-1])
    assert tr.name == "square"


def test_square_perimeter():
    """The path is 4 (side - 2 r) + 2 pi r long, less the arcs' chord deficit 2 pi step^2 / (24 r) (to 10%)."""
    side, r, pps = 0.15, 0.01, 200
    tr = traj.square(side=side, corner_radius=r, points_per_side=pps)
    perimeter = 4 * (side - 2 * r) + 2 * math.pi * r
    step = perimeter / (4 * pps)
    deficit = 2 * math.pi * step**2 / (24 * r)
    assert perimeter - tr.length == pytest.approx(deficit, rel=0.1)


def test_square_extent_and_straight_sides():
    """Untilted, unyawed: the extent is side x side, and each straight part is side - 2 r long (1e-9 m)."""
    c, side, r = np.array([0.4, 0.0, 0.5]), 0.15, 0.02
    x = traj.square(center=c, side=side, corner_radius=r, points_per_side=300).x - c
    h = side / 2
    np.testing.assert_allclose(x[:, :2].min(axis=0), [-h, -h], atol=1e-12)
    np.testing.assert_allclose(x[:, :2].max(axis=0), [h, h], atol=1e-12)
    step = (4 * (side - 2 * r) + 2 * math.pi * r) / 1200
    for axis, value in ((1, -h), (0, h), (1, h), (0, -h)):
        on = np.abs(x[:, axis] - value) < 1e-12
        other = x[on, 1 - axis]
        # Straight part: [-h + r, h - r] sampled at spacing `step`.
        assert other.min() >= -h + r - 1e-12 and other.max() <= h - r + 1e-12
        assert other.max() - other.min() == pytest.approx(side - 2 * r, abs=step + 1e-9)


def test_square_corners_are_rounded_by_radius():
    """Each corner is passed at r (sqrt 2 - 1) from the sharp corner (within 0.05 mm), in visiting order."""
    side, r = 0.15, 0.01
    tr = traj.square(side=side, corner_radius=r, points_per_side=500)
    corners = traj.square_corners(side=side)
    d = np.linalg.norm(tr.x[:, None, :] - corners[None], axis=-1)
    np.testing.assert_allclose(d.min(axis=0), r * (math.sqrt(2) - 1), atol=5e-5)
    assert np.all(np.diff(np.argmin(d, axis=0)) > 0)


def test_square_corners_values():
    """square_corners of the default square are (0.4 +- 0.075, +-0.075, 0.5) counter-clockwise from (+,-)."""
    h = 0.075
    np.testing.assert_allclose(
        traj.square_corners(),
        [[0.4 + h, -h, 0.5], [0.4 + h, h, 0.5], [0.4 - h, h, 0.5], [0.4 - h, -h, 0.5]],
        atol=1e-15,
    )


def test_square_sharp_corners_are_on_path():
    """With corner_radius 0 the path passes exactly through the four corners (1e-12 m)."""
    tr = traj.square(side=0.12, corner_radius=0.0, points_per_side=10)
    corners = traj.square_corners(side=0.12)
    d = np.linalg.norm(tr.x[:, None, :] - corners[None], axis=-1).min(axis=0)
    np.testing.assert_allclose(d, 0.0, atol=1e-12)


def test_square_constant_height_without_tilt():
    """With tilt 0 every point is at the centre's height (1e-15 m), for any yaw."""
    tr = traj.square(center=(0.35, 0.05, 0.42), yaw=0.7)
    np.testing.assert_allclose(tr.x[:, 2], 0.42, atol=1e-15)


def test_square_yaw_rotates_about_centre():
    """yaw = a gives the yaw-0 square rotated by Rz(a) about the centre, corners included (1e-12 m)."""
    c, a = np.array([0.4, -0.05, 0.5]), 0.6
    x0 = traj.square(center=c).x - c
    x1 = traj.square(center=c, yaw=a).x - c
    np.testing.assert_allclose(x1, x0 @ rot_z(a).T, atol=1e-12)
    k0 = traj.square_corners(center=c) - c
    k1 = traj.square_corners(center=c, yaw=a) - c
    np.testing.assert_allclose(k1, k0 @ rot_z(a).T, atol=1e-12)
    # A quarter turn maps the corner set onto itself, shifted by one.
    kq = traj.square_corners(center=c, yaw=math.pi / 2)
    np.testing.assert_allclose(kq, np.roll(traj.square_corners(center=c), -1, axis=0), atol=1e-12)


@pytest.mark.parametrize("yaw,tilt", [(0.0, 0.4), (0.9, -0.3), (-1.2, 1.0)])
def test_square_tilt_keeps_points_on_tilted_plane(yaw, tilt):
    """Tilted squares lie on the plane through the centre with normal Rz(yaw) (0, -sin tilt, cos tilt) (1e-12 m)."""
    c = np.array([0.4, 0.0, 0.5])
    tr = traj.square(center=c, yaw=yaw, tilt=tilt)
    n = rot_z(yaw) @ np.array([0.0, -np.sin(tilt), np.cos(tilt)])
    np.testing.assert_allclose((tr.x - c) @ n, 0.0, atol=1e-12)
    np.testing.assert_allclose((traj.square_corners(c, yaw=yaw, tilt=tilt) - c) @ n, 0.0, atol=1e-12)
    # The tilt axis (the square's own x axis) stays horizontal: the shape is rigidly rotated.
    flat = traj.square(center=c, yaw=yaw).x - c
    np.testing.assert_allclose(np.linalg.norm(tr.x - c, axis=-1), np.linalg.norm(flat, axis=-1), atol=1e-12)
    if tilt != 0:
        assert np.ptp(tr.x[:, 2]) > 0.1 * abs(np.sin(tilt))


def test_square_is_smooth_and_even():
    """Rounded corners: the heading turns by at most 1.01 step / r per sample; spacing std/mean < 1e-3."""
    side, r, pps = 0.15, 0.01, 100
    tr = traj.square(side=side, corner_radius=r, points_per_side=pps)
    step = (4 * (side - 2 * r) + 2 * math.pi * r) / (4 * pps)
    assert turning_angles(tr.x).max() <= 1.01 * step / r
    g = gaps(tr.x)
    assert g.std() / g.mean() < 1e-3


@pytest.mark.parametrize(
    "kwargs,match",
    [({"side": 0.0}, "side"), ({"corner_radius": 0.1}, "corner_radius"), ({"points_per_side": 0}, "points_per_side")],
)
def test_square_rejects_bad_arguments(kwargs, match):
    """Non-positive side, corner_radius > side / 2 or points_per_side < 1 raise ValueError."""
    with pytest.raises(ValueError, match=match):
        traj.square(**kwargs)


# ---------------------------------------------------------------------------
# Circle


@pytest.mark.parametrize("normal", [(0, 0, 1), (1, 0, 0), (1, 2, -0.5)])
def test_circle_radius_and_planarity(normal):
    """Every point is at the radius (1e-12 m) in the plane through the centre normal to `normal` (1e-12 m)."""
    c, r = np.array([0.4, 0.1, 0.5]), 0.08
    tr = traj.circle(center=c, radius=r, normal=normal, points=333)
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    assert tr.x.shape == (333, 3)
    np.testing.assert_allclose(np.linalg.norm(tr.x - c, axis=-1), r, atol=1e-12)
    np.testing.assert_allclose((tr.x - c) @ n, 0.0, atol=1e-12)
    np.testing.assert_array_equal(tr.x[0], tr.x[-1])
    # Counter-clockwise about the normal: the angular momentum points along it.
    assert np.cross(tr.x[:-1] - c, np.diff(tr.x, axis=0)).sum(axis=0) @ n > 0


def test_circle_length():
    """The path is the regular polygon of points - 1 equal sides inscribed in the circle (1e-12 relative)."""
    n, r = 400, 0.1
    tr = traj.circle(radius=r, points=n)
    assert tr.length == pytest.approx((n - 1) * 2 * r * math.sin(math.pi / (n - 1)), rel=1e-12)
    g = gaps(tr.x)
    assert g.std() / g.mean() < 1e-12


def test_circle_rejects_zero_normal():
    """A zero normal raises ValueError."""
    with pytest.raises(ValueError, match="normal"):
        traj.circle(normal=(0, 0, 0))


# ---------------------------------------------------------------------------
# Random paths


def test_random_path_deterministic():
    """The same seed gives the same path bit for bit; another seed a different one."""
    a, b, c = traj.random_path(7), traj.random_path(7), traj.random_path(8)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.t, b.t)
    assert np.abs(a.x - c.x).max() > 0.01


def test_random_path_inside_workspace():
    """For 400 seeds every point lies inside the default random workspace (faces included)."""
    box = np.array(traj.RANDOM_WORKSPACE)
    for seed in range(400):  # includes seeds 303 and 375, whose raw spline leaves the box
        x = traj.random_path(seed).x
        assert not traj.outside_workspace(x, traj.RANDOM_WORKSPACE).any(), seed
        assert np.all(x >= box[:, 0]) and np.all(x <= box[:, 1])


def test_random_path_custom_workspace():
    """A path in a small flat box stays inside it and spans much of it."""
    ws = ((0.3, 0.35), (-0.02, 0.02), (0.5, 0.51))
    x = traj.random_path(1, n_waypoints=8, workspace=ws, points=300).x
    assert x.shape == (300, 3)
    assert not traj.outside_workspace(x, ws).any()
    assert np.all(np.ptp(x, axis=0) > 0.3 * np.diff(np.array(ws), axis=1)[:, 0])


def test_random_path_passes_through_waypoints():
    """When no rescaling is needed the path passes within half a spacing of every waypoint."""
    tr = traj.random_path(0, points=500)
    w = traj.random_waypoints(0)
    d = np.linalg.norm(tr.x[:, None] - w[None], axis=-1).min(axis=0)
    assert d.max() <= 0.5 * gaps(tr.x).max() + 1e-12
    np.testing.assert_allclose(tr.x[[0, -1]], w[[0, -1]], atol=1e-12)


def test_random_path_smooth_and_even():
    """Over 100 seeds the heading turns by less than 0.3 rad per ~3 mm sample; spacing std/mean < 1e-2."""
    for seed in range(100):
        x = traj.random_path(seed).x
        assert turning_angles(x).max() < 0.3, seed
        g = gaps(x)
        assert g.std() / g.mean() < 1e-2, seed


def test_random_waypoints_spread():
    """Consecutive waypoints are at least a quarter of the inset box diagonal apart."""
    box = np.array(traj.RANDOM_WORKSPACE)
    inset = 0.8 * (box[:, 1] - box[:, 0])
    for seed in range(50):
        w = traj.random_waypoints(seed, 10)
        assert gaps(w).min() >= 0.25 * np.linalg.norm(inset) - 1e-12


def test_catmull_rom_interpolates():
    """The spline passes through every control point (1e-12 m) with samples_per_segment per segment."""
    p = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 2.0], [3.0, 1.0]])
    x = traj.catmull_rom(p, samples_per_segment=10)
    assert x.shape == (31, 2)
    np.testing.assert_allclose(x[::10], p, atol=1e-12)


# ---------------------------------------------------------------------------
# Workspace


def test_default_workspace_matches_dataset_box():
    """DEFAULT_WORKSPACE is the dataset builder's sampling box (bcjax.data.Workspace)."""
    from bcjax.robot.workspace import Workspace

    ws = Workspace()
    np.testing.assert_array_equal(np.array(traj.DEFAULT_WORKSPACE), np.stack([ws.lo, ws.hi], axis=-1))
    assert traj.DEFAULT_WORKSPACE == ((0.2, 0.6), (-0.3, 0.3), (0.3, 0.7))


def test_outside_workspace_mask():
    """The mask is True exactly where a coordinate leaves the box; faces count as inside; shape (...) kept."""
    x = np.array(
        [
            [[0.4, 0.0, 0.5], [0.2, -0.3, 0.7], [0.61, 0.0, 0.5]],
            [[0.4, 0.31, 0.5], [0.4, 0.0, 0.29], [0.6, 0.3, 0.3]],
        ]
    )
    np.testing.assert_array_equal(traj.outside_workspace(x), [[False, False, True], [True, True, False]])
    assert traj.outside_workspace(x, ((0.0, 1.0), (-1.0, 1.0), (0.0, 1.0))).sum() == 0


def test_outside_workspace_accepts_dataset_workspace():
    """A bcjax.data.Workspace works as the box."""
    from bcjax.robot.workspace import Workspace

    assert traj.outside_workspace([[0.1, 0.0, 0.5]], Workspace()).tolist() == [True]


def test_bad_workspace_raises():
    """A workspace with lo >= hi raises ValueError."""
    with pytest.raises(ValueError, match="workspace"):
        traj.outside_workspace(np.zeros(3), ((0.5, 0.4), (0, 1), (0, 1)))


# ---------------------------------------------------------------------------
# Resampling


def test_resample_n_even_on_curve():
    """A spiral sampled unevenly (dense at the start) resamples to gaps with std/mean < 1e-3."""
    s = np.linspace(0, 1, 4000) ** 3
    x = np.stack([(0.05 + 0.1 * s) * np.cos(12 * s), (0.05 + 0.1 * s) * np.sin(12 * s), 0.2 * s], axis=-1)
    y = traj.resample_n(x, 300)
    assert y.shape == (300, 3)
    g = gaps(y)
    assert g.std() / g.mean() < 1e-3
    np.testing.assert_array_equal(y[[0, -1]], x[[0, -1]])
    assert traj.arc_length(y)[-1] == pytest.approx(traj.arc_length(x)[-1], rel=1e-4)


def test_resample_exact_on_straight_polyline():
    """On a bent line with repeated points, resampled points lie on the polyline at exact arc lengths (1e-12 m)."""
    x = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    y = traj.resample_n(x, 5)
    np.testing.assert_allclose(y, [[0, 0], [0.5, 0], [1, 0], [1, 0.5], [1, 1]], atol=1e-12)


def test_resample_spacing():
    """resample keeps both ends and spaces points evenly within 1% of the requested spacing."""
    x = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.1, 0.1, 0.0], [0.3, 0.1, 0.05]])
    y = traj.resample(x, 0.004)
    length = traj.arc_length(x)[-1]
    assert len(y) == round(length / 0.004) + 1
    np.testing.assert_array_equal(y[[0, -1]], x[[0, -1]])
    np.testing.assert_allclose(traj.arc_length(y)[-1] / (len(y) - 1), 0.004, rtol=0.01)


def test_resample_rejects_degenerate():
    """Identical points, a single point, NaN and n < 2 raise ValueError."""
    with pytest.raises(ValueError, match="identical"):
        traj.resample_n(np.ones((4, 3)), 10)
    with pytest.raises(ValueError, match="N >= 2"):
        traj.resample_n(np.ones((1, 3)), 10)
    with pytest.raises(ValueError, match="NaN"):
        traj.resample_n([[0, 0], [np.nan, 1]], 10)
    with pytest.raises(ValueError, match="n must"):
        traj.resample_n(np.eye(3), 1)
    with pytest.raises(ValueError, match="spacing"):
        traj.resample(np.eye(3), 0.0)


# ---------------------------------------------------------------------------
# Freehand files


def wobbly_points():
    """12 (x, y) points of a hand-drawn-ish hook [m]."""
    s = np.linspace(0, 1, 12)
    return np.stack([0.3 + 0.2 * s, 0.1 * np.sin(3 * s) + 0.01 * s**2], axis=-1)


def test_load_freehand_csv_round_trip(tmp_path):
    """save_points then load_freehand with n = N returns the points evenly respaced, ends exact (1e-6 m)."""
    p = np.concatenate([wobbly_points(), np.full((12, 1), 0.45)], axis=1)
    f = traj.save_points(tmp_path / "a.csv", p)
    assert f.read_text().splitlines()[0] == "x,y,z"
    np.testing.assert_allclose(traj.read_points(f), p, atol=1e-6)
    tr = traj.load_freehand(f)
    assert tr.name == "freehand" and tr.x.shape == (12, 3)
    np.testing.assert_allclose(tr.x[[0, -1]], p[[0, -1]], atol=1e-6)
    np.testing.assert_allclose(tr.x[:, 2], 0.45, atol=1e-6)
    g = gaps(tr.x)
    assert g.std() / g.mean() < 0.05


def test_load_freehand_csv_xy_no_header(tmp_path):
    """A headerless x,y CSV gets z from the argument; comments and blank lines are skipped."""
    xy = wobbly_points()
    f = tmp_path / "b.csv"
    f.write_text("# drawn by hand\n\n" + "\n".join(f"{float(a)!r}, {float(b)!r}" for a, b in xy) + "\n")
    pts = traj.read_points(f, z=0.6)
    np.testing.assert_allclose(pts, np.concatenate([xy, np.full((12, 1), 0.6)], axis=1), atol=1e-15)


def test_load_freehand_csv_header_any_order(tmp_path):
    """A header names the columns in any order and case."""
    f = tmp_path / "c.csv"
    f.write_text("Y,X\n0.1,0.3\n0.2,0.4\n")
    np.testing.assert_allclose(traj.read_points(f, z=0.5), [[0.3, 0.1, 0.5], [0.4, 0.2, 0.5]], atol=1e-15)


@pytest.mark.parametrize("style", ["lists2", "lists3", "objects2", "objects3"])
def test_load_freehand_json_round_trip(tmp_path, style):
    """JSON lists of [x, y] / [x, y, z] or objects {x, y[, z]} read back exactly (1e-15 m)."""
    xy = wobbly_points()
    xyz = np.concatenate([xy, np.full((12, 1), 0.55)], axis=1)
    data = {
        "lists2": xy.tolist(),
        "lists3": xyz.tolist(),
        "objects2": [{"x": a, "y": b} for a, b in xy],
        "objects3": [{"x": a, "y": b, "z": c} for a, b, c in xyz],
    }[style]
    f = tmp_path / "p.json"
    f.write_text(json.dumps(data))
    want = xyz if style.endswith("3") else np.concatenate([xy, np.full((12, 1), 0.5)], axis=1)
    np.testing.assert_allclose(traj.read_points(f), want, atol=1e-15)
    tr = traj.load_freehand(f, n=40)
    assert tr.x.shape == (40, 3)
    np.testing.assert_allclose(tr.x[[0, -1]], want[[0, -1]], atol=1e-15)


def test_load_freehand_spacing(tmp_path):
    """spacing= resamples to that arc-length gap (within 2%) and speed= times it."""
    f = traj.save_points(tmp_path / "s.csv", np.concatenate([wobbly_points(), np.full((12, 1), 0.5)], 1))
    tr = traj.load_freehand(f, spacing=0.002, speed=0.05)
    g = gaps(tr.x)
    assert g.mean() == pytest.approx(0.002, rel=0.02)
    np.testing.assert_allclose(g / np.diff(tr.t), 0.05, rtol=1e-9)
    with pytest.raises(ValueError, match="not both"):
        traj.load_freehand(f, n=10, spacing=0.01)


BAD_FILES = [
    ("one.csv", "x,y,z\n0.3,0.1,0.5\n", r"at least 2 points, got 1"),
    ("empty.csv", "\n  \n", r"empty"),
    ("header_only.csv", "x,y\n", r"at least 2 points, got 0"),
    ("nan.csv", "0.3,0.1\nnan,0.2\n0.4,0.1\n", r"line 2, column 1: non-finite value 'nan'"),
    ("inf.csv", "x,y\n0.3,0.1\n0.4,inf\n", r"line 3, column 2: non-finite value 'inf'"),
    ("word.csv", "x,y\n0.3,0.1\n0.35,0.2\n0.4,abc\n", r"line 4, column 2: non-numeric value 'abc'"),
    ("empty_cell.csv", "0.3,0.1\n0.4,\n", r"line 2, column 2: non-numeric value ''"),
    ("cols4.csv", "0.3,0.1,0.5,1\n0.4,0.2,0.5,1\n", r"line 1: expected 2 columns \(x,y\) or 3"),
    ("ragged.csv", "x,y,z\n0.3,0.1,0.5\n0.4,0.2\n", r"line 3: expected 3 columns \(x,y,z\), got 2"),
    ("header.csv", "a,b\n0.3,0.1\n0.4,0.2\n", r"line 1: header must be x,y or x,y,z"),
    ("same.csv", "0.3,0.1\n0.3,0.1\n0.3,0.1\n", r"all 3 points are identical"),
    ("bad.json", "[[0.3, 0.1], [0.4", r"invalid JSON"),
    ("dict.json", '{"x": [0.3, 0.4], "y": [0.1, 0.2]}', r"expected a JSON list of points"),
    ("one.json", "[[0.3, 0.1]]", r"at least 2 points, got 1"),
    ("nan.json", "[[0.3, 0.1], [NaN, 0.2]]", r"item 1, x: non-finite value nan"),
    ("str.json", '[[0.3, 0.1], ["0.4", 0.2], [0.5, true]]', r"item 2, y: non-numeric value True"),
    ("len.json", "[[0.3, 0.1], [0.4, 0.2, 0.5, 0.6]]", r"item 1: expected \[x, y\] or \[x, y, z\], got 4"),
    ("mixed.json", "[[0.3, 0.1], [0.4, 0.2, 0.5]]", r"item 1: has 3 coordinates but item 0 has 2"),
    ("key.json", '[{"x": 0.3, "y": 0.1}, {"x": 0.4}]', r"item 1: missing key\(s\) y"),
    ("scalar.json", "[0.3, 0.4]", r"item 0: expected \[x, y\]"),
    ("same.json", "[[0.3, 0.1, 0.5], [0.3, 0.1, 0.5]]", r"all 2 points are identical"),
]


@pytest.mark.parametrize("name,text,match", BAD_FILES, ids=[b[0] for b in BAD_FILES])
def test_load_freehand_bad_input(tmp_path, name, text, match):
    """Each kind of bad file raises ValueError naming the file and what (and where) is wrong."""
    f = tmp_path / name
    f.write_text(text)
    with pytest.raises(ValueError, match=match) as e:
        traj.load_freehand(f)
    assert str(f) in str(e.value)


def test_json_sniffed_without_suffix(tmp_path):
    """A .txt file holding a JSON list is read as JSON."""
    f = tmp_path / "p.txt"
    f.write_text("[[0.3, 0.1], [0.4, 0.2]]")
    np.testing.assert_allclose(traj.read_points(f), [[0.3, 0.1, 0.5], [0.4, 0.2, 0.5]], atol=1e-15)


def test_bundled_example_matches_recipe():
    """experiments/freehand_example.csv is figure_eight_example() (1e-6 m), header x,y,z."""
    assert EXAMPLE.read_text().splitlines()[0] == "x,y,z"
    np.testing.assert_allclose(traj.read_points(EXAMPLE), figure_eight_example(), atol=1e-6)


def test_bundled_example_in_drawing_box():
    """The bundled example has ~150 points in x 0.25..0.55, y -0.2..0.2 at z 0.5, and loads as a path."""
    p = traj.read_points(EXAMPLE)
    assert 140 <= len(p) <= 160
    assert p[:, 0].min() >= 0.25 and p[:, 0].max() <= 0.55
    assert p[:, 1].min() >= -0.2 and p[:, 1].max() <= 0.2
    np.testing.assert_array_equal(p[:, 2], 0.5)
    tr = traj.load_freehand(EXAMPLE)
    assert not traj.outside_workspace(tr.x).any()
    assert tr.length > 0.8  # a figure-eight of about 0.25 m x 0.35 m


# ---------------------------------------------------------------------------
# Dispatch


def test_from_spec_dispatches(tmp_path):
    """from_spec builds the same path as the named generator, dropping None arguments."""
    np.testing.assert_array_equal(traj.from_spec("square", side=0.1, yaw=None).x, traj.square(side=0.1).x)
    np.testing.assert_array_equal(traj.from_spec("circle", radius=0.05).x, traj.circle(radius=0.05).x)
    np.testing.assert_array_equal(traj.from_spec("random", seed=4).x, traj.random_path(4).x)
    np.testing.assert_array_equal(traj.from_spec("freehand", path=EXAMPLE).x, traj.load_freehand(EXAMPLE).x)
    assert set(traj.KINDS) == {"square", "circle", "random", "freehand"}


def test_from_spec_errors():
    """Unknown kinds and arguments a kind does not take raise ValueError that says so."""
    with pytest.raises(ValueError, match="unknown trajectory kind 'spiral'"):
        traj.from_spec("spiral")
    with pytest.raises(ValueError, match="'circle'.*side"):
        traj.from_spec("circle", side=0.1)
    with pytest.raises(ValueError, match="'random'.*seed"):
        traj.from_spec("random")


if __name__ == "__main__":
    if sys.argv[1:] == ["--write-example"]:
        print(traj.save_points(EXAMPLE, figure_eight_example()))
    else:
        sys.exit(f"usage: {sys.argv[0]} --write-example")
