"""bcjax.view: geoms and poses against CPU MuJoCo and bcjax.fk_pose, the sketch, replays, and the page in headless Chromium.

The browser test needs Debian's chromium and chromium-driver (``apt-get install -y chromium
chromium-driver``) and selenium; it is skipped, saying which is missing, where they are absent.
"""

import bcjax  # noqa: I001  (first: sets XLA_FLAGS before jax starts)

import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path
from urllib.parse import urlsplit

import jax
import mujoco
import numpy as np
import pytest

from bcjax.model import checkpoint
from bcjax.eval import traj
from bcjax.eval.evaluation import compute_metrics, write_outputs
from bcjax.model.network import init_params
from bcjax.robot.chain import Q_READY
from bcjax.view import geoms, replay, sketch
from bcjax.view.scene import drawn_points

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")
#: The checkpoint workspace of the test policy: unlike the default box, so the drawn box must come from it.
WS = {"x": [0.25, 0.55], "y": [-0.2, 0.2], "z": [0.35, 0.65]}


# ---------------------------------------------------------------------------
# Geoms and poses


def test_hand_body_pose_matches_fk_pose(robot, q_samples):
    """The hand body's mj_kinematics pose equals bcjax.fk_pose (the JAX chain) to 1e-5 m / 1e-5."""
    q = q_samples[:40].astype(np.float64)
    xpos, xquat = geoms.body_poses(robot.mj_model, q)
    hand = mujoco.mj_name2id(robot.mj_model, mujoco.mjtObj.mjOBJ_BODY, "hand")
    p, r = jax.jit(bcjax.fk_pose)(robot, q)
    np.testing.assert_allclose(xpos[:, hand], np.asarray(p), atol=1e-5)
    np.testing.assert_allclose(geoms.quat_to_mat(xquat[:, hand]), np.asarray(r), atol=1e-5)


def test_geom_world_pose_matches_mujoco(mj_model, q_samples):
    """Body pose composed with each geom's local pose equals MuJoCo's geom_xpos / geom_xmat."""
    specs = geoms.robot_geoms(mj_model)
    d = mujoco.MjData(mj_model)
    for qi in q_samples[:10].astype(np.float64):
        xpos, xquat = geoms.body_poses(mj_model, qi)
        d.qpos[:] = qi
        mujoco.mj_kinematics(mj_model, d)
        for g in specs:
            p, r = geoms.geom_world_pose(g, xpos, xquat)
            np.testing.assert_allclose(p, d.geom_xpos[g.index], atol=1e-9)
            np.testing.assert_allclose(r, d.geom_xmat[g.index].reshape(3, 3), atol=1e-9)


def test_every_visible_geom_is_drawn(mj_model):
    """robot_geoms keeps every geom of the MJCF, with the MJCF's sizes and kinds."""
    specs = geoms.robot_geoms(mj_model)
    assert [g.index for g in specs] == list(range(mj_model.ngeom))
    kinds = {g.kind for g in specs}
    assert {"capsule", "cylinder", "box", "plane"} <= kinds
    hand_boxes = [g for g in specs if g.body == "hand" and g.kind == "box"]
    np.testing.assert_allclose(hand_boxes[0].size, [0.03, 0.1, 0.03])
    assert len(geoms.robot_geoms(mj_model, include_world=False)) == mj_model.ngeom - 1


def test_capsule_mesh_is_closed_outward_and_the_right_size():
    """The capsule mesh's signed volume is positive and within 3% of pi r^2 (2h) + 4/3 pi r^3; its extent is exact."""
    r, h = 0.06, 0.1
    v, f = geoms.capsule_mesh(r, h, sections=48, rings=12)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    vol = np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6
    ref = np.pi * r**2 * 2 * h + 4 / 3 * np.pi * r**3
    assert vol > 0 and abs(vol - ref) / ref < 0.03
    np.testing.assert_allclose(v[:, 2].max(), h + r), np.testing.assert_allclose(v[:, 2].min(), -h - r)
    assert np.abs(np.linalg.norm(v[:, :2], axis=1)).max() <= r + 1e-12
    # Closed: every edge is shared by exactly two triangles.
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert np.all(counts == 2)


