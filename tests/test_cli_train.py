"""python -m bcjax.train on bad input and faults: exit code, one line of output, and the disk afterwards.

A tiny dataset (fk of random in-limit joints) and a tiny network keep each run to
one shared compile (the training chunk is cached by program options and shapes).
"""

import bcjax  # noqa: I001  (first: sets XLA_FLAGS before jax starts)

import json
import os
import signal

import numpy as np
import pytest

import bcjax.train as bt
import bcjax.robot.workspace
from bcjax._util import atomic
from bcjax.model import checkpoint
from bcjax.robot.chain import default_robot, sample_q
from bcjax.robot.kinematics import fk

N, EPOCHS, EVERY = 64, 20, 10
TINY = ["--hidden", "8", "--epochs", str(EPOCHS), "--log-every", str(EVERY)]


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """A 64-sample NPZ dataset: fk of random in-limit configurations."""
    import jax

    robot = default_robot()
    q = np.asarray(sample_q(robot, jax.random.PRNGKey(3), (N,)))
    x = np.asarray(fk(robot, q))
    path = tmp_path_factory.mktemp("data") / "d.npz"
    atomic.write_npz(path, x=x, q=q)
    return path


def _note(line: str) -> bool:
    """A log record at INFO (``bcjax.train: data: ...``, a note on the file's format): not a warning, an
    error, a debug line or the interrupt's message."""
    rest = line.removeprefix("bcjax.train: ")
    return rest != line and not rest.startswith(("warning:", "error:", "debug:", "interrupted"))


def run(argv, capsys):
    """(exit code, stderr lines, stdout) of bcjax.train.main(argv); the notes logged at INFO (the
    data preparation's ``bcjax.train: data: ...``, one per finding) are left out of the stderr lines."""
    with pytest.raises(SystemExit) as e:
        bt.main(argv)
        raise SystemExit(0)
    cap = capsys.readouterr()
    code = e.value.code
    msg = code if isinstance(code, str) else ""
    if isinstance(code, str):
        code = 1
    lines = [ln for ln in (cap.err + "\n" + msg).splitlines() if ln.strip() and not _note(ln)]
    return code, lines, cap.out


def test_out_is_a_foreign_directory_is_refused(data, tmp_path, capsys):
    """--out pointing at a directory that holds something else is refused before any work; nothing is touched."""
    d = tmp_path / "mine"
    d.mkdir()
    (d / "notes.txt").write_text("precious")
    code, err, _ = run(["--data", str(data), "--out", str(d), *TINY], capsys)
    assert code == 1 and len(err) == 1 and "does not hold a bcjax checkpoint" in err[0] and str(d) in err[0]
    assert os.listdir(d) == ["notes.txt"] and (d / "notes.txt").read_text() == "precious"
    assert sorted(os.listdir(tmp_path)) == ["mine"]


def test_out_is_a_file_or_under_a_file_is_refused(data, tmp_path, capsys):
    """--out at an existing file, or under one, is refused before any work; the file is intact."""
    f = tmp_path / "f.txt"
    f.write_text("keep")
    for out, what in ((f, "is an existing file"), (f / "run", "is a file, not a directory")):
        code, err, _ = run(["--data", str(data), "--out", str(out), *TINY], capsys)
        assert code == 1 and len(err) == 1 and what in err[0], err
    assert f.read_text() == "keep" and sorted(os.listdir(tmp_path)) == ["f.txt"]


