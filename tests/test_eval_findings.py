"""bcjax.eval's display and options (issue 31): errors shown at a resolution that shows them, default output
folders named by the options, closed-loop-only flags refused without --closed-loop, joint panels with a
minimum height, and the GIF's overlay (scene geoms and the text on each frame).

None of these needs a trained policy: the metrics come from bcjax.eval.compute_metrics on arrays made here
with a known error, the overlay is checked on a bare MuJoCo scene and a synthetic image.
"""

import bcjax  # noqa: I001  (first: sets XLA_FLAGS before jax starts)

import dataclasses
import re

import mujoco
import numpy as np
import pytest

import bcjax.eval as ev
from bcjax._util.atomic import OutputError
from bcjax.eval import plots, render, render_worker, traj
from bcjax.robot.chain import QD_MAX


def synthetic_arrays(offset_m: float, n: int = 21) -> dict:
    """A straight 0.1 m path along x with x_pred offset by ``offset_m`` along y everywhere (a known error)."""
    t = np.linspace(0.0, 1.0, n)
    x_ref = np.stack([0.35 + 0.1 * t, np.zeros(n), np.full(n, 0.5)], axis=-1)
    x_pred = x_ref + np.array([0.0, offset_m, 0.0])
    q = np.tile(np.array([0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.8]), (n, 1)) + 0.2 * t[:, None]
    return {"t": t, "x_ref": x_ref, "x_pred": x_pred, "q_ref": q, "q_pred": q + 1e-4}


def metrics_of(arrays: dict) -> dict:
    m = ev.compute_metrics("square", arrays, ik_err=np.full(len(arrays["t"]), 2e-8))
    m["checkpoint"] = "runs/x"
    return m


# ---------------------------------------------------------------------------
# 1. Errors at a resolution that shows them


def test_summary_shows_a_micrometre_error_in_micrometres():
    """An open-loop error of exactly 0.5 um reads 0.50 um in the summary (not 0.000 mm), metrics stay in mm."""
    m = metrics_of(synthetic_arrays(0.5e-6))
    assert m["task_err_mean_mm"] == pytest.approx(5e-4, rel=1e-9)
    text = ev.summary(m)
    row = next(ln for ln in text.splitlines() if ln.startswith("open loop"))
    assert re.search(r"0\.50\s+0\.50\s+0\.50\s+µm$", row), row
    assert "0.000" not in row
    assert "IK ground truth max err 0.02 µm" in text


def test_summary_keeps_millimetres_for_errors_of_millimetres():
    """A 12.5 mm error reads 12.500 mm, with its unit on the row."""
    row = next(
        ln for ln in ev.summary(metrics_of(synthetic_arrays(12.5e-3))).splitlines() if ln.startswith("open loop")
    )
    assert re.search(r"12\.500\s+12\.500\s+12\.500\s+mm$", row), row


def test_summary_reads_the_velocity_limits_from_the_robot():
    """The joint velocity limits in the summary are the recorded qd_max (bcjax.robot.chain.QD_MAX), not a literal."""
    m = metrics_of(synthetic_arrays(1e-3))
    assert f"(limits {QD_MAX[0]:g} / {QD_MAX[-1]:g})" in ev.summary(m)
    m["qd_max_rad_s"] = [1.5] * 4 + [2.0] * 3
    assert "(limits 1.5 / 2)" in ev.summary(m)


@pytest.mark.parametrize(
    "v, text",
    [
        (0.1, "0.100 mm"),
        (25.0, "25.000 mm"),
        (0.0999, "99.90 µm"),
        (0.0032, "3.20 µm"),
        (0.0, "0.00 µm"),
        (float("nan"), "nan mm"),
    ],
)
def test_format_mm(v, text):
    """format_mm switches to micrometres below 0.1 mm."""
    assert plots.format_mm(v) == text