def test_box_edges_are_the_twelve_unit_edges():
    """box_edges gives 12 axis-parallel segments whose lengths are the box's sides, 4 each."""
    e = geoms.box_edges((0, 0, 0), (1, 2, 3))
    lengths = np.sort(np.linalg.norm(e[:, 1] - e[:, 0], axis=1))
    np.testing.assert_allclose(lengths, [1] * 4 + [2] * 4 + [3] * 4)


# ---------------------------------------------------------------------------
# The sketch


def test_ray_plane_hits_misses_and_parallel():
    """A ray from (0,0,1) towards (1,0,-1) meets z=0.5 at (0.5,0,0.5); parallel and backward rays give None."""
    np.testing.assert_allclose(sketch.ray_plane((0, 0, 1), (1, 0, -1), 0.5), [0.5, 0, 0.5])
    assert sketch.ray_plane((0, 0, 1), (1, 0, 0), 0.5) is None
    assert sketch.ray_plane((0, 0, 1), (0, 0, 1), 0.5) is None
    with pytest.raises(ValueError, match="ray origin"):
        sketch.ray_plane((0, 0), (0, 0, 1), 0.5)


def test_sketch_saves_a_file_load_freehand_reads(tmp_path):
    """Clicked points saved by Sketch load back with bcjax.eval.traj.load_freehand, at the plane's height."""
    s = sketch.Sketch(height=0.45)
    for o, d in [((0.3, 0.1, 1.0), (0, 0, -1)), ((0.5, 0.1, 1.0), (0, 0, -1)), ((0.5, -0.1, 1.0), (0.01, 0, -1))]:
        assert isinstance(s.add_ray(o, d), tuple)
    assert isinstance(s.add_ray((0.9, 0.0, 1.0), (0, 0, -1)), str)  # outside x 0.2..0.6
    path = s.save(tmp_path / "drawn.csv")
    t = traj.load_freehand(path)
    np.testing.assert_allclose(traj.read_points(path), s.array(), atol=1e-6)
    np.testing.assert_allclose(t.x[:, 2], 0.45)
    np.testing.assert_allclose(t.x[-1], [0.5055, -0.1, 0.45], atol=1e-6)
    s.undo(), s.undo()
    with pytest.raises(ValueError, match="at least 2 distinct points"):
        s.save(tmp_path / "one.csv")


# ---------------------------------------------------------------------------
# Replays


def _synthetic_run(robot, n=30):
    """Arrays and metrics of a made-up closed-loop run (fk of a joint sweep), independent of evaluate()."""
    t = np.linspace(0, 1.5, n)
    q_ref = Q_READY + 0.2 * np.sin(np.linspace(0, np.pi, n))[:, None] * np.ones(7)
    q_pred, q_sim = q_ref + 0.01, q_ref - 0.01
    fk = jax.jit(bcjax.fk)
    arrays = {
        "t": t,
        "x_ref": np.asarray(fk(robot, q_ref), np.float64),
        "q_ref": q_ref,
        "q_pred": q_pred,
        "x_pred": np.asarray(fk(robot, q_pred), np.float64),
        "q_sim": q_sim,
        "x_sim": np.asarray(fk(robot, q_sim), np.float64),
    }
    return compute_metrics("square", arrays), arrays


def test_load_eval_reads_what_eval_writes(robot, tmp_path):
    """load_eval returns the arrays and metrics that bcjax.eval.write_outputs wrote, unchanged."""
    metrics, arrays = _synthetic_run(robot)
    write_outputs(tmp_path, metrics, arrays, {})
    r = replay.load_eval(tmp_path)
    np.testing.assert_array_equal(r.x_ref, arrays["x_ref"])
    np.testing.assert_array_equal(r.x_sim, arrays["x_sim"])
    np.testing.assert_array_equal(r.q["simulated"], arrays["q_sim"])
    assert r.default_arm == "simulated" and r.metrics["task_err_mean_mm"] == metrics["task_err_mean_mm"]
    md = replay.metrics_markdown(r.metrics)
    assert f"{metrics['sim_err_mean_mm']:.2f}" in md and "closed loop mean [mm]" in md


