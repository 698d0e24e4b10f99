"""The viser page: the Panda, the workspace box, the paths, a timeline, the figures and a drawing plane.

``ViewApp`` builds the scene and the GUI on a ``viser.ViserServer`` and
answers the page's events; ``start`` opens the server (loopback unless told
otherwise, and never a port other than the one asked for). Evaluations in
the page call ``bcjax.eval.evaluate``; errors (a path out of reach, a bad
file, a missing checkpoint) go to the page's status line, never up the
stack.
"""

from __future__ import annotations

import math
import threading
import time
import traceback
from pathlib import Path

import numpy as np
import viser

import bcjax.eval as beval
from bcjax.eval.plots import format_mm
from bcjax.eval.traj import KINDS
from bcjax.model.checkpoint import CheckpointError, Policy, load_policy
from bcjax.robot.chain import Q_READY, Robot, default_robot
from bcjax.robot.workspace import Workspace
from bcjax.view.config import (
    PortInUseError,
    ViewConfig,  # noqa: F401  (its home needs no JAX or viser: --help; re-exported)
    check_port,
)
from bcjax.view.drawing import DrawingControls
from bcjax.view.geoms import body_poses, box_edges, robot_geoms
from bcjax.view.replay import ARMS, Replay, from_arrays, load_eval, metrics_markdown
from bcjax.view.scene import (
    CAMERA_LOOK_AT,
    CAMERA_POSITION,
    COLORS,
    DRAW_PLANE_NODE,
    LINE_PX,
    PATH_NODES,
    PLAY_FPS,
    ROBOT_ROOT,
    TARGET_NODE,
    WORKSPACE_NODE,
    _segments_or_empty,
    _wxyz,
    add_geom,
)
from bcjax.view.sketch import Sketch


