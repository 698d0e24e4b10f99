"""bcjax.eval: the evaluation CLI end to end on a tiny trained policy.

Every run evaluates paths of at most PATH_BUCKET points (one compiled shape of
the IK ground truth, the policy and fk) and closed-loop runs the same square
(one compiled simulation), so the module compiles each function once.
"""

import bcjax  # noqa: F401, I001  (first: sets XLA_FLAGS before jax starts)

import dataclasses
import io
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest
from conftest import mj_site_pos
from PIL import Image

from bcjax._util import cli
from bcjax.eval import evaluation, render
from bcjax.eval.baseline import ik_baseline
import bcjax.eval as ev
from bcjax.model.checkpoint import load_policy
from bcjax.data.dataset import Dataset
from bcjax.robot.workspace import Workspace
from bcjax.data.builder import label
from bcjax.train.config import TrainConfig
from bcjax.train.loop import train

#: The common test path: the default square (side 0.15 m at (0.4, 0, 0.5)) with 5 points a side: 21 points.
SQUARE = ["--traj", "square", "--points", "5"]
N_SQUARE = 21
PLOTS = {"path3d.png", "top_view.png", "joints.png", "task_error.png"}
OPEN_KEYS = {"t", "x_ref", "q_ref", "q_pred", "x_pred"}
REL = 1e-9


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory, robot):
    """A tiny policy (32, 32) trained 200 epochs on 500 workspace targets labelled by bcjax.ik."""
    x = Workspace().sample(jax.random.PRNGKey(0), 500)
    res = label(robot, x)
    ok = np.asarray(res.converged)
    ds = Dataset(np.asarray(x)[ok], np.asarray(res.q)[ok])
    out = tmp_path_factory.mktemp("ckpt") / "tiny"
    train(TrainConfig(epochs=200, hidden=(32, 32), out=str(out)), ds=ds, robot=robot, save=True)
    return out


@pytest.fixture(scope="module")
def open_run(checkpoint, tmp_path_factory):
    """The CLI on the test square, open loop: its output directory."""
    out = tmp_path_factory.mktemp("eval") / "open"
    ev.main([*SQUARE, "--checkpoint", str(checkpoint), "--out", str(out)])
    return out


@pytest.fixture(scope="module")
def closed_run(checkpoint, tmp_path_factory):
    """The CLI on the test square, closed loop with sigma 0: its output directory."""
    out = tmp_path_factory.mktemp("eval") / "closed"
    ev.main([*SQUARE, "--checkpoint", str(checkpoint), "--out", str(out), "--closed-loop"])
    return out


def load(out):
    """(metrics dict, arrays dict) of an output directory."""
    with np.load(out / "trajectory.npz") as f:
        arrays = {k: f[k] for k in f.files}
    return json.loads((out / "metrics.json").read_text()), arrays


def test_open_loop_cli_writes_all_files(open_run):
    """Open loop writes metrics.json, trajectory.npz (DESIGN.md arrays and t, no x_sim) and the four plots."""
    assert {p.name for p in open_run.iterdir()} == {"metrics.json", "trajectory.npz"} | PLOTS
    m, a = load(open_run)
    assert set(a) == OPEN_KEYS
    assert a["x_ref"].shape == a["x_pred"].shape == (N_SQUARE, 3)
    assert a["q_ref"].shape == a["q_pred"].shape == (N_SQUARE, 7)
    assert a["t"].shape == (N_SQUARE,)
    for k in (
        "traj",
        "n_points",
        "joint_mse",
        "task_err_mean_mm",
        "task_err_median_mm",
        "task_err_max_mm",
        "max_joint_step_rad",
        "max_joint_vel_rad_s",
        "ik_ref_err_max_mm",
        "warnings",
    ):
        assert k in m, k
    assert m["traj"] == "square" and m["n_points"] == N_SQUARE and m["closed_loop"] is False
    assert "sim_err_mean_mm" not in m
    assert all((open_run / p).stat().st_size > 10_000 for p in PLOTS)
    assert not [p for p in open_run.iterdir() if p.name.startswith(".")]  # no temporary files left