def test_load_eval_names_what_is_wrong(robot, tmp_path):
    """A missing file, corrupt JSON and a malformed array each raise naming the problem."""
    with pytest.raises(FileNotFoundError, match="not found"):
        replay.load_eval(tmp_path / "nope")
    metrics, arrays = _synthetic_run(robot)
    write_outputs(tmp_path, metrics, arrays, {})
    (tmp_path / "metrics.json").write_text("{not json")
    with pytest.raises(ValueError, match="metrics.json is corrupt"):
        replay.load_eval(tmp_path)
    (tmp_path / "metrics.json").write_text(json.dumps(metrics))
    np.savez(
        tmp_path / "trajectory.npz", x_ref=arrays["x_ref"], x_pred=arrays["x_pred"][:, :2], q_pred=arrays["q_pred"]
    )
    with pytest.raises(ValueError, match="'x_pred' must have shape"):
        replay.load_eval(tmp_path)


# ---------------------------------------------------------------------------
# The server (one per module, on a free loopback port)


@pytest.fixture(scope="module")
def policy_dir(tmp_path_factory):
    """A fresh (untrained) policy checkpoint whose outputs sit near the ready pose, with the WS workspace."""
    path = tmp_path_factory.mktemp("view") / "ckpt"
    norm = {"x_mean": np.full(3, 0.4), "x_std": np.full(3, 0.2), "q_mean": Q_READY, "q_std": np.full(7, 0.02)}
    params = init_params(jax.random.PRNGKey(0), norm=norm, q_min=np.full(7, -3.1), q_max=np.full(7, 3.8))
    checkpoint.save(path, params, {}, {"workspace": WS}, {"note": "untrained, for tests/test_view.py"})
    return path


@pytest.fixture(scope="module")
def app(policy_dir, tmp_path_factory):
    """The view's page on 127.0.0.1, a free port; stopped after the module.

    Its start-up run (the default square, 401 points) compiles the evaluation for paths of 257-512
    points in the background while the other tests run; the browser test draws a path of that size.
    """
    from bcjax.view.server import start

    a = start("127.0.0.1", 0, checkpoint=str(policy_dir), draw_dir=str(tmp_path_factory.mktemp("drawn")))
    yield a
    a.close()
    a.server.stop()


def _listening(port: int) -> list[str]:
    """Local addresses (hex, as in /proc/net/tcp{,6}) listening on ``port``."""
    out = []
    for f in ("/proc/net/tcp", "/proc/net/tcp6"):
        if os.path.exists(f):
            for line in Path(f).read_text().splitlines()[1:]:
                local, state = line.split()[1], line.split()[3]
                if state == "0A" and int(local.split(":")[1], 16) == port:
                    out.append(local.split(":")[0])
    return out


def test_server_listens_on_loopback_only(app):
    """The server's port is bound to 127.0.0.1 alone (no 0.0.0.0 / :: listener), and share tunnels are refused."""
    if not os.path.exists("/proc/net/tcp"):
        pytest.skip("needs Linux /proc/net/tcp")
    assert _listening(app.server.get_port()) == ["0100007F"]
    assert app.server.request_share_url() is None


def test_scene_holds_robot_and_workspace(app):
    """Every MuJoCo geom has a scene node; body frames sit at mj_kinematics poses; the box is the checkpoint's."""
    registry = app.server.scene._handle_from_node_name  # viser's server-side scene tree
    specs = geoms.robot_geoms(app.robot.mj_model)
    assert len(app.geom_nodes) == len(specs) and all(n in registry for n in app.geom_nodes)
    app.show_pose(Q_READY)
    xpos, xquat = geoms.body_poses(app.robot.mj_model, Q_READY)
    for name, node in app.body_nodes.items():
        b = mujoco.mj_name2id(app.robot.mj_model, mujoco.mjtObj.mjOBJ_BODY, name) if name != "world" else 0
        np.testing.assert_allclose(node.position, xpos[b], atol=1e-12)
        np.testing.assert_allclose(node.wxyz, xquat[b], atol=1e-12)
    lo, hi = [WS[k][0] for k in "xyz"], [WS[k][1] for k in "xyz"]
    np.testing.assert_allclose(app.workspace_node.points, geoms.box_edges(lo, hi))


