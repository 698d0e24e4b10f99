"""The render worker: run as a script (``python render_worker.py MODE XML ...``) by bcjax.eval.render.

It imports mujoco, numpy and PIL only (not bcjax or jax), so that MUJOCO_GL,
set in its environment, takes effect before mujoco loads a GL backend.

    probe XML           render one small frame (does this backend work here?)
    gif XML SRC DST     render SRC's frames (an .npz of t, q, target, x_ref, fps, width, height) into DST

Each frame shows the arm, the reference path (red), the hand's trace so far
(blue) and the current target (green) as geoms added to MuJoCo's scene, and
the time and the current error |hand - target| [mm] as text drawn on the image.
The overlay's pieces (``add_overlay``, ``annotate``) work without OpenGL, so
they can be checked on a bare scene and a synthetic image.
"""

import itertools
import sys

import mujoco
import numpy as np
from PIL import Image, ImageDraw, ImageFont

#: Overlay colours (RGBA in [0, 1]); drawn emissive, so they keep their colour whatever the lighting.
REF_RGBA = (0.85, 0.1, 0.1, 1.0)
TRACE_RGBA = (0.1, 0.35, 0.9, 1.0)
TARGET_RGBA = (0.1, 0.75, 0.2, 1.0)
#: Line width of the reference and the trace [pixels], the target sphere's radius [m].
LINE_PX = 3.0
TARGET_RADIUS = 0.008
#: The most segments drawn per polyline (longer ones are subsampled, the last point kept).
MAX_SEGMENTS = 300


def _subsample(points: np.ndarray, limit: int = MAX_SEGMENTS) -> np.ndarray:
    points = np.asarray(points, np.float64).reshape(-1, 3)
    if len(points) <= limit + 1:
        return points
    idx = np.unique(np.r_[np.linspace(0, len(points) - 1, limit + 1).round().astype(int), len(points) - 1])
    return points[idx]


def _new_geom(scn: mujoco.MjvScene, kind, size, pos, rgba):
    """The next free geom of ``scn`` initialised as ``kind`` (emissive), or None where the scene is full."""
    if scn.ngeom >= scn.maxgeom:
        return None
    g = scn.geoms[scn.ngeom]
    mujoco.mjv_initGeom(
        g,
        kind,
        np.asarray(size, np.float64),
        np.asarray(pos, np.float64),
        np.eye(3).ravel(),
        np.asarray(rgba, np.float32),
    )
    g.emission, g.specular = 1.0, 0.0
    scn.ngeom += 1
    return g


def add_polyline(scn: mujoco.MjvScene, points: np.ndarray, rgba, width: float = LINE_PX) -> int:
    """Add the segments joining ``points`` (N, 3) [m] as line geoms of ``width`` pixels; returns how many."""
    pts = _subsample(points)
    n = 0
    for a, b in itertools.pairwise(pts):
        if not np.any(a != b):
            continue
        g = _new_geom(scn, mujoco.mjtGeom.mjGEOM_LINE, np.zeros(3), a, rgba)
        if g is None:
            break
        mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_LINE, width, a, b)
        n += 1
    return n


def add_overlay(scn: mujoco.MjvScene, x_ref: np.ndarray, trace: np.ndarray, target: np.ndarray | None) -> None:
    """Add to ``scn`` the reference path x_ref (N, 3), the hand's trace so far (M, 3) and the current target (3,) [m]."""
    add_polyline(scn, x_ref, REF_RGBA)
    add_polyline(scn, trace, TRACE_RGBA)
    if target is not None:
        _new_geom(scn, mujoco.mjtGeom.mjGEOM_SPHERE, (TARGET_RADIUS, 0, 0), target, TARGET_RGBA)


def error_text(t: float, err_mm: float) -> str:
    """'t 1.25 s   error 3.21 mm': three significant digits, so that a few micrometres still show."""
    e = f"{err_mm:.0f}" if err_mm >= 100 else f"{err_mm:.3g}"
    return f"t {t:5.2f} s   error {e} mm"


def _font(height: int):
    try:
        return ImageFont.load_default(size=max(10, height // 24))
    except TypeError:  # an old Pillow: the fixed bitmap font
        return ImageFont.load_default()


def annotate(image: np.ndarray, lines: list[str]) -> Image.Image:
    """The frame ``image`` (H, W, 3) uint8 with ``lines`` of white text on a dark box in its top-left corner."""
    im = Image.fromarray(np.asarray(image, np.uint8))
    draw = ImageDraw.Draw(im)
    font = _font(im.height)
    pad = max(2, im.height // 80)
    boxes = [draw.textbbox((0, 0), s, font=font) for s in lines]
    line_h = max(b[3] - b[1] for b in boxes) + pad
    width = max(b[2] - b[0] for b in boxes)
    draw.rectangle((0, 0, width + 2 * pad, pad + line_h * len(lines)), fill=(20, 20, 20))
    for k, s in enumerate(lines):
        draw.text((pad, pad + k * line_h - boxes[k][1]), s, fill=(255, 255, 255), font=font)
    return im


def main(argv: list[str]) -> None:
    """Subprocess entry: 'probe XML' renders one small frame; 'gif XML SRC DST' renders SRC's frames into DST."""
    m = mujoco.MjModel.from_xml_path(argv[1])
    d = mujoco.MjData(m)
    if argv[0] == "probe":
        with mujoco.Renderer(m, 32, 32) as r:
            mujoco.mj_forward(m, d)
            r.update_scene(d)
            r.render()
        return
    src, dst = argv[2], argv[3]
    with np.load(src) as f:
        t, q, target, x_ref, fps = f["t"], f["q"], f["target"], f["x_ref"], float(f["fps"])
        w, h = int(f["width"]), int(f["height"])
    cam = mujoco.MjvCamera()
    cam.lookat[:] = x_ref.mean(0) * np.array([0.6, 1.0, 0.8])
    cam.distance, cam.azimuth, cam.elevation = 1.6, 135.0, -25.0
    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "ee")
    trace = []  # where the hand has been
    images = []
    legend = ["red: path  blue: hand  green: target"] if w >= 300 else []  # no room on a thumbnail
    with mujoco.Renderer(m, h, w) as r:
        for ti, qi, xi in zip(t, q, target):
            d.qpos[: len(qi)] = qi
            mujoco.mj_forward(m, d)
            hand = d.site_xpos[site].copy()
            trace.append(hand)
            r.update_scene(d, camera=cam)
            add_overlay(r.scene, x_ref, np.array(trace), xi)
            err_mm = float(np.linalg.norm(hand - xi) * 1e3)
            images.append(annotate(r.render(), [error_text(float(ti), err_mm), *legend]))
    images[0].save(dst, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)


if __name__ == "__main__":
    main(sys.argv[1:])