def test_closed_loop_cli_writes_all_files(closed_run):
    """Closed loop also writes x_sim (T, 3) and q_sim (T, 7) and reports the simulated errors."""
    assert {p.name for p in closed_run.iterdir()} == {"metrics.json", "trajectory.npz"} | PLOTS
    m, a = load(closed_run)
    assert set(a) == OPEN_KEYS | {"x_sim", "q_sim"}
    assert a["x_sim"].shape == (N_SQUARE, 3) and a["q_sim"].shape == (N_SQUARE, 7)
    assert m["closed_loop"] is True and m["sigma"] == 0.0
    assert m["sim_err_mean_mm"] <= m["sim_err_max_mm"]
    # The servos start at rest at q_pred[0]: the first simulated point is the first prediction.
    np.testing.assert_allclose(a["x_sim"][0], a["x_pred"][0], atol=1e-6)


@pytest.mark.parametrize("which", ["open_run", "closed_run"])
def test_metrics_equal_values_recomputed_from_npz(which, request):
    """joint_mse, task and sim errors, max joint step and velocity recomputed from trajectory.npz match metrics.json to 1e-9."""
    m, a = load(request.getfixturevalue(which))
    err = np.linalg.norm(a["x_pred"] - a["x_ref"], axis=-1) * 1e3
    expect = {
        "joint_mse": np.mean((a["q_pred"] - a["q_ref"]) ** 2),
        "task_err_mean_mm": err.mean(),
        "task_err_median_mm": np.median(err),
        "task_err_max_mm": err.max(),
        "max_joint_step_rad": np.abs(np.diff(a["q_pred"], axis=0)).max(),
        "max_joint_vel_rad_s": (np.abs(np.diff(a["q_pred"], axis=0)) / np.diff(a["t"])[:, None]).max(),
        "n_points": len(a["x_ref"]),
    }
    if "x_sim" in a:
        sim = np.linalg.norm(a["x_sim"] - a["x_ref"], axis=-1) * 1e3
        expect.update(sim_err_mean_mm=sim.mean(), sim_err_max_mm=sim.max(), sim_err_median_mm=np.median(sim))
    for k, v in expect.items():
        assert m[k] == pytest.approx(float(v), rel=REL, abs=1e-300), k


def test_ground_truth_reaches_the_path(open_run, mj_model):
    """fk(q_ref) by CPU MuJoCo is within 1e-4 m of x_ref at every point, q_ref in the joint limits, and the path is the square asked for."""
    m, a = load(open_run)
    x = mj_site_pos(mj_model, a["q_ref"])
    assert np.linalg.norm(x - a["x_ref"], axis=-1).max() < 1e-4
    lo, hi = mj_model.jnt_range[:7, 0], mj_model.jnt_range[:7, 1]
    assert np.all((a["q_ref"] >= lo - 1e-6) & (a["q_ref"] <= hi + 1e-6))
    assert m["ik_ref_err_max_mm"] < 0.1
    np.testing.assert_allclose(a["x_ref"][:, 2], 0.5, atol=1e-12)
    np.testing.assert_allclose(a["x_ref"].max(0)[:2] - a["x_ref"].min(0)[:2], [0.15, 0.15], atol=1e-9)
    # Warm-started ground truth is continuous: 21 points 3 cm apart move no joint more than 0.3 rad.
    assert np.abs(np.diff(a["q_ref"], axis=0)).max() < 0.3


def test_tiny_policy_tracks_the_square(open_run, closed_run):
    """The tiny policy is a policy, not noise: open-loop mean error < 50 mm (measured 25), closed loop within 20 mm of it."""
    m_open, _ = load(open_run)
    m_closed, _ = load(closed_run)
    assert m_open["task_err_mean_mm"] < 50.0
    assert m_closed["sim_err_mean_mm"] < m_closed["task_err_mean_mm"] + 20.0
    assert m_open["task_err_mean_mm"] == pytest.approx(m_closed["task_err_mean_mm"], rel=REL)


