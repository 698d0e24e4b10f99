"""The render worker: run as a script (``python render_worker.py MODE XML ...``) by bcjax.render.

It imports mujoco, numpy and PIL only (not bcjax or jax), so that MUJOCO_GL,
set in its environment, takes effect before mujoco loads a GL backend.

    probe XML           render one small frame (does this backend work here?)
    gif XML SRC DST     render SRC's frames (an .npz of q, x_ref, fps, width, height) into DST: the arm,
                        the reference path (red) and the hand's trace so far (blue)
"""

import sys

import mujoco
import numpy as np
from PIL import Image


def main(argv: list[str]) -> None:
    """Subprocess entry: 'probe XML' renders one small frame; 'gif XML SRC DST' renders SRC's frames into DST.

    """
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
        q, x_ref, fps = f["q"], f["x_ref"], float(f["fps"])
        w, h = int(f["width"]), int(f["height"])
    cam = mujoco.MjvCamera()
    cam.lookat[:] = x_ref.mean(0) * np.array([0.6, 1.0, 0.8])
    cam.distance, cam.azimuth, cam.elevation = 1.6, 135.0, -25.0
    marks = x_ref[:: max(1, len(x_ref) // 150)]
    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "ee")
    trace = []  # where the hand has been: the hand's trace, drawn over the reference
    images = []
    red, blue = np.array([0.85, 0.1, 0.1, 1.0], np.float32), np.array([0.1, 0.35, 0.9, 1.0], np.float32)

    def dot(scn, p, size, rgba):
        if scn.ngeom < scn.maxgeom:
            mujoco.mjv_initGeom(scn.geoms[scn.ngeom], mujoco.mjtGeom.mjGEOM_SPHERE, np.array([size, 0, 0]),
                                np.asarray(p, np.float64), np.eye(3).ravel(), rgba)
            scn.ngeom += 1

    with mujoco.Renderer(m, h, w) as r:
        for qi in q:
            d.qpos[: len(qi)] = qi
            mujoco.mj_forward(m, d)
            trace.append(d.site_xpos[site].copy())
            r.update_scene(d, camera=cam)
            scn = r.scene
            for p in marks:
                dot(scn, p, 0.004, red)
            for p in trace[:: max(1, len(trace) // 300)]:
                dot(scn, p, 0.003, blue)
            images.append(Image.fromarray(r.render()))
    images[0].save(dst, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)


if __name__ == "__main__":
    main(sys.argv[1:])