def test_task_error_figure_in_micrometres_for_a_refined_error():
    """The task-error panel of a 2 um error is drawn in um (curve at 2.0, label and title say um); a 5 mm one in mm."""
    a = synthetic_arrays(2e-6)
    fig = plots.task_error_figure(metrics_of(a), a)
    ax = fig.axes[0]
    assert ax.get_ylabel() == "task-space error [µm]"
    np.testing.assert_allclose(ax.lines[0].get_ydata(), 2.0, rtol=1e-9)
    assert "2.00 µm" in ax.get_title()
    a = synthetic_arrays(5e-3)
    fig = plots.task_error_figure(metrics_of(a), a)
    assert fig.axes[0].get_ylabel() == "task-space error [mm]"
    np.testing.assert_allclose(fig.axes[0].lines[0].get_ydata(), 5.0, rtol=1e-9)


def test_refined_open_loop_gets_its_own_micrometre_axis_beside_a_closed_loop_in_mm():
    """Closed loop 4 mm and open loop 2 um: the closed loop in mm on the left, the open loop in um on the right."""
    a = synthetic_arrays(2e-6)
    a["x_sim"] = a["x_ref"] + np.array([0.0, 0.0, 4e-3])
    m = metrics_of(a)
    m["sigma"] = 0.5
    fig = plots.task_error_figure(m, a)
    left, right = fig.axes
    assert left.get_ylabel() == "task-space error [mm]" and right.get_ylabel() == "open loop error [µm]"
    np.testing.assert_allclose(left.lines[0].get_ydata(), 4.0, rtol=1e-9)
    np.testing.assert_allclose(right.lines[0].get_ydata(), 2.0, rtol=1e-9)
    assert "open loop mean 2.00 µm" in left.get_title() and "mean 4.000 mm" in left.get_title()
    a = synthetic_arrays(3e-3)  # both in mm: one axis
    a["x_sim"] = a["x_ref"] + np.array([0.0, 0.0, 4e-3])
    assert len(plots.task_error_figure({**metrics_of(a), "sigma": 0.5}, a).axes) == 1


# ---------------------------------------------------------------------------
# 2. Default output folders name the options


@pytest.mark.parametrize(
    "kw, name",
    [
        ({}, "square"),
        ({"closed_loop": True}, "square-closed"),
        ({"closed_loop": True, "sigma": 0.5, "refine": 2}, "square-closed-sigma0.5-refine2"),
        (
            {"traj": "circle", "closed_loop": True, "feedback": True, "controller": "servo"},
            "circle-closed-servo-feedback",
        ),
        ({"refine": 0}, "square-refine0"),
        ({"adapt": 5.0}, "square-adapt5"),
        ({"traj": "freehand", "file": "/some/where/my path.csv"}, "freehand-my_path"),
    ],
)
def test_default_output_folder_names_the_options(kw, name):
    """<checkpoint>/eval/<name>/: runs of different --closed-loop, --sigma, --refine ... never share a folder."""
    cfg = ev.EvalConfig(checkpoint="runs/x", **kw)
    assert cfg.out_dir().as_posix() == f"runs/x/eval/{name}"
    assert dataclasses.replace(cfg, out="elsewhere").out_dir().as_posix() == "elsewhere"


def test_existing_result_is_refused_without_overwrite(tmp_path):
    """check_out refuses a folder holding metrics.json (naming it and --overwrite) and accepts it with overwrite."""
    from bcjax.eval.evaluation import check_out

    d = tmp_path / "eval" / "square"
    d.mkdir(parents=True)
    assert check_out(d) == d  # empty: fine
    (d / "metrics.json").write_text("{}")
    with pytest.raises(OutputError, match=rf"{re.escape(str(d))} already holds an evaluation.*--overwrite"):
        check_out(d)
    assert check_out(d, overwrite=True) == d
    assert (d / "metrics.json").read_text() == "{}"


# ---------------------------------------------------------------------------
# 3. Closed-loop-only flags need --closed-loop


@pytest.mark.parametrize(
    "argv, msg",
    [
        (["--sigma", "0.5"], "--sigma needs --closed-loop"),
        (["--settle", "1"], "--settle needs --closed-loop"),
        (["--controller", "servo"], "--controller needs --closed-loop"),
        (["--feedback"], "--feedback needs --closed-loop"),
        (["--sigma", "0.5", "--controller", "servo"], "--sigma, --controller need --closed-loop"),
        (["--closed-loop", "--gain", "5"], "--gain needs --feedback"),
        (["--closed-loop", "--lead", "0"], "--lead needs --feedback"),
    ],
)
def test_closed_loop_flags_without_closed_loop_exit_1(argv, msg, capsys):
    """A closed-loop option set without --closed-loop (or a feedback one without --feedback) exits 1 naming both flags."""
    with pytest.raises(SystemExit) as e:
        ev.parse_args(argv)
    assert e.value.code == 1
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and msg in err[0], err