def test_closed_loop_sigma0_is_deterministic(checkpoint, closed_run):
    """A second closed-loop run with sigma 0 reproduces x_sim bit for bit; sigma > 0 with one seed reproduces itself and differs."""
    _, a = load(closed_run)
    cfg = ev.parse_args([*SQUARE, "--checkpoint", str(checkpoint), "--closed-loop"])
    _, b = ev.evaluate(cfg)
    np.testing.assert_array_equal(b["x_sim"], a["x_sim"])
    noisy = dataclasses.replace(cfg, sigma=0.5)
    _, n1 = ev.evaluate(noisy)
    _, n2 = ev.evaluate(noisy)
    np.testing.assert_array_equal(n1["x_sim"], n2["x_sim"])
    assert np.abs(n1["x_sim"] - a["x_sim"]).max() > 1e-6


FREEHAND_BAD = {
    "one_point": ("x,y,z\n0.4,0.0,0.5\n", "at least 2 points"),
    "nan": ("x,y,z\n0.4,0.0,0.5\nnan,0.1,0.5\n0.5,0.1,0.5\n", "NaN"),
    "non_numeric": ("x,y,z\n0.4,0.0,0.5\n0.45,abc,0.5\n", "non-numeric"),
    "wrong_columns": ("0.4,0.0,0.5,1.0\n0.45,0.1,0.5,1.0\n", "columns"),
}


@pytest.mark.parametrize("case", sorted(FREEHAND_BAD))
def test_bad_freehand_file_exits_with_message(case, checkpoint, tmp_path):
    """A freehand file with < 2 points, NaN, non-numeric cells or wrong columns exits non-zero naming the problem, writing nothing."""
    text, msg = FREEHAND_BAD[case]
    f = tmp_path / "path.csv"
    f.write_text(text)
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as e:
        ev.main(["--traj", "freehand", "--file", str(f), "--checkpoint", str(checkpoint), "--out", str(out)])
    assert isinstance(e.value.code, str) and msg in e.value.code and str(f) in e.value.code
    assert "\n" not in e.value.code
    assert not out.exists()


BAD_ARGS = {
    "missing_file": (["--traj", "freehand", "--file", "{tmp}/nope.csv"], "not found"),
    "centre_out_of_reach": ([*SQUARE, "--center", "1.2,0,0.5"], "out of the Panda's reach"),
    "size_out_of_reach": ([*SQUARE, "--size", "1.5"], "out of the Panda's reach"),
    # Under the base: inside the reach sphere, but no IK solution (the Panda cannot reach below itself there).
    "centre_unreachable_by_ik": ([*SQUARE, "--center", "0,0,-0.4"], "21 of 21 points are unreachable"),
    "missing_checkpoint": ([*SQUARE, "--checkpoint", "{tmp}/no_such_run"], "checkpoint directory not found"),
}


@pytest.mark.parametrize("case", sorted(BAD_ARGS))
def test_bad_input_exits_with_message(case, checkpoint, tmp_path):
    """An unreachable centre or size, a missing file or checkpoint exits non-zero with a one-line message, writing nothing."""
    args, msg = BAD_ARGS[case]
    args = [a.format(tmp=tmp_path) for a in args]
    if "--checkpoint" not in args:
        args += ["--checkpoint", str(checkpoint)]
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as e:
        ev.main([*args, "--out", str(out)])
    assert isinstance(e.value.code, str) and e.value.code.startswith("error: ") and msg in e.value.code
    assert "\n" not in e.value.code
    assert not out.exists()


def test_missing_checkpoint_exits_nonzero_in_a_process(tmp_path):
    """`python -m bcjax.eval` with a missing checkpoint exits 1 with one line on stderr and no output directory."""
    out = tmp_path / "out"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "bcjax.eval",
            "--traj",
            "square",
            "--checkpoint",
            str(tmp_path / "none"),
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 1
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: checkpoint directory not found")
    assert not out.exists()