def test_bad_input_is_an_error_in_the_page(app, tmp_path):
    """A path out of reach and a malformed freehand file give an error status, and the server keeps serving."""
    assert app.wait_idle(120), "the start-up run did not finish"
    assert not app.run_eval(app.config_from_gui(center=(1.4, 0.0, 0.5)))
    assert app.status.startswith("error:") and "reach" in app.status
    bad = tmp_path / "bad.csv"
    bad.write_text("x,y\n0.3,abc\n0.4,0.1\n")
    assert not app.run_eval(app.config_from_gui(traj="freehand", file=str(bad)))
    assert app.status.startswith("error:") and "bad.csv" in app.status
    assert "error" in app.gui_status.content
    with urllib.request.urlopen(f"http://127.0.0.1:{app.server.get_port()}/", timeout=10) as r:
        assert r.status == 200 and b"<html" in r.read(2000)


def test_eval_dir_is_replayed_without_recomputation(robot, policy_dir, tmp_path, monkeypatch):
    """--eval DIR shows DIR's arrays as they are (simulated arm, three traces, figures, real-time play); no evaluate()."""
    import bcjax.eval as beval
    from bcjax.view.server import PATH_NODES, start

    def no_eval(*a, **k):
        raise AssertionError("evaluate() called for a replay")

    monkeypatch.setattr(beval, "evaluate", no_eval)
    metrics, arrays = _synthetic_run(robot)
    write_outputs(tmp_path, metrics, arrays, {})
    a = start("127.0.0.1", 0, robot=robot, checkpoint=str(policy_dir), eval_dir=str(tmp_path))
    try:
        assert a.replay is not None and a.replay.source == str(tmp_path)
        reg = a.server.scene._handle_from_node_name
        for key, x in (("reference", "x_ref"), ("predicted", "x_pred"), ("simulated", "x_sim")):
            np.testing.assert_allclose(reg[PATH_NODES[key]].points[:, 0], arrays[x][:-1], atol=1e-6)
        assert a.gui_arm.value == "simulated"
        a.gui_frame.value = 7
        a.show_frame(7)
        xpos, _ = geoms.body_poses(robot.mj_model, arrays["q_sim"][7])
        np.testing.assert_allclose(a.body_nodes["hand"].position, xpos[robot.mj_model.body("hand").id])
        assert f"{metrics['sim_err_mean_mm']:.2f}" in a.gui_metrics.content
        a.gui_frame.value = 0
        t0 = time.perf_counter()
        a.toggle_play()
        time.sleep(0.6)
        a.toggle_play()
        played = arrays["t"][int(a.gui_frame.value)]
        assert a.gui_play.label == "Play" and 0.2 < played <= time.perf_counter() - t0 + 0.1, played  # about real time
    finally:
        a.close()
        a.server.stop()


def test_missing_checkpoint_is_an_error_in_the_page(robot, tmp_path):
    """Without a checkpoint the page still serves the arm and drawing, and says what is missing."""
    from bcjax.view.server import start

    a = start("127.0.0.1", 0, robot=robot, checkpoint=str(tmp_path / "none"))
    try:
        assert a.policy is None and a.status.startswith("error:") and "checkpoint directory not found" in a.status
        assert not a.run_eval() and "not found" in a.status
        assert isinstance(a.sketch.add_xy(0.4, 0.0), tuple) and len(a.geom_nodes) == a.robot.mj_model.ngeom
    finally:
        a.close()
        a.server.stop()