@pytest.mark.parametrize(
    "argv, msg",
    [
        (["--lr", "nan"], "--lr must be a finite number > 0"),
        (["--lr=-1e-3"], "--lr must be a finite number > 0"),
        (["--lr", "-1e-3"], "--lr must be a finite number > 0"),
        (["--b1", "2"], "--b1 must be in [0, 1)"),
        (["--eps", "-1"], "--eps must be a finite number > 0"),
        (["--batch-size", "-5"], "--batch-size must be >= 0"),
        (["--sde-every", "0"], "--sde-every must be a positive integer"),
        (["--lam", "1", "--horizon", "0"], "--horizon must be a positive integer"),
        (["--sigma", "-1"], "--sigma must be a finite number >= 0"),
        (["--epochs", "x"], "--epochs expects an int"),
        (["--save-every-frac", "2"], "--save-every-frac must be in [0, 1]"),
        (["--sde-start", "-1"], "--sde-start must be >= 0, got -1"),
        (["--sde-samples", "0"], "--sde-samples must be a positive integer"),
        (["--sde-smooth", "1"], "--sde-smooth regularises the SDE term's postures: it needs --lam > 0"),
    ],
)
def test_nonsense_arguments_are_usage_errors(argv, msg, tmp_path, capsys):
    """Arguments that mean nonsense exit 1 with one line naming the flag (not the config field), before any work."""
    code, err, _ = run(["--out", str(tmp_path / "r"), *argv], capsys)
    assert code == 1 and len(err) == 1 and msg in err[0], err
    assert os.listdir(tmp_path) == []


def test_divergence_stops_with_the_epoch_and_saves_nothing(data, tmp_path, capsys):
    """--lr 1e30 --lr-schedule constant diverges: exit 1, one line naming the epoch, no checkpoint written."""
    out = tmp_path / "r"
    code, err, stdout = run(
        [
            "--data",
            str(data),
            "--out",
            str(out),
            *TINY,
            "--lr",
            "1e30",
            "--lr-schedule",
            "constant",
            "--b1",
            "0",
            "--b2",
            "0",
        ],
        capsys,
    )
    assert code == 1 and len(err) == 1 and "non-finite at epoch" in err[0] and "nothing was saved" in err[0]
    assert "training complete" not in stdout
    assert not out.exists()


def test_float32_overflow_in_the_data_is_named(tmp_path, capsys):
    """A value finite in float64 but beyond float32 (1e39) is refused naming the entry, exit 1."""
    recs = [{"desired_end_effector_position": [0.4, 0.0, 0.5], "joint_angles": [0.0] * 7} for _ in range(4)]
    recs[2]["joint_angles"][3] = 1e39
    path = tmp_path / "d.json"
    path.write_text(json.dumps(recs))
    code, err, _ = run(["--data", str(path), "--out", str(tmp_path / "r"), *TINY], capsys)
    assert code == 1 and len(err) == 1 and "entry 2" in err[0] and "overflows float32" in err[0]


def test_one_entry_dataset(tmp_path, capsys):
    """A one-entry dataset is refused with a sentence, not a ZeroDivisionError."""
    path = tmp_path / "d.json"
    path.write_text(json.dumps([{"desired_end_effector_position": [0.4, 0, 0.5], "joint_angles": [0.0] * 7}]))
    code, err, _ = run(["--data", str(path), "--out", str(tmp_path / "r"), *TINY], capsys)
    assert code == 1 and len(err) == 1 and "needs at least 2" in err[0]


def test_epochs_not_a_multiple_of_log_every(data, tmp_path, capsys):
    """--epochs 15 --log-every 10 trains exactly 15 epochs."""
    out = tmp_path / "r"
    code, _, stdout = run(
        ["--data", str(data), "--out", str(out), "--hidden", "8", "--epochs", "15", "--log-every", "10"], capsys
    )
    assert code == 0 and "Model training complete and saved." in stdout
    assert json.loads((out / "meta.json").read_text())["epochs_done"] == 15


def test_paper_log_lines(data, tmp_path, capsys):
    """The log has `Epoch 0, Loss: L` ... every 100 epochs with the loss in full precision, as the paper prints it."""
    _, _, stdout = run(
        ["--data", str(data), "--out", str(tmp_path / "r"), "--hidden", "8", "--epochs", "300", "--log-every", "100"],
        capsys,
    )
    lines = [ln for ln in stdout.splitlines() if ln.startswith("Epoch ")]
    assert [ln.split(",")[0] for ln in lines] == ["Epoch 0", "Epoch 100", "Epoch 200"]
    loss = lines[-1].split("Loss: ")[1].split()[0]
    assert float(loss) > 0 and len(loss.split(".")[1]) > 8  # repr of a float: full precision
    assert stdout.splitlines()[-1] == "Model training complete and saved."