def test_failure_after_computing_writes_nothing(checkpoint, tmp_path, monkeypatch):
    """If a late step (the plots) fails, no file of the run is written."""

    def boom(*_):
        raise ValueError("plotting failed")

    monkeypatch.setattr(ev.evaluation, "make_plots", boom)
    out = tmp_path / "out"
    with pytest.raises(SystemExit, match="plotting failed"):
        ev.main([*SQUARE, "--checkpoint", str(checkpoint), "--out", str(out)])
    assert not out.exists()


def test_warnings_for_workspace_and_joint_velocity(checkpoint):
    """A square reaching above the trained box warns about the points outside it; a fast one about qd_max."""
    cfg = ev.parse_args([*SQUARE, "--checkpoint", str(checkpoint), "--center", "0.4,0,0.72", "--no-plots"])
    m, a = ev.evaluate(cfg)
    assert m["n_outside_workspace"] == N_SQUARE
    assert any("outside the trained workspace" in w and f"{N_SQUARE} of {N_SQUARE}" in w for w in m["warnings"])
    assert not any("qd_max" in w for w in m["warnings"])
    m, a = ev.evaluate(dataclasses.replace(cfg, center=(0.4, 0.0, 0.5), speed=20.0))
    assert m["n_outside_workspace"] == 0
    vel = np.abs(np.diff(a["q_pred"], axis=0)) / np.diff(a["t"])[:, None]
    assert vel.max() > 2.61  # the premise: 20 m/s is too fast for the Panda
    assert [w for w in m["warnings"] if "qd_max" in w]


def test_cli_options_map_onto_eval_config():
    """Every EvalConfig field has one option; degrees become radians; a negative --center parses; defaults agree."""
    opts = {
        a.dest
        for a in cli.build_parser(ev.EvalConfig, "eval")._actions
        if a.dest != "help" and not a.dest.startswith("_")
    }
    assert opts == {f.name for f in dataclasses.fields(ev.EvalConfig)}
    assert ev.parse_args([]) == ev.EvalConfig()
    cfg = ev.parse_args(
        [
            "--traj",
            "circle",
            "--yaw",
            "30",
            "--tilt",
            "-20",
            "--center",
            "0.4,-0.1,0.5",
            "--closed-loop",
            "--sigma",
            "0.1",
            "--no-plots",
        ]
    )
    assert cfg.yaw == pytest.approx(math.radians(30), rel=1e-15)
    assert cfg.tilt == pytest.approx(math.radians(-20), rel=1e-15)
    assert cfg.center == (0.4, -0.1, 0.5)
    assert cfg.closed_loop and cfg.sigma == 0.1 and not cfg.plots
    assert ev.EvalConfig(checkpoint="runs/x", traj="circle").out_dir().as_posix() == "runs/x/eval/circle"
    with pytest.raises(SystemExit):
        ev.parse_args(["--traj", "freehand"])  # needs --file
    with pytest.raises(SystemExit):
        ev.parse_args(["--center", "0.4,0.5"])  # needs three numbers


def test_tilted_square_and_freehand_example(checkpoint):
    """A 20-degree tilted square spans z by side*sin(20 deg); the bundled freehand example evaluates with its 150 points."""
    cfg = ev.parse_args([*SQUARE, "--tilt", "20", "--checkpoint", str(checkpoint), "--no-plots"])
    m, a = ev.evaluate(cfg)
    assert np.ptp(a["x_ref"][:, 2]) == pytest.approx(0.15 * math.sin(math.radians(20)), abs=1e-9)
    assert m["ik_ref_err_max_mm"] < 0.1
    example = Path(__file__).resolve().parent.parent / "experiments" / "freehand_example.csv"
    m, a = ev.evaluate(ev.EvalConfig(traj="freehand", file=str(example), checkpoint=str(checkpoint), plots=False))
    assert m["traj"] == "freehand" and m["n_points"] == 150 and a["x_ref"].shape == (150, 3)