def test_port_in_use_gives_one_line_and_exit_1():
    """python -m bcjax.view on a taken port prints one 'error: port ... in use' line and exits 1."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        port = s.getsockname()[1]
        r = subprocess.run(
            [sys.executable, "-m", "bcjax.view", "--port", str(port), "--checkpoint", "/nonexistent"],
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert r.returncode == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: port {port} on 127.0.0.1 is in use"), r.stderr


# ---------------------------------------------------------------------------
# The page in a real browser

BROWSER_BUDGET_S = 55.0


def _project(cam, p_world) -> tuple[float, float]:
    """Screen position (0..1, OpenCV: x right, y down) of a world point seen by a viser client camera."""
    r = geoms.quat_to_mat(np.asarray(cam.wxyz))  # camera -> world, OpenCV axes (+z forward)
    pc = r.T @ (np.asarray(p_world, np.float64) - np.asarray(cam.position))
    f = 0.5 / np.tan(cam.fov / 2)  # in units of the image height
    aspect = cam.image_width / cam.image_height
    return 0.5 + f * pc[0] / pc[2] / aspect, 0.5 + f * pc[1] / pc[2]


@pytest.fixture
def browser(app, tmp_path):
    """Headless Debian Chromium through chromedriver (selenium), with a throwaway profile; quit afterwards.

    Starts once the app's start-up run has compiled (the two would share 2 CPU cores otherwise).
    """
    if CHROMIUM is None or CHROMEDRIVER is None:
        pytest.skip("needs Debian's chromium and chromium-driver (apt-get install -y chromium chromium-driver)")
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        pytest.skip("needs selenium (pip install -e '.[test]')")
    assert app.wait_idle(120), "the start-up run did not finish in 120 s"
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for flag in (
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--window-size=1100,700",
        f"--user-data-dir={tempfile.mkdtemp(dir=tmp_path)}",
    ):
        opts.add_argument(flag)
    opts.set_capability("goog:loggingPrefs", {"performance": "ALL"})
    os.environ.setdefault("SE_OFFLINE", "true")  # selenium-manager must not look for drivers online
    drv = webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)
    drv.set_page_load_timeout(20)
    yield drv
    drv.quit()


def _wait(cond, deadline: float, what: str, poll: float = 0.1):
    while time.monotonic() < deadline:
        v = cond()
        if v:
            print(f"  {BROWSER_BUDGET_S - (deadline - time.monotonic()):5.1f} s: {what}")
            return v
        time.sleep(poll)
    raise AssertionError(f"timed out waiting for {what}")


def _click_tab(drv, label: str) -> None:
    """Click the GUI tab named ``label``."""
    from selenium.webdriver.common.by import By

    tabs = drv.find_elements(By.XPATH, f"//*[@role='tab'][normalize-space(.)='{label}']")
    assert tabs, f"no tab {label!r} in the page"
    tabs[0].click()


def _page_text(drv) -> str:
    """The page's visible text (page_source would be the 3 MB inlined client)."""
    return drv.execute_script("return document.body.innerText;")


def _click_gui(drv, handle) -> None:
    """Click the page element of a viser GUI handle (buttons and checkboxes carry the handle's uuid as id)."""
    uuid = handle._impl.uuid
    assert drv.execute_script(
        "const e = document.getElementById(arguments[0]); if (!e) return false; e.click(); return true;", uuid
    ), f"{handle.label!r} is not in the page"


