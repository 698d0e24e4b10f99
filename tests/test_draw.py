"""Tests of bcjax.draw: the Freehand Drawer fed synthetic matplotlib events (Agg, no display)."""

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.backend_bases import CloseEvent, KeyEvent, MouseEvent  # noqa: E402

from bcjax import draw
from bcjax.eval import traj  # noqa: E402


@pytest.fixture
def drawer(tmp_path):
    """A Drawer on a fresh Agg figure (drawn once, so the equal-aspect layout is final), out=tmp/drawn.csv."""
    fig, ax = plt.subplots(figsize=(6, 7))
    d = draw.Drawer(fig, ax, z=0.45, out=tmp_path / "drawn.csv")
    fig.canvas.draw()
    yield d
    plt.close(fig)


def pixel(d, xy):
    """Whole display pixel nearest the data point xy, and the data point of that pixel [m].

    MouseEvent truncates positions to int pixels, so the expected data point is
    the pixel's, not xy itself.
    """
    px = np.round(d.ax.transData.transform(xy))
    return px, d.ax.transData.inverted().transform(px)


def mouse(d, name, px, button=1):
    """A MouseEvent at display pixel px (not dispatched)."""
    return MouseEvent(name, d.fig.canvas, px[0], px[1], button)


def stroke(d, xys, button=1):
    """Press at xys[0], drag through the rest, release at the last; returns the expected points (N, 2) [m]."""
    pts = [pixel(d, xy) for xy in xys]
    d.on_press(mouse(d, "button_press_event", pts[0][0], button))
    for px, _ in pts[1:]:
        d.on_motion(mouse(d, "motion_notify_event", px, button))
    d.on_release(mouse(d, "button_release_event", pts[-1][0], button))
    return np.array([xy for _, xy in pts])


def key(d, k):
    """Send key k to the drawer's key handler."""
    d.on_key(KeyEvent("key_press_event", d.fig.canvas, k))


def wiggle(n=25, x0=0.3, y0=-0.1):
    """n data points of a wavy stroke inside the default workspace [m]."""
    s = np.linspace(0, 1, n)
    return np.stack([x0 + 0.2 * s, y0 + 0.05 * np.sin(6 * s) + 0.1 * s], axis=-1)


def test_axes_cover_workspace(drawer):
    """The Axes span the default drawing box x 0.2..0.6, y -0.3..0.3 at equal aspect."""
    assert drawer.ax.get_xlim() == pytest.approx((0.2, 0.6))
    assert drawer.ax.get_ylim() == pytest.approx((-0.3, 0.3))
    assert drawer.ax.get_aspect() == 1.0


def test_stroke_saved_matches_data_coordinates(drawer, tmp_path):
    """Press, drag, release then save: the CSV holds the fed data points (1e-6 m) at z, header x,y,z."""
    want = stroke(drawer, wiggle())
    out = drawer.save(tmp_path / "s.csv")
    lines = out.read_text().splitlines()
    assert lines[0] == "x,y,z" and len(lines) == 1 + len(want)
    got = np.loadtxt(out, delimiter=",", skiprows=1)
    np.testing.assert_allclose(got[:, :2], want, atol=1e-6)
    np.testing.assert_allclose(got[:, 2], 0.45, atol=1e-12)
    # Pixel rounding keeps the points within a pixel (< 1 mm here) of what was aimed at.
    np.testing.assert_allclose(want, wiggle(), atol=1e-3)


def test_saved_drawing_loads_as_freehand(drawer, tmp_path):
    """The saved file loads with traj.load_freehand, keeping the drawn ends (1e-6 m)."""
    want = stroke(drawer, wiggle())
    tr = traj.load_freehand(drawer.save(tmp_path / "d.csv"), z=0.0)
    np.testing.assert_allclose(tr.x[[0, -1], :2], want[[0, -1]], atol=1e-6)
    np.testing.assert_allclose(tr.x[:, 2], 0.45, atol=1e-12)


def test_strokes_are_concatenated(drawer):
    """Two strokes join in drawing order into one path."""
    a = stroke(drawer, wiggle(10))
    b = stroke(drawer, wiggle(8, x0=0.25, y0=0.1))
    assert len(drawer.strokes) == 2
    np.testing.assert_allclose(drawer.points[:, :2], np.concatenate([a, b]), atol=1e-12)


def test_motion_outside_axes_and_other_buttons_ignored(drawer):
    """Drags leaving the Axes, right-button strokes and motion without a press add no points."""
    drawer.on_motion(mouse(drawer, "motion_notify_event", pixel(drawer, (0.4, 0.0))[0]))
    stroke(drawer, wiggle(5), button=3)
    assert len(drawer.points) == 0
    want = stroke(drawer, wiggle(6))
    outside = drawer.ax.bbox.x1 + 20, drawer.ax.bbox.y1 + 20
    drawer.on_press(mouse(drawer, "button_press_event", outside))
    assert len(drawer.strokes) == 1
    drawer.on_press(mouse(drawer, "button_press_event", pixel(drawer, (0.5, 0.2))[0]))
    drawer.on_motion(mouse(drawer, "motion_notify_event", outside))
    drawer.on_release(mouse(drawer, "button_release_event", outside))
    assert len(drawer.strokes) == 2 and len(drawer.strokes[1]) == 1
    np.testing.assert_allclose(drawer.points[:6, :2], want, atol=1e-12)