def test_ctrl_c_saves_and_resume_is_bitwise(data, tmp_path, capsys, monkeypatch):
    """Ctrl-C saves the state after the running chunk, exits 130 with how to --resume; the resumed run equals an uninterrupted one."""
    out, ref = tmp_path / "r", tmp_path / "ref"
    code, _, _ = run(["--data", str(data), "--out", str(ref), *TINY, "--lr-schedule", "constant"], capsys)
    assert code == 0
    real = bt.PaperLog.__call__

    def interrupt_once(self, info):
        real(self, info)
        if info["epoch"] == EVERY:
            signal.raise_signal(signal.SIGINT)

    monkeypatch.setattr(bt.PaperLog, "__call__", interrupt_once)
    code, err, _ = run(["--data", str(data), "--out", str(out), *TINY, "--lr-schedule", "constant"], capsys)
    assert code == 130 and len(err) == 1 and "--resume" in err[0] and f"epoch {EVERY}" in err[0]
    assert json.loads((out / "meta.json").read_text())["epochs_done"] == EVERY
    monkeypatch.setattr(bt.PaperLog, "__call__", real)
    code, _, _ = run(["--data", str(data), "--out", str(out), *TINY, "--lr-schedule", "constant", "--resume"], capsys)
    assert code == 0
    a, b = checkpoint.load_params(out)[0], checkpoint.load_params(ref)[0]
    for k in ("fc0", "out"):
        np.testing.assert_array_equal(np.asarray(a["net"][k]["kernel"]), np.asarray(b["net"][k]["kernel"]))


def test_periodic_checkpoints(data, tmp_path):
    """With save_every_frac 0.5 a complete checkpoint exists at the run's midpoint, before it ends."""
    seen = []
    cfg = bt.TrainConfig(
        data=str(data),
        out=str(tmp_path / "r"),
        hidden=(8,),
        epochs=EPOCHS,
        log_every=EVERY // 2,
        save_every_frac=0.5,
        save_every_s=0,
    )

    def look(info):
        if checkpoint.is_checkpoint(cfg.out):
            seen.append((info["epoch"], json.loads((tmp_path / "r" / "meta.json").read_text())["epochs_done"]))

    bt.train(cfg, progress_fn=look)
    assert seen and seen[0][1] == EPOCHS // 2 and all(not p.name.startswith(".") for p in tmp_path.iterdir())