class ViewApp(DrawingControls):
    """The page of one server: scene, GUI and their callbacks.

    Attributes:
        server: The viser server.
        robot: The Panda.
        checkpoint: The checkpoint directory runs in the page evaluate.
        policy: The loaded policy, or None (then ``policy_error`` says why).
        replay: The run shown, or None.
        sketch: The points drawn so far.
        draw_dir: Where drawn paths are saved.
        body_nodes: Body name -> its frame handle in the scene.
        geom_nodes: Scene name -> geom handle, one per drawn MuJoCo geom.
        saved: Drawn files saved so far, in order.
        status: The last status message (errors start with "error:").
    """

    def __init__(
        self,
        server: viser.ViserServer,
        robot: Robot | None = None,
        checkpoint: str = "runs/default",
        eval_dir: str | None = None,
        draw_dir: str | None = None,
        run_default: bool = True,
    ):
        """Build the page.

        Args:
            server: A started viser server.
            robot: The Panda; the default model if None.
            checkpoint: Checkpoint directory to evaluate in the page.
            eval_dir: Replay this finished eval directory instead of computing one.
            draw_dir: Where drawn paths go (default ``<checkpoint>/drawn``).
            run_default: Without ``eval_dir``, evaluate the default square at start
                (in a background thread) when the checkpoint loads.
        """
        self.server = server
        self.robot = robot if robot is not None else default_robot()
        self.checkpoint = str(checkpoint)
        self.draw_dir = Path(draw_dir) if draw_dir else Path(self.checkpoint) / "drawn"
        self.policy: Policy | None = None
        self.policy_error: str | None = None
        self.replay: Replay | None = None
        self.saved: list[Path] = []
        self.status = ""
        self.body_nodes: dict[str, viser.FrameHandle] = {}
        self.geom_nodes: dict[str, object] = {}
        self._poses: tuple[np.ndarray, np.ndarray] | None = None
        self._run_lock = threading.Lock()
        self._stop = threading.Event()
        self._playing = False
        self._startup: threading.Thread | None = None

        self.workspace, self.workspace_source = Workspace(), "default"
        try:
            self.policy = load_policy(self.checkpoint)
            self.workspace, self.workspace_source = beval.workspace_of(self.policy)
        except CheckpointError as e:
            self.policy_error = str(e)
        self.sketch = Sketch(height=0.5, xlim=self.workspace.x, ylim=self.workspace.y)

        server.scene.set_up_direction("+z")
        server.initial_camera.position = CAMERA_POSITION
        server.initial_camera.look_at = CAMERA_LOOK_AT
        self._build_gui()
        self._build_robot()
        self._build_static()
        self.show_pose(Q_READY)

        if eval_dir is not None:
            try:
                self.show_replay(load_eval(eval_dir))
                self.set_status(f"replaying {eval_dir} (no recomputation)")
            except (FileNotFoundError, ValueError) as e:
                self.set_status(f"error: {e}")
        elif self.policy_error:
            self.set_status(f"error: {self.policy_error}; drawing works, runs need a checkpoint")
        elif run_default:
            self._startup = threading.Thread(target=self.run_eval, args=(self.config_from_gui(),), daemon=True)
            self._startup.start()
        self._player = threading.Thread(target=self._play_loop, daemon=True)
        self._player.start()

    # -- scene -------------------------------------------------------------

    def _build_robot(self) -> None:
        scene, m = self.server.scene, self.robot.mj_model
        scene.add_frame(ROBOT_ROOT, show_axes=False)
        self._specs = robot_geoms(m)
        self._body_ids = sorted({g.body_id for g in self._specs})
        for b in self._body_ids:
            name = m.body(b).name or ("world" if b == 0 else f"body{b}")
            self.body_nodes[name] = scene.add_frame(f"{ROBOT_ROOT}/{name}", show_axes=False)
        for g in self._specs:
            node = f"{ROBOT_ROOT}/{g.body}/{g.name}"
            self.geom_nodes[node] = add_geom(scene, node, g)

    def _build_static(self) -> None:
        scene = self.server.scene
        scene.add_grid(
            "/grid",
            width=2.0,
            height=2.0,
            cell_size=0.1,
            section_size=0.5,
            position=(0, 0, 0.0005),
            cell_color=(150, 155, 165),
            section_color=(110, 115, 125),
        )
        # No HDRI environment map: in software WebGL (a browser without a GPU) its prefiltering blocks
        # the page for many seconds; a hemisphere light gives the shading instead.
        scene.configure_environment_map(None)
        scene.add_light_hemisphere("/sky", sky_color=(255, 255, 255), ground_color=(90, 95, 110), intensity=1.2)
        self._draw_workspace()
        self._path_nodes = {}
        self._target = scene.add_icosphere(TARGET_NODE, radius=0.008, color=COLORS["reference"], visible=False)
        self._draw_plane = scene.add_grid(
            DRAW_PLANE_NODE,
            width=self.workspace.x[1] - self.workspace.x[0],
            height=self.workspace.y[1] - self.workspace.y[0],
            cell_size=0.05,
            section_size=0.1,
            plane_color=COLORS["drawing"],
            plane_opacity=0.12,
            cell_color=COLORS["drawing"],
            section_color=COLORS["drawing"],
            position=self._plane_centre(),
            visible=False,
        )
        self._redraw_sketch()

    def _plane_centre(self) -> tuple[float, float, float]:
        ws = self.workspace
        return ((ws.x[0] + ws.x[1]) / 2, (ws.y[0] + ws.y[1]) / 2, self.sketch.height)

    def _draw_workspace(self) -> None:
        self.workspace_node = self.server.scene.add_line_segments(
            WORKSPACE_NODE,
            box_edges(self.workspace.lo, self.workspace.hi),
            COLORS["workspace"],
            thickness=2.0,
            thickness_units="screen",
        )

    def _draw_paths(self, r: Replay) -> None:
        scene = self.server.scene
        for key, x in (("reference", r.x_ref), ("predicted", r.x_pred), ("simulated", r.x_sim)):
            self._path_nodes[key] = scene.add_line_segments(
                PATH_NODES[key],
                _segments_or_empty(x),
                COLORS[key],
                thickness=LINE_PX,
                thickness_units="screen",
                visible=x is not None,
            )

    def show_pose(self, q: np.ndarray) -> None:
        """Pose the arm at q (7,) [rad] (CPU MuJoCo mj_kinematics)."""
        xpos, xquat = body_poses(self.robot.mj_model, q)
        self._set_bodies(xpos, xquat)

    def _set_bodies(self, xpos: np.ndarray, xquat: np.ndarray) -> None:
        with self.server.atomic():
            for b, node in zip(self._body_ids, self.body_nodes.values()):
                node.position = tuple(float(v) for v in xpos[b])
                node.wxyz = _wxyz(xquat[b])

    def show_frame(self, k: int) -> None:
        """Pose the arm and the target marker at frame k of the replay."""
        r = self.replay
        if r is None or self._poses is None:
            return
        k = int(np.clip(k, 0, r.n_frames - 1))
        xpos, xquat = self._poses
        self._set_bodies(xpos[k], xquat[k])
        self._target.position = tuple(float(v) for v in r.x_ref[k])
        self._target.visible = True
        self.gui_time.content = f"t = {r.t[k]:.2f} s of {r.t[-1]:.2f} s (frame {k + 1} of {r.n_frames})"

    def show_replay(self, r: Replay) -> None:
        """Show a run: its paths, its figures, the arm on its first frame."""
        self.replay = r
        self._draw_paths(r)
        ws = r.metrics.get("workspace")
        if isinstance(ws, dict) and all(k in ws for k in "xyz") and self.policy is None:
            try:
                self.workspace = Workspace(*(tuple(float(v) for v in ws[k]) for k in "xyz"))
                self._draw_workspace()
            except (TypeError, ValueError, IndexError):
                pass
        self.gui_metrics.content = f"source: `{r.source}`\n\n" + metrics_markdown(r.metrics)
        arms = [a for a in ARMS if a in r.q]
        self.gui_arm.options = arms
        self.gui_arm.value = r.default_arm
        self._set_arm(r.default_arm)
        self.gui_frame.max = max(r.n_frames - 1, 1)
        self.gui_frame.value = 0
        self.show_frame(0)

    def _set_arm(self, arm: str) -> None:
        r = self.replay
        if r is None or arm not in r.q:
            return
        self._poses = body_poses(self.robot.mj_model, r.q[arm])

    # -- GUI ---------------------------------------------------------------

    def _build_gui(self) -> None:
        gui = self.server.gui
        gui.configure_theme(control_width="large", show_share_button=False)
        gui.set_panel_label("bcjax view")
        self.gui_status = gui.add_markdown("")
        gui.add_html(
            "<div style='font-size:0.85em;padding:0 0.5em'>"
            + " ".join(
                f"<span style='color:rgb{COLORS[k]};font-weight:bold'>&#9632; {k}</span>"
                for k in ("reference", "predicted", "simulated", "workspace")
            )
            + "</div>"
        )

        with gui.add_folder("Timeline"):
            self.gui_time = gui.add_markdown("no run yet")
            self.gui_frame = gui.add_slider("frame", min=0, max=1, step=1, initial_value=0)
            self.gui_play = gui.add_button("Play")
            self.gui_arm = gui.add_dropdown("arm follows", options=list(ARMS), initial_value="predicted")

        tabs = gui.add_tab_group()
        with tabs.add_tab("Path"):
            self.gui_kind = gui.add_dropdown("path", options=list(KINDS), initial_value="square")
            self.gui_size = gui.add_number("size [m]", initial_value=0.15, min=0.01, max=1.0, step=0.01)
            self.gui_radius = gui.add_number("radius [m]", initial_value=0.1, min=0.005, max=0.6, step=0.005)
            self.gui_yaw = gui.add_number("yaw [deg]", initial_value=0.0, min=-180.0, max=180.0, step=1.0)
            self.gui_center = gui.add_vector3("centre [m]", initial_value=(0.4, 0.0, 0.5), step=0.01)
            self.gui_speed = gui.add_number("speed [m/s]", initial_value=0.1, min=0.01, max=1.0, step=0.01)
            self.gui_points = gui.add_number(
                "points (0: default)",
                initial_value=0,
                min=0,
                max=20000,
                step=1,
                hint="square: per side (100); circle 400, random 500; "
                "freehand: resample to this many (0: as the file holds)",
            )
            self.gui_seed = gui.add_number("seed", initial_value=0, min=0, max=2**31 - 1, step=1)
            self.gui_file = gui.add_text("freehand file", initial_value="")
            self.gui_upload = gui.add_upload_button("upload freehand CSV/JSON")
            self.gui_closed = gui.add_checkbox("closed loop (MJX)", initial_value=False)
            self.gui_sigma = gui.add_number("sigma [rad/s/sqrt(s)]", initial_value=0.0, min=0.0, max=10.0, step=0.1)
            self.gui_run = gui.add_button("Run")
        with tabs.add_tab("Draw"):
            gui.add_markdown(
                "Tick *draw by clicking*, then click on the green plane, point after point; "
                "*Save & run* writes the CSV (as `python -m bcjax.draw` does) and evaluates it."
            )
            self.gui_draw = gui.add_checkbox("draw by clicking", initial_value=False)
            self.gui_height = gui.add_number(
                "plane height z [m]", initial_value=self.sketch.height, min=0.0, max=1.2, step=0.01
            )
            self.gui_draw_info = gui.add_markdown("0 points")
            self.gui_undo = gui.add_button("Undo point")
            self.gui_clear = gui.add_button("Clear")
            self.gui_save = gui.add_button("Save & run")
        with tabs.add_tab("Figures"):
            self.gui_metrics = gui.add_markdown("no run yet")

        self.gui_frame.on_update(lambda _: self.show_frame(int(self.gui_frame.value)))
        self.gui_play.on_click(lambda _: self.toggle_play())
        self.gui_arm.on_update(lambda _: self._on_arm())
        self.gui_run.on_click(lambda _: self.run_eval(self.config_from_gui()))
        self.gui_upload.on_upload(lambda _: self._on_upload())
        self.gui_draw.on_update(lambda _: self.set_drawing(bool(self.gui_draw.value)))
        self.gui_height.on_update(lambda _: self._on_height())
        self.gui_undo.on_click(lambda _: (self.sketch.undo(), self._redraw_sketch()))
        self.gui_clear.on_click(lambda _: (self.sketch.clear(), self._redraw_sketch()))
        self.gui_save.on_click(lambda _: self.save_and_run())

    def set_status(self, text: str) -> None:
        """Show a status line in the page (errors in bold red)."""
        self.status = text
        if text.startswith("error:"):
            self.gui_status.content = f"<span style='color:#c00'>**error:**</span> {text[len('error:') :].strip()}"
        else:
            self.gui_status.content = text

    def _on_arm(self) -> None:
        self._set_arm(str(self.gui_arm.value))
        self.show_frame(int(self.gui_frame.value))

    def _on_height(self) -> None:
        try:
            self.sketch.set_height(float(self.gui_height.value))
        except ValueError as e:
            self.set_status(f"error: {e}")
            return
        self._draw_plane.position = self._plane_centre()
        self._redraw_sketch()

    def _on_upload(self) -> None:
        f = self.gui_upload.value
        name = Path(f.name).name or "upload.csv"
        try:
            self.draw_dir.mkdir(parents=True, exist_ok=True)
            path = self.draw_dir / f"uploaded-{time.strftime('%Y%m%d-%H%M%S')}-{name}"
            path.write_bytes(f.content)
        except OSError as e:
            self.set_status(f"error: cannot store the upload: {e}")
            return
        self.gui_file.value = str(path)
        self.gui_kind.value = "freehand"
        self.set_status(f"uploaded {name} to {path}; press Run")

    # -- playback ----------------------------------------------------------

    def toggle_play(self) -> None:
        """Start or pause the timeline."""
        self._playing = not self._playing and self.replay is not None
        self.gui_play.label = "Pause" if self._playing else "Play"

    def _play_loop(self) -> None:
        """Advance the timeline in real time while playing (looping at the end); a scrub moves the clock."""
        last, clock, shown = time.perf_counter(), None, None
        while not self._stop.wait(1.0 / PLAY_FPS):
            now = time.perf_counter()
            r = self.replay
            if not self._playing or r is None or r.n_frames < 2:
                last, clock = now, None
                continue
            k = int(self.gui_frame.value)
            if clock is None or k != shown:  # started, or the user moved the slider
                clock = float(r.t[k])
            clock += now - last
            last = now
            if clock > r.t[-1]:
                clock = float(r.t[0])
            shown = int(np.searchsorted(r.t, clock, side="right")) - 1
            if shown != k:
                self.gui_frame.value = shown

    # -- runs --------------------------------------------------------------

    def config_from_gui(self, **override) -> beval.EvalConfig:
        """The EvalConfig of the Path panel (raises ValueError for bad values)."""
        kind = str(self.gui_kind.value)
        kw = dict(
            traj=kind,
            size=float(self.gui_size.value),
            radius=float(self.gui_radius.value),
            yaw=math.radians(float(self.gui_yaw.value)),
            center=tuple(float(v) for v in self.gui_center.value),
            speed=float(self.gui_speed.value),
            seed=int(self.gui_seed.value),
            points=int(self.gui_points.value) if int(self.gui_points.value) > 0 else None,
            file=(str(self.gui_file.value).strip() or None) if kind == "freehand" else None,
            checkpoint=self.checkpoint,
            closed_loop=bool(self.gui_closed.value),
            sigma=float(self.gui_sigma.value) if bool(self.gui_closed.value) else 0.0,  # --sigma needs --closed-loop
            plots=False,
        )
        kw.update(override)
        return beval.EvalConfig(**kw)

    def run_eval(self, cfg: beval.EvalConfig | None = None) -> bool:
        """Evaluate a path and show it; errors go to the status line. Returns True on success."""
        if not self._run_lock.acquire(blocking=False):
            self.set_status("a run is in progress; wait for it to finish")
            return False
        self.gui_run.disabled = self.gui_save.disabled = True
        try:
            if cfg is None:
                cfg = self.config_from_gui()
            if self.policy is None:
                self.policy = load_policy(self.checkpoint)
                self.policy_error = None
            loop = f"closed loop, sigma {cfg.sigma:g}" if cfg.closed_loop else "open loop"
            self.set_status(
                f"evaluating {cfg.traj} ({loop}); the first run of a path length compiles, which takes a while on a CPU"
            )
            t0 = time.perf_counter()
            metrics, arrays = beval.evaluate(cfg, self.robot, self.policy)
            self.show_replay(from_arrays(metrics, arrays, f"computed in the page ({self.checkpoint})"))
            self.set_status(
                f"{cfg.traj} ({loop}): {metrics['n_points']} points, open loop mean "
                f"{format_mm(metrics['task_err_mean_mm'])}"
                + (f", closed loop mean {format_mm(metrics['sim_err_mean_mm'])}" if cfg.closed_loop else "")
                + f" ({time.perf_counter() - t0:.1f} s)"
            )
            return True
        except (CheckpointError, ValueError, FileNotFoundError, OSError) as e:
            self.set_status(f"error: {e}")
        except Exception as e:  # never take the server down: report it in the page and on stderr
            traceback.print_exc()
            self.set_status(f"error: internal error ({type(e).__name__}: {e}); see the server's log")
        finally:
            self.gui_run.disabled = self.gui_save.disabled = False
            self._run_lock.release()
        return False

    def wait_idle(self, timeout: float | None = None) -> bool:
        """Wait until no run is in progress (the start-up run included); False on timeout."""
        t_end = None if timeout is None else time.monotonic() + timeout
        if self._startup is not None:
            self._startup.join(None if t_end is None else max(t_end - time.monotonic(), 0.0))
            if self._startup.is_alive():
                return False
        got = self._run_lock.acquire(timeout=-1 if t_end is None else max(t_end - time.monotonic(), 0.0))
        if got:
            self._run_lock.release()
        return got

    def close(self) -> None:
        """Stop the player thread."""
        self._stop.set()


