"""python -m bcjax.eval on bad input and faults, and its circle and random paths through the command line."""

import bcjax  # noqa: F401, I001  (first: sets XLA_FLAGS before jax starts)

import json
import os

import numpy as np
import pytest

import bcjax.eval as ev
from bcjax.model.checkpoint import Policy
from bcjax.data.builder import DataConfig, build
from bcjax.train.config import TrainConfig
from bcjax.train.loop import train


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    """A small trained checkpoint (workspace data, 32x32 net, 200 epochs)."""
    ds, _ = build(DataConfig(n=256, chunk=256, continuity_pairs=8), progress=False)
    out = tmp_path_factory.mktemp("ck") / "run"
    train(TrainConfig(out=str(out), epochs=200, hidden=(32, 32)), ds=ds)
    return out


def run(argv, capsys):
    with pytest.raises(SystemExit) as e:
        ev.main(argv)
        raise SystemExit(0)
    cap = capsys.readouterr()
    code = e.value.code
    lines = [ln for ln in (cap.err + "\n" + (code if isinstance(code, str) else "")).splitlines() if ln.strip()]
    return (1 if isinstance(code, str) else code), lines, cap.out


def test_out_is_a_file_is_refused_before_work(ckpt, tmp_path, capsys):
    """--out pointing at an existing file exits 1 with one line before any work; the file is intact."""
    f = tmp_path / "f"
    f.write_text("keep")
    code, err, _ = run(["--checkpoint", str(ckpt), "--out", str(f), "--points", "5"], capsys)
    assert code == 1 and len(err) == 1 and "is an existing file" in err[0]
    assert f.read_text() == "keep"


def test_out_holding_something_else_is_refused(ckpt, tmp_path, capsys):
    """--out at a directory of other files is refused, naming it, and left as it was."""
    d = tmp_path / "d"
    d.mkdir()
    (d / "mine.txt").write_text("x")
    code, err, _ = run(["--checkpoint", str(ckpt), "--out", str(d), "--points", "5"], capsys)
    assert code == 1 and "does not hold a bcjax eval output" in err[0] and os.listdir(d) == ["mine.txt"]


@pytest.mark.parametrize(
    "argv, msg",
    [
        (["--settle", "1e9"], "settle must be at most 60"),
        (["--controller", "pid"], "invalid choice: 'pid'"),
        (["--closed-loop", "--feedback", "--gain", "nan"], "gain must be a finite"),
        (["--closed-loop", "--feedback", "--gain", "-1"], "gain must be a finite"),
        (["--closed-loop", "--feedback", "--lead", "-0.1"], "lead must be a finite"),
        (["--feedback"], "--feedback needs --closed-loop"),
        (["--sigma", "0.5"], "--sigma needs --closed-loop"),
        (["--adapt", "-1"], "adapt must be a number of seconds"),
        (["--adapt"], "expected one argument"),
        (["--render-size", "10,10"], "must be W,H in 16..4096"),
        (["--points", "0"], "points must be a positive integer"),
        (["--sigma", "nan"], "sigma must be a finite number >= 0"),
    ],
)
def test_nonsense_arguments(argv, msg, tmp_path, capsys):
    """Values that mean nonsense are errors (exit 1, one line) before any work."""
    code, err, _ = run([*argv, "--out", str(tmp_path / "o")], capsys)
    assert code == 1 and len(err) == 1 and msg in err[0]
    assert not (tmp_path / "o").exists()