def test_edited_config_is_refused(data, tmp_path, capsys):
    """A config.json edited to another network size: load_policy refuses it and --resume says why in one line."""
    out = tmp_path / "r"
    assert run(["--data", str(data), "--out", str(out), *TINY], capsys)[0] == 0
    cfg = json.loads((out / "config.json").read_text())
    cfg["hidden"] = [16]
    (out / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(checkpoint.CheckpointError, match=r"config.json says hidden \[16\]"):
        bcjax.load_policy(out)
    code, err, _ = run(["--data", str(data), "--out", str(out), *TINY, "--epochs", "30", "--resume"], capsys)
    assert code == 1 and len(err) == 1 and "hidden" in err[0]


def test_non_finite_parameters_are_refused(data, tmp_path, capsys):
    """A checkpoint whose parameters hold NaN is refused by load_policy, naming the layer."""
    out = tmp_path / "r"
    assert run(["--data", str(data), "--out", str(out), *TINY], capsys)[0] == 0
    params, cfg, meta = checkpoint.load_params(out)
    params["net"]["fc0"]["bias"] = params["net"]["fc0"]["bias"].at[0].set(np.nan)
    checkpoint.save(out, params, {}, cfg, meta)
    with pytest.raises(checkpoint.CheckpointError, match="non-finite parameters.*fc0"):
        bcjax.load_policy(out)


def test_planar_data_warns_and_stays_sane_off_the_plane(tmp_path, capsys):
    """All z equal: training warns that the policy knows only that plane, and 1 mm above it the error stays small."""
    from bcjax.data.builder import DataConfig, build

    ds, _ = build(
        DataConfig(
            n=200, seed=1, chunk=200, continuity_pairs=8, workspace=bcjax.robot.workspace.Workspace(z=(0.5, 0.5 + 1e-9))
        ),
        progress=False,
    )
    path = tmp_path / "plane.npz"
    atomic.write_npz(path, x=ds.x, q=ds.q)
    out = tmp_path / "r"
    code, err, _ = run(["--data", str(path), "--out", str(out), "--hidden", "32,32", "--epochs", "300"], capsys)
    assert code == 0 and any("only knows that plane" in ln and "z = 0.5" in ln for ln in err)
    pi, robot = bcjax.load_policy(out), default_robot()
    x = ds.x[:50]
    on = np.linalg.norm(np.asarray(fk(robot, pi(x))) - x, axis=-1)
    off = np.linalg.norm(np.asarray(fk(robot, pi(x + [0, 0, 1e-3]))) - (x + [0, 0, 1e-3]), axis=-1)
    assert float(np.median(off)) < float(np.median(on)) + 3e-3, (np.median(on), np.median(off))


def test_seeds_train_many_models_at_once(data, tmp_path, capsys):
    """--seeds 3 trains seeds 5, 6, 7 in one program and saves each as a loadable checkpoint OUT/seed_S."""
    out = tmp_path / "sweep"
    code, _, stdout = run(["--data", str(data), "--out", str(out), *TINY, "--seeds", "3", "--seed", "5"], capsys)
    assert code == 0 and "3 models" in stdout
    assert sorted(p.name for p in out.iterdir()) == ["seed_5", "seed_6", "seed_7"]
    qs = [np.asarray(bcjax.load_policy(out / f"seed_{s}")(np.array([0.4, 0.0, 0.5]))) for s in (5, 6, 7)]
    assert not np.allclose(qs[0], qs[1])


def test_log_off_a_terminal_is_one_line_per_logged_epoch(data, tmp_path):
    """`python -m bcjax.train > log 2>&1` (stderr not a terminal) writes no progress bar and no carriage
    return: the Epoch lines, one per 100 epochs, and a few lines more."""
    import subprocess
    import sys

    log = tmp_path / "log"
    with open(log, "w") as f:
        r = subprocess.run(
            [
                sys.executable,
                "-m",
                "bcjax.train",
                "--data",
                str(data),
                "--out",
                str(tmp_path / "r"),
                "--hidden",
                "8",
                "--epochs",
                "500",
                "--log-every",
                "100",
            ],
            stdout=f,
            stderr=subprocess.STDOUT,
            check=False,
            timeout=600,
        )
    text = log.read_text()
    assert r.returncode == 0, text
    assert "\r" not in text and "ep/s" not in text and "%|" not in text, text  # tqdm's bar: "train:  40%|###"
    lines = text.splitlines()
    assert [ln.split(",")[0] for ln in lines if ln.startswith("Epoch ")] == [f"Epoch {e}" for e in range(0, 500, 100)]
    assert len(lines) <= 500 // 100 + 6, lines  # + the data notes, the time, the metrics, the last line


def test_quiet_and_verbose(data, tmp_path, capsys):
    """--quiet leaves the data notes (INFO) out of stderr; the default shows them; --verbose adds one debug
    line per chunk; the Epoch lines (stdout) are there in each."""
    outs = {}
    for flag in ("--quiet", None, "--verbose"):
        argv = ["--data", str(data), "--out", str(tmp_path / str(flag)), *TINY, *([flag] if flag else [])]
        with pytest.raises(SystemExit) as e:
            bt.main(argv)
            raise SystemExit(0)
        assert e.value.code == 0
        outs[flag] = capsys.readouterr()
    assert all("Epoch 0, Loss: " in o.out for o in outs.values())
    notes = {k: [ln for ln in o.err.splitlines() if ln.startswith("bcjax.train: data: ")] for k, o in outs.items()}
    assert notes["--quiet"] == [] and notes[None] and notes["--verbose"] == notes[None]
    debug = [ln for ln in outs["--verbose"].err.splitlines() if ln.startswith("bcjax.train: debug: epoch ")]
    assert [ln.split(":")[2].split()[1] for ln in debug] == [f"{EVERY}/{EPOCHS}", f"{EPOCHS}/{EPOCHS}"], debug
    assert not any("debug:" in ln for ln in outs[None].err.splitlines())