def _refuse_share(verbose: bool = True) -> None:
    """Stands in for ViserServer.request_share_url: bcjax.view opens no tunnel to any outside relay."""
    print("bcjax.view: a client asked for a share URL; refused (the server only serves its own address)")
    return None


def start(host: str = "127.0.0.1", port: int = 8080, **app_kwargs) -> ViewApp:
    """Open a viser server on (host, port) exactly and build the page on it.

    Args:
        host: Address to bind; loopback unless the caller says otherwise.
        port: TCP port; 0 lets the OS pick a free one (see ``app.server.get_port()``).
        **app_kwargs: Passed to ViewApp.

    Raises:
        PortInUseError: If the port is taken (viser itself would silently move to the next one).
    """
    check_port(host, port)
    server = viser.ViserServer(host=host, port=port, verbose=False)
    # viser's "share" feature opens a tunnel to a remote relay on a client's request; this server
    # never talks to anything but its own clients, so the request is refused (and its button hidden).
    server.request_share_url = _refuse_share
    if port and server.get_port() != port:  # lost a race for the port: viser moved on
        server.stop()
        raise PortInUseError(f"port {port} on {host} is in use; pick another with --port")
    try:
        return ViewApp(server, **app_kwargs)
    except BaseException:
        server.stop()
        raise
