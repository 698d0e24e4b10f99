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

from bcjax.view.geoms import GeomSpec, body_poses, robot_geoms
from bcjax.view.replay import Replay, load_eval, metrics_markdown
from bcjax.view.sketch import Sketch, ray_plane

__all__ = ["GeomSpec", "Replay", "Sketch", "body_poses", "load_eval", "metrics_markdown", "ray_plane", "robot_geoms"]