def test_clear_key_and_undo_key(drawer):
    """'u' drops the last stroke; 'c' drops them all, with their lines."""
    a = stroke(drawer, wiggle(7))
    stroke(drawer, wiggle(5, y0=0.1))
    assert len(drawer.ax.lines) == 2
    key(drawer, "u")
    np.testing.assert_allclose(drawer.points[:, :2], a, atol=1e-12)
    assert len(drawer.ax.lines) == 1
    key(drawer, "c")
    assert drawer.points.shape == (0, 3) and drawer.strokes == [] and len(drawer.ax.lines) == 0


def test_live_drawing_shows_stroke(tmp_path):
    """With live redraws the stroke's line holds the drawn points and the figure renders; Agg is not live by default."""
    fig, ax = plt.subplots()
    assert not draw.Drawer(fig, ax, connect=False).live
    d = draw.Drawer(fig, ax, live=True)
    fig.canvas.draw()
    want = stroke(d, wiggle(6))
    np.testing.assert_allclose(np.stack(d.ax.lines[-1].get_data(), axis=-1), want, atol=1e-12)
    assert "6 points" in d.status
    assert np.asarray(fig.canvas.buffer_rgba()).shape[2] == 4
    plt.close(fig)


def test_save_key_writes_out(drawer):
    """'s' saves to the drawer's out file."""
    want = stroke(drawer, wiggle())
    key(drawer, "s")
    assert drawer.saved_path == drawer.out and not drawer.dirty
    np.testing.assert_allclose(traj.read_points(drawer.out)[:, :2], want, atol=1e-6)


def test_close_saves_through_canvas_callbacks(drawer):
    """Events dispatched through the canvas reach the drawer, and closing the window saves."""
    canvas = drawer.fig.canvas
    pts = [pixel(drawer, xy) for xy in wiggle(9)]
    canvas.callbacks.process("button_press_event", mouse(drawer, "button_press_event", pts[0][0]))
    for px, _ in pts[1:]:
        canvas.callbacks.process("motion_notify_event", mouse(drawer, "motion_notify_event", px))
    canvas.callbacks.process("button_release_event", mouse(drawer, "button_release_event", pts[-1][0]))
    assert not drawer.out.exists()
    canvas.callbacks.process("close_event", CloseEvent("close_event", canvas))
    np.testing.assert_allclose(traj.read_points(drawer.out)[:, :2], [xy for _, xy in pts], atol=1e-6)


def test_save_needs_two_points(drawer, tmp_path):
    """Saving fewer than 2 points (or one point twice) raises ValueError and writes nothing."""
    out = tmp_path / "few.csv"
    with pytest.raises(ValueError, match=r"drew 0 point\(s\), need at least 2"):
        drawer.save(out)
    stroke(drawer, [(0.4, 0.0)])  # a click: one point
    with pytest.raises(ValueError, match=r"drew 1 point\(s\)"):
        drawer.save(out)
    stroke(drawer, [(0.4, 0.0)])
    with pytest.raises(ValueError, match="same place"):
        drawer.save(out)
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_failed_save_keeps_previous_file(drawer):
    """A save that fails (nothing drawn after 'c') leaves the last saved file untouched; 's' reports it."""
    stroke(drawer, wiggle())
    key(drawer, "s")
    before = drawer.out.read_text()
    key(drawer, "c")
    key(drawer, "s")
    assert drawer.out.read_text() == before
    assert "need at least 2" in drawer.status and drawer.dirty
    assert [p.name for p in drawer.out.parent.iterdir()] == [drawer.out.name]


def test_points_clipped_to_limits(tmp_path):
    """With custom limits the axes take them and no saved point leaves them."""
    fig, ax = plt.subplots()
    d = draw.Drawer(fig, ax, xlim=(0.3, 0.5), ylim=(-0.1, 0.1), z=0.6)
    fig.canvas.draw()
    s = np.linspace(0, 1, 30)
    stroke(d, np.stack([0.301 + 0.198 * s, -0.099 + 0.198 * s**2], axis=-1))  # edge to edge
    assert d.ax.get_xlim() == pytest.approx((0.3, 0.5)) and d.ax.get_ylim() == pytest.approx((-0.1, 0.1))
    p = traj.read_points(d.save(tmp_path / "c.csv"))
    assert np.all((p[:, 0] >= 0.3) & (p[:, 0] <= 0.5) & (p[:, 1] >= -0.1) & (p[:, 1] <= 0.1))
    np.testing.assert_allclose(p[:, 2], 0.6, atol=1e-12)
    plt.close(fig)


def test_parse_args_negative_limits():
    """--ylim -0.3,0.3 (space-separated, negative) parses; bad limits are rejected."""
    a = draw.parse_args(["--out", "f.csv", "--xlim", "0.25,0.55", "--ylim", "-0.2,0.2", "--z", "0.45"])
    assert (a.out, a.xlim, a.ylim, a.z) == ("f.csv", (0.25, 0.55), (-0.2, 0.2), 0.45)
    assert draw.parse_args(["--out", "f.csv"]).ylim == (-0.3, 0.3)
    with pytest.raises(SystemExit):
        draw.parse_args(["--out", "f.csv", "--xlim", "0.6,0.2"])


def test_main_without_display_fails_clearly(tmp_path, capsys):
    """On a non-interactive backend main returns 2, says why, and writes nothing."""
    assert draw.main(["--out", str(tmp_path / "x.csv")]) == 2
    assert "cannot open a window" in capsys.readouterr().err
    assert not (tmp_path / "x.csv").exists()