def test_ik_baseline_solves_and_times_each_waypoint(checkpoint, robot):
    """ik_baseline solves every waypoint of the square to 0.1 mm and reports positive times for IK and the policy."""
    x = ev.build_trajectory(ev.EvalConfig(points=5)).x
    b = ik_baseline(robot, x, load_policy(checkpoint), repeats=1, single=2)
    assert b["n_waypoints"] == N_SQUARE and b["ik_converged_frac"] == 1.0 and b["ik_err_max_mm"] < 0.1
    for k in (
        "ik_us_per_waypoint_batched",
        "ik_us_per_waypoint_single",
        "policy_us_per_waypoint_batched",
        "policy_us_per_waypoint_single",
    ):
        assert b[k] > 0, k


def test_render_without_opengl_says_what_to_install(monkeypatch):
    """Where no OpenGL backend works, --render fails before any work with a message naming what to install."""
    monkeypatch.setattr(render, "_BACKENDS", ("no_such_backend",))
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    with pytest.raises(render.RenderError, match="Install one"):
        render.find_gl_backend()


def test_render_writes_an_animated_gif(open_run):
    """Where an OpenGL backend works, render_gif returns a GIF with one frame per 1/fps of the path."""
    try:
        render.find_gl_backend()
    except render.RenderError as e:
        pytest.skip(str(e))
    m, a = load(open_run)
    data = render.render_gif(m, a, fps=2.0, size=(64, 48))
    im = Image.open(io.BytesIO(data))
    assert im.format == "GIF" and im.size == (64, 48)
    assert im.n_frames == int(np.floor(a["t"][-1] * 2.0)) + 1
    frames = []
    for k in range(im.n_frames):
        im.seek(k)
        frames.append(np.asarray(im.convert("RGB"), np.float64))
    # Not blank: each frame shows something (the arm against the floor), and the arm moves between frames.
    assert all(f.std() > 5.0 for f in frames)
    assert np.abs(frames[0] - frames[-1]).mean() > 0.5


def _snapshot(d: Path) -> dict:
    """Every file under d: relative path -> (bytes, mtime_ns)."""
    return {
        p.relative_to(d).as_posix(): (p.read_bytes(), p.stat().st_mtime_ns) for p in sorted(d.rglob("*")) if p.is_file()
    }


def test_second_eval_is_refused_and_options_get_their_own_folder(checkpoint, tmp_path, capsys, monkeypatch):
    """The default folder names the options (<checkpoint>/eval/square, .../square-refine2); a second eval into an
    existing result, default or --out, exits 1 with one line naming the folder and --overwrite before any work,
    leaving the first byte for byte; --overwrite replaces it and removes what the new run does not write."""
    ck = tmp_path / "ck"
    shutil.copytree(checkpoint, ck)
    ev.main([*SQUARE, "--checkpoint", str(ck)])
    first = ck / "eval" / "square"
    ev.main([*SQUARE, "--checkpoint", str(ck), "--refine", "2", "--no-plots"])
    assert (ck / "eval" / "square-refine2" / "metrics.json").is_file()
    before = _snapshot(first)
    assert set(before) == {"metrics.json", "trajectory.npz"} | PLOTS
    capsys.readouterr()

    def no_work(*_a, **_k):
        raise AssertionError("the evaluation ran before the output folder was checked")

    monkeypatch.setattr(evaluation, "evaluate", no_work)
    for extra in ([], ["--out", str(first)], ["--seed", "3"]):
        with pytest.raises(SystemExit) as e:
            ev.main([*SQUARE, "--checkpoint", str(ck), *extra])
        msg = e.value.code
        assert isinstance(msg, str) and "\n" not in msg and str(first) in msg and "--overwrite" in msg, msg
        assert _snapshot(first) == before
    monkeypatch.undo()
    ev.main([*SQUARE, "--checkpoint", str(ck), "--overwrite", "--no-plots", "--refine", "0", "--out", str(first)])
    assert {p.name for p in first.iterdir()} == {"metrics.json", "trajectory.npz"}
    m, _ = load(first)
    assert m["refine_steps"] == 0 and m["config"]["overwrite"] is True
