"""The browser view: watch the Panda follow a path, scrub it, and draw a freehand path in the page.

    python -m bcjax.view [--checkpoint runs/default] [--port 8080] [--host 127.0.0.1]
                         [--eval DIR] [--draw-dir DIR]

serves a viser page (three.js in any browser; loopback only unless --host
says otherwise). Modules:

- ``geoms``: the MJCF's geoms and the body poses that place them (numpy, no viser).
- ``sketch``: clicks on the scene -> points on a plane -> the CSV of bcjax.draw.
- ``replay``: a run to play (computed, or read from an eval directory) and its figures.
- ``server``: the page (scene, GUI, callbacks) on a viser server.
"""

from bcjax._util.lazy import attach as _attach

#: Public name -> the module that defines it (imported on first use: ``--help`` starts no JAX).
_LAZY = {
    "GeomSpec": "bcjax.view.geoms",
    "body_poses": "bcjax.view.geoms",
    "robot_geoms": "bcjax.view.geoms",
    "Replay": "bcjax.view.replay",
    "load_eval": "bcjax.view.replay",
    "metrics_markdown": "bcjax.view.replay",
    "Sketch": "bcjax.view.sketch",
    "ray_plane": "bcjax.view.sketch",
}
__getattr__, __dir__ = _attach(__name__, _LAZY)

__all__ = ["GeomSpec", "Replay", "Sketch", "body_poses", "load_eval", "metrics_markdown", "ray_plane", "robot_geoms"]
