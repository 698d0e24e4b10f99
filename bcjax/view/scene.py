"""The view's scene: node names, colours, the camera, and the robot's geoms added to a viser scene."""

from __future__ import annotations

import numpy as np

from bcjax._util.errors import InvalidArgumentError
from bcjax.eval.traj import arc_length
from bcjax.view.geoms import PLANE_DEFAULT_HALF, PLANE_THICKNESS, GeomSpec, capsule_mesh, polyline_segments

#: Trace colours (0..255): the reference path, the predicted hand (open loop), the simulated hand (closed loop),
#: as in bcjax.eval's plots (black, tab:blue, tab:red); the workspace box and the drawn points.
COLORS = {
    "reference": (20, 20, 20),
    "predicted": (31, 119, 180),
    "simulated": (214, 39, 40),
    "workspace": (255, 150, 0),
    "drawing": (44, 160, 44),
}
#: Line thickness of the traces [px].
LINE_PX = 3.0
#: Timeline playback rate [frames/s of wall time]; frames are skipped to keep real time.
PLAY_FPS = 30.0
#: Where the camera starts, and what it looks at [m].
CAMERA_POSITION = (1.0, -0.85, 0.85)
CAMERA_LOOK_AT = (0.28, 0.12, 0.38)
#: Scene node names (tests look these up).
ROBOT_ROOT = "/panda"
WORKSPACE_NODE = "/workspace"
PATH_NODES = {k: f"/paths/{k}" for k in ("reference", "predicted", "simulated")}
TARGET_NODE = "/paths/target"
DRAW_POINTS_NODE = "/drawing/points"
DRAW_LINE_NODE = "/drawing/line"
DRAW_PLANE_NODE = "/drawing/plane"


#: Drawn paths (a few clicked corners) are resampled about this far apart [m], within DRAWN_POINTS.
DRAWN_SPACING = 0.002
DRAWN_POINTS = (64, 1500)


def drawn_points(x: np.ndarray) -> int:
    """How many samples a drawn polyline (N, 3) [m] is evaluated at: DRAWN_SPACING apart, clipped to DRAWN_POINTS."""
    n = int(round(float(arc_length(x)[-1]) / DRAWN_SPACING)) + 1
    return int(np.clip(n, *DRAWN_POINTS))


def _wxyz(quat) -> tuple[float, float, float, float]:
    return tuple(float(v) for v in quat)


def add_geom(scene, name: str, g: GeomSpec):
    """Add one MuJoCo geom as a viser node at its pose in the parent (body) frame."""
    common = dict(position=tuple(g.pos), wxyz=_wxyz(g.quat))
    color = g.rgb255
    opacity = None if g.rgba[3] >= 1 else float(g.rgba[3])
    s = g.size
    if g.kind == "box":
        return scene.add_box(name, color=color, dimensions=tuple(2 * s), opacity=opacity, **common)
    if g.kind == "sphere":
        return scene.add_icosphere(name, radius=float(s[0]), color=color, opacity=opacity, **common)
    if g.kind == "ellipsoid":
        return scene.add_icosphere(name, radius=1.0, scale=tuple(s), color=color, opacity=opacity, **common)
    if g.kind == "cylinder":
        return scene.add_cylinder(
            name, radius=float(s[0]), height=float(2 * s[1]), color=color, opacity=opacity, **common
        )
    if g.kind == "capsule":
        v, f = capsule_mesh(float(s[0]), float(s[1]))
        return scene.add_mesh_simple(name, v, f, color=color, opacity=opacity, **common)
    if g.kind == "mesh":
        return scene.add_mesh_simple(name, g.vertices, g.faces, color=color, opacity=opacity, **common)
    if g.kind == "plane":  # a thin slab whose top face is the plane
        hx = float(s[0]) if s[0] > 0 else PLANE_DEFAULT_HALF
        hy = float(s[1]) if s[1] > 0 else PLANE_DEFAULT_HALF
        box = scene.add_frame(name, show_axes=False, **common)
        scene.add_box(
            name + "/slab",
            color=color,
            dimensions=(2 * hx, 2 * hy, PLANE_THICKNESS),
            position=(0.0, 0.0, -PLANE_THICKNESS / 2),
            opacity=opacity,
            cast_shadow=False,
        )
        return box
    raise InvalidArgumentError(f"cannot draw geom kind {g.kind!r}")


def _segments_or_empty(x: np.ndarray | None) -> np.ndarray:
    if x is None or len(x) < 2:
        return np.zeros((0, 2, 3))
    return polyline_segments(x)
