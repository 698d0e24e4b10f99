"""The Freehand Drawer: draw a reference path with the mouse over the XY workspace.

    python -m bcjax.draw --out FILE [--z 0.5] [--xlim 0.2,0.6] [--ylim -0.3,0.3]

opens a matplotlib window over the XY workspace seen from above (x to the
right, y up, in metres, base frame). Press the left button, drag and release to draw a
stroke. Several strokes are joined in drawing order into one path: the
pen-up gap from the end of one stroke to the start of the next becomes a
straight segment (``bcjax.eval.traj.load_freehand`` resamples it like the rest).
Keys: 'c' clears everything, 'u' drops the last stroke, 's' saves; closing
the window saves too. The file is CSV with header x,y,z [m], every point at
height ``--z``, written atomically (a temporary file in the same directory,
then os.replace), so a crash never leaves half a file. Load it with
``bcjax.eval.traj.load_freehand(FILE)`` or ``python -m bcjax.eval --traj
freehand --file FILE``.

The logic is in ``Drawer``, which takes a Figure and Axes and exposes its
event handlers, so tests feed it synthetic events without a display.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import sys
from pathlib import Path

import numpy as np

from bcjax._util import cli, extras
from bcjax._util.errors import InvalidArgumentError
from bcjax.eval.traj import DEFAULT_WORKSPACE, save_points
from bcjax.robot.workspace import Workspace

logger = logging.getLogger(__name__)

HELP = "drag: draw | c: clear | u: undo stroke | s: save | close window: save"


class Drawer:
    """Collects mouse strokes on an Axes and saves them as an x,y,z CSV.

    Attributes:
        fig: The Figure whose canvas delivers the events.
        ax: The Axes drawn on; its data limits are the drawing area [m].
        z: Height given to every point [m].
        out: Where 's' and closing the window save (None: they don't).
        strokes: Finished and current strokes, each a list of (x, y) [m].
        saved_path: The last file saved, or None.
        dirty: True when the strokes changed since the last save.
        status: The last status message shown.
        live: Whether each event redraws the canvas.
    """

    def __init__(
        self,
        fig,
        ax,
        *,
        z: float = 0.5,
        xlim: tuple[float, float] = DEFAULT_WORKSPACE[0],
        ylim: tuple[float, float] = DEFAULT_WORKSPACE[1],
        out=None,
        connect: bool = True,
        live: bool | None = None,
    ):
        """Set up the Axes for drawing.

        Args:
            fig: A matplotlib Figure.
            ax: An Axes of ``fig``.
            z: Height of the drawn points [m].
            xlim: Drawing range in x (lo, hi) [m].
            ylim: Drawing range in y (lo, hi) [m].
            out: File that 's' and closing the window save to.
            connect: Connect the handlers to ``fig.canvas``.
            live: Redraw the canvas after each event; None: only on an
                interactive backend (on Agg, ``draw_idle`` draws the whole
                figure at once, which would make every mouse event slow).
        """
        if not (xlim[0] < xlim[1] and ylim[0] < ylim[1]):
            raise InvalidArgumentError(f"limits must be (lo, hi) with lo < hi, got xlim {xlim} and ylim {ylim}")
        self.fig, self.ax = fig, ax
        self.z = float(z)
        self.xlim = (float(xlim[0]), float(xlim[1]))
        self.ylim = (float(ylim[0]), float(ylim[1]))
        self.out = None if out is None else Path(out)
        self.live = _interactive_backend() if live is None else bool(live)
        self.strokes: list[list[tuple[float, float]]] = []
        self.saved_path: Path | None = None
        self.dirty = False
        self.status = ""
        self._drawing = False
        self._lines = []
        self._cids: list[int] = []

        ax.set_xlim(*self.xlim)
        ax.set_ylim(*self.ylim)
        ax.set_aspect("equal", adjustable="box")
        ax.set_autoscale_on(False)
        ax.grid(True, alpha=0.3)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_title(f"Freehand Drawer, z = {self.z:g} m\n{HELP}", fontsize=9)
        self._status_text = fig.text(0.01, 0.01, "", fontsize=8)
        if connect:
            self.connect()

    # -- wiring -------------------------------------------------------------

    def connect(self) -> None:
        """Connect the handlers to the figure's canvas."""
        canvas = self.fig.canvas
        self._cids = [
            canvas.mpl_connect("button_press_event", self.on_press),
            canvas.mpl_connect("motion_notify_event", self.on_motion),
            canvas.mpl_connect("button_release_event", self.on_release),
            canvas.mpl_connect("key_press_event", self.on_key),
            canvas.mpl_connect("close_event", self.on_close),
        ]

    def disconnect(self) -> None:
        """Disconnect the handlers."""
        for cid in self._cids:
            self.fig.canvas.mpl_disconnect(cid)
        self._cids = []

    # -- state --------------------------------------------------------------

    @property
    def points(self) -> np.ndarray:
        """All strokes joined in drawing order, shape (N, 3) [m]."""
        xy = [p for stroke in self.strokes for p in stroke]
        out = np.full((len(xy), 3), self.z)
        if xy:
            out[:, :2] = xy
        return out

    def clear(self) -> None:
        """Drop every stroke."""
        self.strokes = []
        self._drawing = False
        for line in self._lines:
            line.remove()
        self._lines = []
        self.dirty = True
        self._set_status("cleared")

    def undo(self) -> None:
        """Drop the last stroke."""
        if self.strokes:
            self.strokes.pop()
            self._lines.pop().remove()
            self._drawing = False
            self.dirty = True
        self._set_status(f"{len(self.strokes)} stroke(s), {len(self.points)} points")

    def save(self, path) -> Path:
        """Write the drawn points as CSV (header x,y,z) atomically.

        Args:
            path: Output file; its directory is created if missing.

        Returns:
            The path written.

        Raises:
            ValueError: If fewer than 2 points, or only identical ones, were
                drawn; the file is then left as it was.
        """
        pts = self.points
        if len(pts) < 2:
            raise InvalidArgumentError(
                f"nothing to save to {path}: drew {len(pts)} point(s), need at least 2 (press and drag)"
            )
        if np.all(pts == pts[0]):
            raise InvalidArgumentError(
                f"nothing to save to {path}: all {len(pts)} points are at the same place; drag to draw"
            )
        path = save_points(path, pts)
        self.saved_path = path
        self.dirty = False
        self._set_status(f"saved {len(pts)} points to {path}")
        return path

    # -- event handlers -----------------------------------------------------

    def _xy(self, event):
        """Clipped data coordinates of a mouse event over our Axes, else None."""
        if event.inaxes is not self.ax or event.xdata is None or event.ydata is None:
            return None
        x = min(max(float(event.xdata), self.xlim[0]), self.xlim[1])
        y = min(max(float(event.ydata), self.ylim[0]), self.ylim[1])
        return x, y

    def _navigating(self) -> bool:
        """True while the toolbar's pan or zoom mode owns the mouse."""
        toolbar = getattr(self.fig.canvas, "toolbar", None)
        return bool(toolbar is not None and getattr(toolbar, "mode", ""))

    def on_press(self, event) -> None:
        """Left button down over the Axes: start a stroke."""
        if event.button != 1 or self._navigating():
            return
        xy = self._xy(event)
        if xy is None:
            return
        self.strokes.append([xy])
        (line,) = self.ax.plot([xy[0]], [xy[1]], "-", color="C0", lw=2)
        self._lines.append(line)
        self._drawing = True
        self.dirty = True
        self._redraw()

    def on_motion(self, event) -> None:
        """Mouse moved: extend the current stroke (ignored outside the Axes)."""
        if not self._drawing:
            return
        xy = self._xy(event)
        if xy is None or xy == self.strokes[-1][-1]:
            return
        self.strokes[-1].append(xy)
        stroke = np.asarray(self.strokes[-1])
        self._lines[-1].set_data(stroke[:, 0], stroke[:, 1])
        self._redraw()

    def on_release(self, event) -> None:
        """Left button up: finish the stroke (with this last point if over the Axes)."""
        if not self._drawing or event.button != 1:
            return
        self.on_motion(event)
        self._drawing = False
        self._set_status(f"{len(self.strokes)} stroke(s), {len(self.points)} points")

    def on_key(self, event) -> None:
        """'c' clear, 'u' undo the last stroke, 's' save to ``out``."""
        if event.key == "c":
            self.clear()
        elif event.key == "u":
            self.undo()
        elif event.key == "s":
            self._save_out()

    def on_close(self, event) -> None:
        """Window closed: save to ``out`` if there is something new."""
        if self.dirty:
            self._save_out()

    def _save_out(self) -> None:
        if self.out is None:
            self._set_status("no output file set (--out)")
            return
        try:
            self.save(self.out)
        except ValueError as e:
            self._set_status(str(e))
            logger.warning("%s", e)

    def _set_status(self, msg: str) -> None:
        self.status = msg
        self._status_text.set_text(msg)
        self._redraw()

    def _redraw(self) -> None:
        if self.live:
            self.fig.canvas.draw_idle()


# ---------------------------------------------------------------------------
# Command line


@dataclasses.dataclass(frozen=True)
class DrawConfig:
    """The Freehand Drawer: draw a path with the mouse and save it as x,y,z CSV.

    Attributes:
        out: CSV file to write (header x,y,z) [m].
        z: Height of the drawn path [m].
        xlim: x range LO,HI of the drawing area [m].
        ylim: y range LO,HI of the drawing area [m].
    """

    out: str
    z: float = 0.5
    xlim: tuple[float, float] = DEFAULT_WORKSPACE[0]
    ylim: tuple[float, float] = DEFAULT_WORKSPACE[1]

    def __post_init__(self):
        Workspace(self.xlim, self.ylim)  # raises for LO >= HI or non-finite bounds
        if not math.isfinite(self.z):
            raise InvalidArgumentError(f"z must be finite, got {self.z!r}")


def parse_args(argv=None) -> DrawConfig:
    """Parse the command line (see the module docstring)."""
    return cli.parse(
        DrawConfig, argv, prog="python -m bcjax.draw", description="The Freehand Drawer. " + HELP, compile_cache=False
    )  # it never compiles


def _interactive_backend() -> bool:
    import matplotlib
    from matplotlib.backends import BackendFilter, backend_registry

    return matplotlib.get_backend().lower() not in backend_registry.list_builtin(BackendFilter.NON_INTERACTIVE)


def main(argv=None) -> int:
    """Run the drawer window; returns the exit status (0 once the drawing is saved)."""
    args = parse_args(argv)
    try:
        plt = extras.require("matplotlib.pyplot", "the Freehand Drawer (python -m bcjax.draw)")
    except extras.MissingExtraError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1

    if not _interactive_backend():
        print(
            f"bcjax.draw: matplotlib backend {plt.get_backend()!r} cannot open a window; "
            "run with a display (e.g. MPLBACKEND=TkAgg or QtAgg)",
            file=sys.stderr,
        )
        return 2
    # Our keys shadow matplotlib's defaults ('s' save-figure dialog, 'c' back).
    for name, keys in (("keymap.save", {"s"}), ("keymap.back", {"c"})):
        plt.rcParams[name] = [k for k in plt.rcParams[name] if k not in keys]
    fig, ax = plt.subplots(figsize=(7, 8))
    drawer = Drawer(fig, ax, z=args.z, xlim=args.xlim, ylim=args.ylim, out=args.out)
    plt.show()
    if drawer.dirty:  # some backends skip close_event at shutdown
        drawer._save_out()
    if drawer.saved_path is None or drawer.dirty:
        print(f"bcjax.draw: {args.out} not written: {drawer.status or 'nothing drawn'}", file=sys.stderr)
        return 1
    print(f"saved {len(drawer.points)} points to {drawer.saved_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
