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
    lines = [ln for ln in (err + "\n" + (code if isinstance(code, str) else "")).splitlines()
             if ln.strip() and not ln.startswith("ik:")]
    return (1 if isinstance(code, str) else code), lines


@pytest.mark.parametrize("argv, code, msg", [
    (["--x", "0.2,inf"], 2, "workspace x range must be two finite numbers"),
    (["--x", "0.6,0.2"], 2, "LO < HI"),
    (["--n", "0"], 2, "n must be a positive integer"),
    (["--tol", "-1"], 2, "tol must be a finite number > 0"),
])
def test_bad_arguments(argv, code, msg, tmp_path, capsys):
    """Bad ranges, counts and tolerances are usage errors naming the argument; nothing is written."""
    got, err = run([*argv, "--out", str(tmp_path / "d.npz")], capsys)
    assert got == code and len(err) == 1 and msg in err[0], err
    assert os.listdir(tmp_path) == []


def test_bad_output_paths_are_refused_before_work(tmp_path, capsys):
    """An output under a file, an existing non-dataset file, or an unknown suffix is refused in one line, exit 1."""
    f = tmp_path / "notes.npz"
    f.write_text("not a dataset")
    for out, msg in ((f / "d.npz", "is a file, not a directory"), (f, "does not hold a bcjax dataset"),
                     (tmp_path / "d.txt", "must end in .npz or .json")):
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
    r = subprocess.run([sys.executable, "-W", "default", "-m", "bcjax.data", "--help"], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0 and "RuntimeWarning" not in r.stderr, r.stderr