@pytest.mark.parametrize(
    "argv",
    [
        ["--sigma", "0"],
        ["--settle", "0.2"],
        ["--controller", "impedance"],
        ["--closed-loop", "--sigma", "0.5", "--settle", "1", "--controller", "servo"],
        ["--closed-loop", "--feedback", "--gain", "5", "--lead", "0"],
    ],
)
def test_default_values_and_closed_loop_runs_are_accepted(argv):
    """A closed-loop option at its default value, or with --closed-loop (--feedback), is no error."""
    cfg = ev.parse_args(argv)
    assert cfg.sigma in (0.0, 0.5)


# ---------------------------------------------------------------------------
# 8. Joint panels and the GIF's overlay


def test_still_joint_panel_keeps_a_minimum_height():
    """q7 moving by 1e-7 rad of float noise gets a y-range of JOINT_MIN_SPAN_RAD centred on it, not 1e-7 rad; a
    joint that moves 0.2 rad keeps matplotlib's own range around its data."""
    a = synthetic_arrays(1e-3)
    rng = np.random.default_rng(0)
    a["q_ref"][:, 6] = 0.785
    a["q_pred"][:, 6] = 0.785 + 1e-7 * rng.standard_normal(len(a["t"]))
    fig = plots.joints_figure(metrics_of(a), a)
    lo, hi = fig.axes[6].get_ylim()
    assert hi - lo >= plots.JOINT_MIN_SPAN_RAD - 1e-12
    assert lo < 0.785 < hi and abs((lo + hi) / 2 - 0.785) < 1e-6
    lo, hi = fig.axes[0].get_ylim()  # q1 moves 0.2 rad: autoscaled around its data
    assert lo <= a["q_ref"][:, 0].min() and hi >= a["q_pred"][:, 0].max() and hi - lo < 0.3
    assert plots.joint_ylim(np.array([0.0, 0.1])) is None


def test_overlay_adds_the_path_the_trace_and_the_target_to_the_scene(mj_model):
    """add_overlay puts line geoms of the reference colour along x_ref, of the trace colour along the trace, and a
    sphere of the target colour at the target (no OpenGL needed)."""
    scn = mujoco.MjvScene(mj_model, 2000)
    x_ref = np.array([[0.3, 0.0, 0.5], [0.4, 0.0, 0.5], [0.4, 0.1, 0.5]])
    trace = np.array([[0.3, 0.01, 0.5], [0.35, 0.01, 0.5]])
    target = np.array([0.35, 0.0, 0.5])
    render_worker.add_overlay(scn, x_ref, trace, target)
    geoms = [scn.geoms[i] for i in range(scn.ngeom)]
    assert len(geoms) == 2 + 1 + 1

    def of(rgba):
        return [g for g in geoms if np.allclose(g.rgba, rgba)]

    ref, tr, tg = of(render_worker.REF_RGBA), of(render_worker.TRACE_RGBA), of(render_worker.TARGET_RGBA)
    assert len(ref) == 2 and len(tr) == 1 and len(tg) == 1
    assert all(g.type == mujoco.mjtGeom.mjGEOM_LINE for g in ref + tr) and tg[0].type == mujoco.mjtGeom.mjGEOM_SPHERE
    # A connector line starts at its first point and is as long as its segment.
    np.testing.assert_allclose(tr[0].pos, trace[0], atol=1e-12)
    assert tr[0].size[2] == pytest.approx(0.05, rel=1e-6)
    np.testing.assert_allclose(tg[0].pos, target, atol=1e-12)
    # A long trace is subsampled to at most MAX_SEGMENTS segments, and a full scene stops without error.
    scn2 = mujoco.MjvScene(mj_model, 50)
    render_worker.add_overlay(scn2, np.zeros((2, 3)) + [[0, 0, 0], [0, 0, 1]], np.cumsum(np.ones((5000, 3)), 0), target)
    assert scn2.ngeom == 50