def test_page_in_headless_chromium(app, browser, tmp_path):
    """In Chromium: the page loads, shows the robot and path, and clicks on the plane draw a file load_freehand reads."""
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By

    deadline = time.monotonic() + BROWSER_BUDGET_S
    port = app.server.get_port()
    browser.get(f"http://127.0.0.1:{port}/")
    client = _wait(lambda: next(iter(app.server.get_clients().values()), None), deadline, "the page to connect")
    canvas = _wait(lambda: browser.find_elements(By.TAG_NAME, "canvas"), deadline, "the 3D canvas")[0]
    _wait(lambda: client.camera.image_width > 0, deadline, "the client camera")
    assert browser.title == "Viser" and "bcjax view" in _page_text(browser)

    # Draw: open the tab, tick the box, click four corners on the plane z = 0.5.
    _click_tab(browser, "Draw")
    _click_gui(browser, app.gui_draw)
    _wait(lambda: app._draw_plane.visible, deadline, "drawing mode")
    time.sleep(0.3)  # the pointer filter message reaches the client
    targets = [(0.30, -0.13, 0.5), (0.48, -0.13, 0.5), (0.48, 0.13, 0.5), (0.30, 0.13, 0.5)]
    w, h = canvas.size["width"], canvas.size["height"]
    for i, p in enumerate(targets):
        u, v = _project(client.camera, p)
        assert 0.02 < u < 0.7 and 0.02 < v < 0.98, f"target {p} is off the free part of the canvas ({u:.2f}, {v:.2f})"
        ActionChains(browser).move_to_element_with_offset(
            canvas, round((u - 0.5) * w), round((v - 0.5) * h)
        ).click().perform()
        _wait(lambda i=i: len(app.sketch.points) > i, deadline, f"click {i} to reach the server")
    got = app.sketch.array()
    np.testing.assert_allclose(got[:, 2], 0.5)
    np.testing.assert_allclose(got[:, :2], np.array(targets)[:, :2], atol=0.012)  # 1 px is 3-4 mm on the plane here

    # Save & run from the page: a CSV that load_freehand reads, evaluated at once.
    assert app.wait_idle(max(deadline - time.monotonic(), 0)), "the start-up run did not finish in time"
    assert drawn_points(got) > 256  # the start-up square's compile serves it
    _click_gui(browser, app.gui_save)
    _wait(
        lambda: app.replay is not None and app.replay.metrics.get("traj") == "freehand",
        deadline,
        "the drawn path to be evaluated",
        poll=0.25,
    )
    assert len(app.saved) == 1 and app.saved[0].is_file()
    drawn = traj.load_freehand(app.saved[0])
    np.testing.assert_allclose(traj.read_points(app.saved[0]), got, atol=1e-6)
    np.testing.assert_allclose(drawn.x[0], got[0], atol=1e-6)
    registry = app.server.scene._handle_from_node_name
    ref = registry["/paths/reference"]
    np.testing.assert_allclose(ref.points[:, 0], app.replay.x_ref[:-1], atol=1e-6)
    _click_gui(browser, app.gui_draw)
    _wait(lambda: not app._draw_plane.visible, deadline, "drawing mode off")
    app.gui_frame.value = app.replay.n_frames // 2

    # The robot is on screen: hiding its root node changes the pixels where it projects.
    _click_tab(browser, "Figures")
    _wait(lambda: "open loop mean" in _page_text(browser), deadline, "the figures in the page")
    time.sleep(1.0)
    shot = tmp_path / "view.png"
    browser.save_screenshot(str(shot))
    arm = [node for name, node in app.body_nodes.items() if name != "world"]  # the floor stays
    for node in arm:
        node.visible = False
    time.sleep(1.0)
    browser.save_screenshot(str(tmp_path / "no_robot.png"))
    for node in arm:
        node.visible = True
    from PIL import Image

    a = np.asarray(Image.open(shot).convert("RGB"), np.int16)
    b = np.asarray(Image.open(tmp_path / "no_robot.png").convert("RGB"), np.int16)
    changed = np.abs(a - b).sum(-1) > 30
    assert 0.01 < changed.mean() < 0.3, f"hiding the robot changed only {changed.mean():.2%} of the pixels"
    print(f"screenshot: {shot} ({changed.mean():.1%} of the pixels are the robot)")

    # Bad input from the page: out of reach -> an error in the page, the server goes on.
    _click_tab(browser, "Path")
    app.gui_kind.value, app.gui_center.value = "square", (1.4, 0.0, 0.5)
    _click_gui(browser, app.gui_run)
    try:
        _wait(lambda: "out of the Panda" in _page_text(browser), deadline, "the reach error in the page")
    except AssertionError:
        raise AssertionError(f"status {app.status!r}; page text {_page_text(browser)[:600]!r}") from None
    app.gui_center.value = (0.4, 0.0, 0.5)

    # Nothing but the loopback server was contacted by the page (data:, blob:, chrome:// are local).
    remote = set()
    for entry in browser.get_log("performance"):
        msg = json.loads(entry["message"])["message"]
        if msg.get("method") in ("Network.requestWillBeSent", "Network.webSocketCreated"):
            url = urlsplit(msg["params"].get("request", {}).get("url") or msg["params"].get("url", ""))
            if url.scheme in ("http", "https", "ws", "wss") and url.netloc != f"127.0.0.1:{port}":
                remote.add(url.geturl())
    assert not remote, remote
    assert time.monotonic() < deadline
