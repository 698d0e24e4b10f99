"""Real faults on the command lines: a second writer, SIGTERM, SIGKILL, a stale lock (bcjax._util.lock).

Real subprocesses and real signals (os.kill) on one tiny dataset, itself written by ``python -m
bcjax.data`` while a second writer of the same file is refused.
"""

import bcjax  # noqa: I001  (first: sets XLA_FLAGS before jax starts)

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

import bcjax.train as bt
from bcjax._util.lock import lock_path
from bcjax.model import checkpoint

PY = [sys.executable, "-m"]
#: The default recipe (cosine schedule, minibatches, the task loss) on a tiny network.
TINY = ["--hidden", "8", "--epochs", "2000", "--log-every", "100"]
#: How long a SIGTERM may take to be answered here: 5 s is the aim (docker stop's 10 s less a margin);
#: this shared, loaded CPU gets some slack.
ANSWER_S = 8.0


class Proc:
    """A command line started in the background, its stdout and stderr lines read as they come."""

    def __init__(self, args, cwd=None):
        self.p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=cwd)
        self.lines: queue.Queue = queue.Queue()
        self.out, self.err = [], []
        for stream, keep in ((self.p.stdout, self.out), (self.p.stderr, self.err)):
            threading.Thread(target=self._read, args=(stream, keep), daemon=True).start()

    def _read(self, stream, keep):
        for line in stream:
            keep.append(line.rstrip("\n"))
            self.lines.put(line)

    def wait_for(self, text: str, timeout: float = 90.0) -> None:
        """Block until a line holding ``text`` is printed (fails on a timeout or the process ending first)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                if text in self.lines.get(timeout=0.2):
                    return
            except queue.Empty:
                if self.p.poll() is not None and self.lines.empty():
                    break
        pytest.fail(f"no line with {text!r} (rc {self.p.poll()}): {self.err[-5:]}")

    def wait(self, timeout: float = 120.0) -> int:
        rc = self.p.wait(timeout)
        time.sleep(0.1)  # the readers' last lines
        return rc

    def kill(self):
        if self.p.poll() is None:
            self.p.kill()
            self.p.wait()


def _errors(lines):
    """Stderr lines less the INFO notes (``bcjax.train: data: ...``, a note on the file's format, debug)."""
    return [
        ln
        for ln in lines
        if ln.strip()
        and not any(k in ln for k in (": data: ", "format version", "debug:", "compilation cache", "Epoch "))
    ]


def _wait_file(path, timeout=60.0):
    end = time.monotonic() + timeout
    while not path.exists():
        assert time.monotonic() < end, f"{path} never appeared"
        time.sleep(0.05)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """A 200-sample dataset from `python -m bcjax.data`, and the result of a second writer started while it ran."""
    out = tmp_path_factory.mktemp("data") / "d.npz"
    first = Proc(PY + ["bcjax.data", "--n", "200", "--out", str(out)])
    try:
        _wait_file(lock_path(out))
        second = subprocess.run(
            PY + ["bcjax.data", "--n", "200", "--out", str(out)],
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
        assert first.wait() == 0, first.err
    finally:
        first.kill()
    return out, first.p.pid, second


@pytest.fixture(scope="module")
def reference(data, tmp_path_factory):
    """An uninterrupted run of the TINY recipe: its parameters."""
    out = tmp_path_factory.mktemp("ref") / "r"
    with pytest.raises(SystemExit) as e:
        bt.main(["--data", str(data[0]), "--out", str(out), *TINY])
        raise SystemExit(0)
    assert e.value.code in (0, None)
    return checkpoint.load_params(out)[0]


def _assert_same(out, ref):
    got = checkpoint.load_params(out)[0]
    for k in ref["net"]:
        for w in ("kernel", "bias"):
            np.testing.assert_allclose(np.asarray(got["net"][k][w]), np.asarray(ref["net"][k][w]), atol=1e-6, rtol=0)


def test_second_data_writer_is_refused(data):
    """A second `bcjax.data` on the same --out is refused at once: exit 1, one line naming the first's pid; the first's file is whole."""
    out, pid, second = data
    lines = [ln for ln in second.stderr.splitlines() if ln.strip()]
    assert second.returncode == 1 and len(lines) == 1, second.stderr
    assert f"pid {pid}" in lines[0] and "bcjax.data" in lines[0]
    ds = bcjax.load_dataset(out)
    assert len(ds.x) == 200 and np.isfinite(ds.q).all()
    assert sorted(p.name for p in out.parent.iterdir()) == ["d.npz"]  # no lock file or temporary left


def test_sigterm_during_data_leaves_nothing(tmp_path):
    """SIGTERM while `bcjax.data` works: exit 143 with one line, and no file, temporary or lock at --out."""
    out = tmp_path / "big.npz"
    p = Proc(PY + ["bcjax.data", "--n", "20000", "--out", str(out)])
    try:
        _wait_file(lock_path(out))
        time.sleep(0.3)  # into the work: JAX starting (a signal in a long XLA call is seen when it returns)
        os.kill(p.p.pid, signal.SIGTERM)
        rc = p.wait(60)
    finally:
        p.kill()
    errs = _errors(p.err)
    assert rc == 128 + signal.SIGTERM and len(errs) == 1 and "SIGTERM" in errs[0], p.err
    assert list(tmp_path.iterdir()) == []


def test_sigterm_saves_and_resume_equals_uninterrupted(data, reference, tmp_path, capsys):
    """SIGTERM mid-run: exit 143, one line naming --resume, meta's epochs_done; the resumed run equals an uninterrupted one."""
    out = tmp_path / "r"
    p = Proc(PY + ["bcjax.train", "--data", str(data[0]), "--out", str(out), *TINY])
    try:
        p.wait_for("Epoch 100,")
        os.kill(p.p.pid, signal.SIGTERM)
        rc = p.wait(60)
    finally:
        p.kill()
    errs = _errors(p.err)
    assert rc == 128 + signal.SIGTERM and len(errs) == 1, p.err
    assert "SIGTERM" in errs[0] and "--resume" in errs[0]
    done = json.loads((out / "meta.json").read_text())["epochs_done"]
    assert 100 < done < 2000 and f"epoch {done} of 2000" in errs[0]
    assert not lock_path(out).exists()
    with pytest.raises(SystemExit) as e:
        bt.main(["--data", str(data[0]), "--out", str(out), *TINY, "--resume"])
        raise SystemExit(0)
    assert e.value.code in (0, None)
    assert json.loads((out / "meta.json").read_text())["epochs_done"] == 2000
    _assert_same(out, reference)


def test_sigterm_is_answered_in_seconds_and_second_writer_refused(data, tmp_path):
    """With log_every minutes of epochs: a second trainer on --out is refused naming the pid, and SIGTERM is
    answered within seconds with a resumable checkpoint (chunks are cut to about a second)."""
    out = tmp_path / "r"
    long = ["--hidden", "8", "--epochs", "2000000", "--log-every", "1000000"]  # a chunk of ~minutes, uncut
    p = Proc(PY + ["bcjax.train", "--data", str(data[0]), "--out", str(out), *long, "--verbose"])
    try:
        p.wait_for("chunks of")  # past the first chunk: the run's chunk length is chosen
        second = subprocess.run(
            PY + ["bcjax.train", "--data", str(data[0]), "--out", str(out), *long],
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
        time.sleep(0.5)
        t0 = time.monotonic()
        os.kill(p.p.pid, signal.SIGTERM)
        rc = p.wait(60)
        answer_s = time.monotonic() - t0
    finally:
        p.kill()
    lines = _errors(second.stderr.splitlines())
    assert second.returncode == 1 and len(lines) == 1 and f"pid {p.p.pid}" in lines[0], second.stderr
    print(f"SIGTERM answered in {answer_s:.2f} s")
    assert rc == 128 + signal.SIGTERM and answer_s < ANSWER_S, (answer_s, p.err[-3:])
    meta = json.loads((out / "meta.json").read_text())
    assert 0 < meta["epochs_done"] < 1000000 and not meta["complete"]
    checkpoint.load_params(out)


def test_sigkill_leaves_a_resumable_checkpoint_and_a_stale_lock(data, reference, tmp_path, capsys, caplog):
    """SIGKILL after a periodic save: the checkpoint is whole, the dead run's lock is taken over with a
    warning naming its pid, and --resume finishes equal to an uninterrupted run."""
    out = tmp_path / "r"
    p = Proc(PY + ["bcjax.train", "--data", str(data[0]), "--out", str(out), *TINY, "--save-every-frac", "0.15"])
    try:
        p.wait_for("Epoch 700,")  # past the saves at 300 and 600 (every 0.15 of 2000 epochs)
        os.kill(p.p.pid, signal.SIGKILL)
        p.wait(30)
    finally:
        p.kill()
    assert json.loads(lock_path(out).read_text())["pid"] == p.p.pid  # left behind by the kill
    done = json.loads((out / "meta.json").read_text())["epochs_done"]
    assert done >= 600 and done % 300 == 0
    caplog.set_level("WARNING", logger="bcjax._util.lock")
    with pytest.raises(SystemExit) as e:
        bt.main(["--data", str(data[0]), "--out", str(out), *TINY, "--resume"])
        raise SystemExit(0)
    assert e.value.code in (0, None)
    notes = [r.getMessage() for r in caplog.records if r.name == "bcjax._util.lock"]
    assert len(notes) == 1 and f"pid {p.p.pid}" in notes[0] and "no longer running" in notes[0]
    assert not lock_path(out).exists()
    _assert_same(out, reference)


def test_two_evals_of_one_checkpoint(data, tmp_path):
    """Two evaluations of one checkpoint into different folders, at the same time, both succeed."""
    ckpt = tmp_path / "c"
    with pytest.raises(SystemExit) as e:
        bt.main(["--data", str(data[0]), "--out", str(ckpt), "--hidden", "8", "--epochs", "100"])
        raise SystemExit(0)
    assert e.value.code == 0
    runs = [
        Proc(
            PY
            + [
                "bcjax.eval",
                "--checkpoint",
                str(ckpt),
                "--traj",
                "square",
                "--points",
                "10",
                "--no-plots",
                "--out",
                str(tmp_path / name),
            ]
        )
        for name in ("a", "b")
    ]
    try:
        rcs = [r.wait(180) for r in runs]
    finally:
        for r in runs:
            r.kill()
    assert rcs == [0, 0], [r.err[-3:] for r in runs]
    for name in ("a", "b"):
        assert json.loads((tmp_path / name / "metrics.json").read_text())["n_points"] > 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "b", "c"]


def test_sighup_saves_and_resume_equals_uninterrupted(data, reference, tmp_path, capsys, monkeypatch):
    """SIGHUP (a closed terminal) in the loop, in process: exit 129 with one line naming --resume; the resumed run equals an uninterrupted one."""
    out = tmp_path / "r"
    real = bt.PaperLog.__call__

    def hang_up_once(self, info):
        real(self, info)
        if info["epoch"] == 500:
            signal.raise_signal(signal.SIGHUP)

    monkeypatch.setattr(bt.PaperLog, "__call__", hang_up_once)
    with pytest.raises(SystemExit) as e:
        bt.main(["--data", str(data[0]), "--out", str(out), *TINY])
    errs = _errors(capsys.readouterr().err.splitlines())
    assert e.value.code == 128 + signal.SIGHUP and len(errs) == 1, errs
    assert "SIGHUP" in errs[0] and "--resume" in errs[0] and "epoch 500 of 2000" in errs[0]
    assert json.loads((out / "meta.json").read_text())["epochs_done"] == 500
    assert signal.getsignal(signal.SIGHUP) is signal.SIG_DFL  # the handlers are given back
    monkeypatch.setattr(bt.PaperLog, "__call__", real)
    with pytest.raises(SystemExit) as e:
        bt.main(["--data", str(data[0]), "--out", str(out), *TINY, "--resume"])
        raise SystemExit(0)
    assert e.value.code in (0, None)
    _assert_same(out, reference)


def test_signal_while_eval_writes_waits_for_the_whole_result(tmp_path):
    """A SIGTERM while eval writes its files (lock.deferred_signals) acts only after the last one is written."""
    from bcjax._util import atomic, lock

    with pytest.raises(lock.Terminated):
        with lock.deferred_signals():
            atomic.write_text(tmp_path / "trajectory.npz", "a")
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.05)
            atomic.write_text(tmp_path / "metrics.json", "b")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.json", "trajectory.npz"]
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