def test_annotate_draws_the_error_text_in_the_corner():
    """annotate puts white text on a dark box in the top-left corner of the frame and leaves the rest alone."""
    img = np.full((240, 320, 3), 128, np.uint8)
    out = np.asarray(render_worker.annotate(img, [render_worker.error_text(1.25, 0.00321)]).convert("RGB"))
    assert out.shape == img.shape
    corner = out[:20, :200]
    assert (corner.max(-1) > 200).sum() > 30  # white text pixels
    assert (corner.max(-1) < 40).sum() > 500  # the dark box
    np.testing.assert_array_equal(out[40:], img[40:])
    np.testing.assert_array_equal(out[:, 250:], img[:, 250:])
    assert render_worker.error_text(1.25, 0.00321) == "t  1.25 s   error 0.00321 mm"
    assert render_worker.error_text(0.0, 123.4) == "t  0.00 s   error 123 mm"


def test_frame_targets_hold_the_last_point():
    """Each frame's target is x_ref interpolated at its time, and the last point after the path (settling)."""
    t = np.array([0.0, 1.0])
    x = np.array([[0.3, 0.0, 0.5], [0.5, 0.2, 0.5]])
    got = render.frame_targets(t, x, np.array([0.0, 0.5, 1.0, 1.5]))
    np.testing.assert_allclose(got, [[0.3, 0.0, 0.5], [0.4, 0.1, 0.5], [0.5, 0.2, 0.5], [0.5, 0.2, 0.5]], atol=1e-15)


def test_rendered_frames_show_the_trace_and_the_error():
    """Where OpenGL works (here EGL or OSMesa), the GIF's last frame has more pixels of the trace colour than its
    first (the trace grows), pixels of the reference colour, and the text box in its corner."""
    try:
        render.find_gl_backend()
    except render.RenderError as e:
        pytest.skip(str(e))
    import io

    from PIL import Image

    from bcjax.eval.evaluation import ground_truth

    robot = bcjax.load_panda()
    path = traj.square(center=(0.4, 0.0, 0.5), side=0.15, points_per_side=5, speed=0.1)
    x = np.asarray(path.x, np.float64)
    q, _ = ground_truth(robot, x)
    data = render.render_gif(
        {}, {"t": np.asarray(path.t, np.float64), "x_ref": x, "q_pred": q}, fps=1.0, size=(320, 240)
    )
    im = Image.open(io.BytesIO(data))
    frames = []
    for k in range(im.n_frames):
        im.seek(k)
        frames.append(np.asarray(im.convert("RGB"), np.float64))

    # The emissive overlay is lit too, so it shows brighter than its RGBA: classify by hue. Trace (0.1, 0.35, 0.9):
    # blue high, red low, green between; reference (0.85, 0.1, 0.1): red high, the others low.
    def trace_px(f):
        r, g, b = f[..., 0], f[..., 1], f[..., 2]
        return int(((b > 200) & (r < 110) & (g > 110) & (g < 220)).sum())

    def ref_px(f):
        r, g, b = f[..., 0], f[..., 1], f[..., 2]
        return int(((r > 200) & (g < 110) & (b < 110)).sum())

    first, last = trace_px(frames[0]), trace_px(frames[-1])
    assert last > first + 30, (first, last)
    assert ref_px(frames[0]) > 30
    corner = frames[-1][:12, :120].max(-1)
    assert (corner > 200).sum() > 10 and (corner < 40).sum() > 100


def test_view_figures_panel_shows_a_micrometre_error():
    """bcjax.view's figures panel shows a 3.2 um open-loop error as 0.0032 (mm), not 0.00; 12.5 mm stays 12.50."""
    from bcjax.view import replay

    md = replay.metrics_markdown(metrics_of(synthetic_arrays(3.2e-6)))
    assert "| open loop mean [mm] | 0.0032 |" in md, md
    md = replay.metrics_markdown(metrics_of(synthetic_arrays(12.5e-3)))
    assert "| open loop mean [mm] | 12.50 |" in md, md