def test_non_finite_figures_exit_1_and_write_nothing(ckpt, tmp_path):
    """A policy whose output is NaN makes the run fail with a one-line error and writes nothing."""
    pi = bcjax.load_policy(ckpt)
    bad = {**pi.params, "norm": pi.params["norm"].replace(q_mean=np.full((7,), np.nan))}
    cfg = ev.EvalConfig(checkpoint=str(ckpt), out=str(tmp_path / "o"), points=5, plots=False)
    with pytest.raises(ev.NonFiniteError, match="not finite"):
        ev.run(cfg, policy=Policy(bad, pi.config, pi.meta, pi.path))
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("kind", ["circle", "random"])
def test_circle_and_random_through_the_cli(kind, ckpt, tmp_path, capsys):
    """--traj circle and --traj random write metrics.json and trajectory.npz with the contract's keys."""
    out = tmp_path / kind
    code, _, stdout = run(
        ["--traj", kind, "--points", "64", "--checkpoint", str(ckpt), "--out", str(out), "--no-plots"], capsys
    )
    assert code == 0 and f"wrote {out}/" in stdout
    m = json.loads((out / "metrics.json").read_text())
    assert m["traj"] == kind and m["n_points"] == 64
    for k in ("joint_mse", "task_err_mean_mm", "task_err_median_mm", "task_err_max_mm", "max_joint_step_rad"):
        assert np.isfinite(m[k]), k
    with np.load(out / "trajectory.npz") as a:
        assert a["x_ref"].shape == (64, 3) and a["q_pred"].shape == (64, 7)


def test_refine_brings_the_policy_to_ik_precision(ckpt, tmp_path, capsys):
    """--refine 2 puts the square's open-loop error under 0.01 mm median and 0.1 mm max; load_policy(refine=2) agrees;
    the summary shows that error in micrometres, non-zero (not 0.000 mm)."""
    out = tmp_path / "r"
    code, _, stdout = run(["--checkpoint", str(ckpt), "--out", str(out), "--refine", "2", "--no-plots"], capsys)
    m = json.loads((out / "metrics.json").read_text())
    assert code == 0 and m["refine_steps"] == 2
    assert m["task_err_median_mm"] < 0.01 and m["task_err_max_mm"] < 0.1, m
    row = next(ln for ln in stdout.splitlines() if ln.startswith("open loop"))
    shown = [float(v) for v in row.split()[-4:-1]]
    assert row.endswith("µm") and shown[0] > 0, row
    np.testing.assert_allclose(shown, [m[f"task_err_{k}_mm"] * 1e3 for k in ("mean", "median", "max")], atol=0.006)
    pi = bcjax.load_policy(ckpt, refine=2)
    with np.load(out / "trajectory.npz") as a:
        np.testing.assert_allclose(np.asarray(pi(a["x_ref"])), a["q_pred"], atol=1e-5)


def test_closed_loop_feedback_and_adaptation(ckpt, tmp_path, capsys):
    """--closed-loop --feedback reports the runs with and without feedback and the noise floor; --adapt writes
    its curve and an adapted checkpoint beside the outputs, leaving the source checkpoint untouched."""
    before = {p.name: p.read_bytes() for p in ckpt.iterdir()}
    out = tmp_path / "fb"
    code, _, _ = run(
        [
            "--checkpoint",
            str(ckpt),
            "--out",
            str(out),
            "--points",
            "20",
            "--closed-loop",
            "--feedback",
            "--sigma",
            "0",
            "--adapt",
            "2",
        ],
        capsys,
    )
    assert code == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["controller"] == "impedance" and m["feedback_gain"] == 100.0 and m["feedback_lead_s"] == 0.03
    for k in ("sim_err_mean_mm", "sim_nofb_err_mean_mm", "sim_floor_mean_mm"):
        assert np.isfinite(m[k]), k
    assert m["sim_floor_mean_mm"] < 0.3  # exact IK commands under the impedance law, no noise
    assert m["sim_err_mean_mm"] < m["sim_nofb_err_mean_mm"]  # feedback removes the policy's own error
    curve = m["adapt_curve"]
    assert curve and curve[-1]["s"] <= 2.5 and min(c["task_err_mean_mm"] for c in curve) <= curve[0]["task_err_mean_mm"]
    assert (out / "adapt.png").is_file() and bcjax.load_policy(out / "adapted")
    with np.load(out / "trajectory.npz") as a:
        assert {"x_sim", "x_sim_nofb"} <= set(a.files)
    assert {p.name: p.read_bytes() for p in ckpt.iterdir()} == before
