"""Drawing a path in the page: clicks on a horizontal plane become points, saved as CSV and evaluated.

``DrawingControls`` holds the view's drawing callbacks; bcjax.view.server.ViewApp inherits them (it
provides the server, the sketch, the status line and ``run_eval``).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from bcjax.view.scene import COLORS, DRAW_LINE_NODE, DRAW_POINTS_NODE, LINE_PX, _segments_or_empty, drawn_points


class DrawingControls:
    """The drawing half of the page's callbacks (mixed into bcjax.view.server.ViewApp)."""

    def set_drawing(self, on: bool) -> None:
        """Turn click-to-draw on the scene on or off."""
        self._draw_plane.visible = on
        if on:
            self.server.scene.on_click()(self._on_scene_click)
        else:
            self.server.scene.remove_click_callback()

    def _on_scene_click(self, event) -> None:
        try:
            got = self.sketch.add_ray(event.ray_origin, event.ray_direction)
        except ValueError as e:
            got = str(e)
        if isinstance(got, str):
            self.set_status(f"error: {got}")
        self._redraw_sketch()

    def _redraw_sketch(self) -> None:
        x = self.sketch.array()
        scene = self.server.scene
        scene.add_point_cloud(
            DRAW_POINTS_NODE,
            x if len(x) else np.zeros((0, 3)),
            COLORS["drawing"],
            point_size=0.012,
            point_shape="circle",
        )
        scene.add_line_segments(
            DRAW_LINE_NODE, _segments_or_empty(x), COLORS["drawing"], thickness=LINE_PX, thickness_units="screen"
        )
        self.gui_draw_info.content = f"{len(x)} points at z = {self.sketch.height:g} m"

    def save_and_run(self, path: str | Path | None = None) -> Path | None:
        """Save the drawn points as CSV (bcjax.eval.traj.save_points) and evaluate them at once as a freehand path."""
        try:
            if path is None:
                path = self.draw_dir / f"drawn-{time.strftime('%Y%m%d-%H%M%S')}-{len(self.saved)}.csv"
            saved = self.sketch.save(path)
        except (ValueError, OSError) as e:
            self.set_status(f"error: {e}")
            return None
        self.saved.append(saved)
        self.gui_file.value = str(saved)
        self.gui_kind.value = "freehand"
        try:
            cfg = self.config_from_gui(
                traj="freehand",
                file=str(saved),
                center=(0.4, 0.0, self.sketch.height),
                points=drawn_points(self.sketch.array()),
            )
        except ValueError as e:
            self.set_status(f"error: {e}")
            return saved
        if self.run_eval(cfg):
            self.set_status(f"saved {saved}; " + self.status)
        return saved
