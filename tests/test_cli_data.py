"""python -m bcjax.data on bad input and faults: exit code, one line, the disk afterwards."""

import bcjax  # noqa: F401, I001  (first: sets XLA_FLAGS before jax starts)

import os
import subprocess
import sys

import pytest

import bcjax.data as bd


def run(argv, capsys):
    with pytest.raises(SystemExit) as e:
        bd.main(argv)
        raise SystemExit(0)
    err = capsys.readouterr().err
    code = e.value.code
    lines = [
        ln
        for ln in (err + "\n" + (code if isinstance(code, str) else "")).splitlines()
        if ln.strip() and not ln.startswith("ik:")
    ]
    return (1 if isinstance(code, str) else code), lines


@pytest.mark.parametrize(
    "argv, code, msg",
    [
        (["--x", "0.2,inf"], 1, "workspace --x range must be two finite numbers"),
        (["--x", "0.6,0.2"], 1, "LO < HI"),
        (["--n", "0"], 1, "error: --n must be a positive integer"),
        (["--tol", "-1"], 1, "error: --tol must be a finite number > 0"),
        (["--chunk", "0"], 1, "error: --chunk must be a positive integer"),
    ],
)
def test_bad_arguments(argv, code, msg, tmp_path, capsys):
    """Bad ranges, counts and tolerances are usage errors naming the flag; nothing is written."""
    got, err = run([*argv, "--out", str(tmp_path / "d.npz")], capsys)
    assert got == code and len(err) == 1 and msg in err[0], err
    assert os.listdir(tmp_path) == []


def test_bad_output_paths_are_refused_before_work(tmp_path, capsys):
    """An output under a file, an existing non-dataset file, or an unknown suffix is refused in one line, exit 1."""
    f = tmp_path / "notes.npz"
    f.write_text("not a dataset")
    for out, msg in (
        (f / "d.npz", "is a file, not a directory"),
        (f, "does not hold a bcjax dataset"),
        (tmp_path / "d.txt", "must end in .npz or .json"),
    ):
        code, err = run(["--n", "10", "--out", str(out)], capsys)
        assert code == 1 and len(err) == 1 and msg in err[0], err
    assert f.read_text() == "not a dataset" and os.listdir(tmp_path) == ["notes.npz"]


def test_unreachable_box_says_so(tmp_path, capsys):
    """A box outside the reach (--x 2,3) solves nothing: one line saying so, exit 1, nothing written."""
    code, err = run(["--n", "8", "--x", "2,3", "--out", str(tmp_path / "d.npz")], capsys)
    assert code == 1 and len(err) == 1 and "none of the 8 targets" in err[0]
    assert os.listdir(tmp_path) == []


def test_module_run_prints_no_runtime_warning(tmp_path):
    """`python -m bcjax.data --help` prints no RuntimeWarning about sys.modules (bcjax does not import bcjax.data eagerly)."""
    r = subprocess.run(
        [sys.executable, "-W", "default", "-m", "bcjax.data", "--help"],
        capture_output=True,
        text=True,
        check=False,
        timeout=120,
    )
    assert r.returncode == 0 and "RuntimeWarning" not in r.stderr, r.stderr


def test_inspect_reports_and_never_crashes(tmp_path, capsys):
    """`data inspect FILE` names out-of-limit labels by index, duplicates and a degenerate axis; a malformed
    file exits 1 with one line."""
    import json

    import numpy as np

    from bcjax.robot.chain import Q_READY, default_robot
    from bcjax.robot.kinematics import fk

    q = np.tile(Q_READY, (6, 1)) + np.linspace(0, 0.3, 6)[:, None] * np.array([1, 0, 1, 0, 1, 0, 1])
    x = np.array(fk(default_robot(), q.astype(np.float32)))
    x[:, 2] = 0.5  # planar (and the labels then disagree with fk: reported, not a crash)
    q[4, 6] = 4.69  # joint 7 outside its limit
    recs = [{"desired_end_effector_position": xi.tolist(), "joint_angles": qi.tolist()} for xi, qi in zip(x, q)]
    recs.append(dict(recs[1]))  # a duplicate
    path = tmp_path / "demo.json"
    path.write_text(json.dumps(recs))
    assert bd.main(["inspect", str(path)]) is None
    out = capsys.readouterr().out
    assert "7" in out and "4" in out and "z" in out
    bd.main(["inspect", str(path), "--json"])
    rep = json.loads(capsys.readouterr().out)
    assert rep["out_of_limits"]["count"] == 1 and rep["out_of_limits"]["first"][0] == 4
    assert "z" in str(rep["degenerate_axes"])
    bad = tmp_path / "bad.json"
    bad.write_text('[{"desired_end_effector_position": [0.4, 0, 0.5]}]')
    with pytest.raises(SystemExit) as e:
        bd.main(["inspect", str(bad)])
    assert isinstance(e.value.code, str) and "\n" not in e.value.code and "joint_angles" in e.value.code


def test_orientation_down_labels_hold_the_hand_down(tmp_path, capsys):
    """`data --orientation down` labels every kept target with the hand's z axis within 0.1 deg of -z."""
    import numpy as np

    from bcjax.ik_solver.solve import tool_tilt
    from bcjax.robot.chain import default_robot

    out = tmp_path / "down.npz"
    bd.main(["--n", "64", "--chunk", "64", "--continuity-pairs", "16", "--orientation", "down", "--out", str(out)])
    ds = bd.load_dataset(out)
    tilt = np.degrees(np.asarray(tool_tilt(default_robot(), ds.q, (0.0, 0.0, -1.0))))
    assert len(ds.x) >= 60 and tilt.max() <= 0.1


def test_build_off_a_terminal_draws_no_bar(tmp_path):
    """`python -m bcjax.data > log 2>&1` (stderr not a terminal) writes no progress bar, no carriage return:
    the summary lines alone; --verbose adds one debug line per IK chunk."""
    log = tmp_path / "log"
    argv = [sys.executable, "-m", "bcjax.data", "--n", "40", "--chunk", "10", "--continuity-pairs", "8"]
    with open(log, "w") as f:
        r = subprocess.run(
            [*argv, "--out", str(tmp_path / "d.npz")], stdout=f, stderr=subprocess.STDOUT, check=False, timeout=600
        )
    text = log.read_text()
    assert r.returncode == 0, text
    assert "\r" not in text and "%|" not in text and "chunk/s" not in text, text
    lines = text.splitlines()
    assert len(lines) <= 4 and lines[0].startswith("solved "), lines
    r = subprocess.run(
        [*argv, "--out", str(tmp_path / "e.npz"), "--verbose"], capture_output=True, text=True, check=False, timeout=600
    )
    assert r.returncode == 0, r.stderr
    chunks = [ln for ln in r.stderr.splitlines() if ln.startswith("bcjax.data: debug: ik chunk ")]
    assert [ln.split()[4].rstrip(":") for ln in chunks] == ["1/4", "2/4", "3/4", "4/4"], r.stderr
