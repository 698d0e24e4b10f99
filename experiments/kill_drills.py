"""Kill drills: kill -9 dataset building and training at random moments, and check what is left on disk.

    python experiments/kill_drills.py [--trials 20] [--seed 0] [--out experiments/kill_drills.md]

For each trial a fresh process is killed with SIGKILL at a random moment after its work has started
(its progress bar shows: the IK chunks, or the first training report); then:

* data (`python -m bcjax.data --n N --out D.npz`): D.npz is either absent or
  a complete dataset of N solved targets (it loads), and no temporary file is
  left beside it; a re-run writes it.
* train (`python -m bcjax.train ... --save-every-s 0.5`): the output is
  either absent or a complete checkpoint that load_policy accepts (the
  previous or the new one, never neither); `--resume` (or a fresh run where
  nothing was saved) then finishes, and its parameters equal an uninterrupted
  run's bit for bit.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

PY = sys.executable
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


def _run(cmd, kill_after=None, marker: str = ""):
    """Run cmd; with kill_after, SIGKILL it that many seconds after ``marker`` first shows on its stderr
    (the work has started: no kill lands in the start-up and compile alone)."""
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=ENV)
    if kill_after is None:
        _, err = p.communicate()
        return p.returncode, err.decode()
    seen = threading.Event()

    def watch():
        buf = b""
        while True:
            chunk = p.stderr.read1(4096) if hasattr(p.stderr, "read1") else p.stderr.read(1)
            if not chunk:
                return
            buf = (buf + chunk)[-4096:]
            if marker.encode() in buf:
                seen.set()

    threading.Thread(target=watch, daemon=True).start()
    while not seen.is_set() and p.poll() is None:
        time.sleep(0.01)
    try:
        p.wait(timeout=kill_after)
        return p.returncode, "finished before the kill"
    except subprocess.TimeoutExpired:
        p.send_signal(signal.SIGKILL)
        p.wait()
        return -9, ""


def leftovers(d: Path, name: str) -> list[str]:
    return sorted(p.name for p in d.iterdir() if p.name.startswith(f".{name}"))


def data_trial(work: Path, n: int, kill_after: float) -> dict:
    import bcjax.data as bd

    out = work / "d.npz"
    if out.exists():
        out.unlink()
    rc, _ = _run([PY, "-m", "bcjax.data", "--n", str(n), "--out", str(out)], kill_after, marker="ik:")
    state = "absent"
    if out.exists():
        ds = bd.load_dataset(out, warn=False)
        state = f"complete ({len(ds.x)} samples)"
    left = leftovers(work, "d.npz")
    rc2, err = _run([PY, "-m", "bcjax.data", "--n", str(n), "--out", str(out)])
    return {
        "kill_after_s": round(kill_after, 2),
        "killed": rc == -9,
        "left": state,
        "temp_files": left,
        "rerun_ok": rc2 == 0 and len(bd.load_dataset(out, warn=False).x) > 0,
    }


def train_cmd(data: Path, out: Path, epochs: int, resume: bool = False) -> list[str]:
    cmd = [
        PY,
        "-m",
        "bcjax.train",
        "--data",
        str(data),
        "--out",
        str(out),
        "--epochs",
        str(epochs),
        "--log-every",
        "50",
        "--hidden",
        "16,16",
        "--lr-schedule",
        "constant",
        "--save-every-s",
        "0.5",
    ]
    return cmd + (["--resume"] if resume else [])


def params_of(path: Path):
    from bcjax.model.checkpoint import load_params

    p = load_params(path)[0]["net"]
    return {k: np.asarray(v["kernel"]) for k, v in p.items()}


def train_trial(work: Path, data: Path, epochs: int, ref: dict, kill_after: float) -> dict:
    import bcjax

    out = work / "run"
    shutil.rmtree(out, ignore_errors=True)
    rc, _ = _run(train_cmd(data, out, epochs), kill_after, marker="%|")  # the progress bar: training has begun
    state, done = "absent", 0
    if out.exists():
        pi = bcjax.load_policy(out)  # raises if incomplete
        done = int(pi.meta["epochs_done"])
        state = f"complete checkpoint at epoch {done}"
    left = leftovers(work, "run")
    if done >= epochs:
        rc2 = 0
    else:
        rc2, err = _run(train_cmd(data, out, epochs, resume=done > 0))
    same = rc2 == 0 and all(np.array_equal(a, ref[k]) for k, a in params_of(out).items())
    return {
        "kill_after_s": round(kill_after, 2),
        "killed": rc == -9,
        "left": state,
        "temp_dirs": left,
        "recovered_bitwise": bool(same),
        "recovered_by": "resume" if 0 < done < epochs else "fresh run",
    }


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--trials", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--data-n", type=int, default=6000)
    p.add_argument("--epochs", type=int, default=1500)
    p.add_argument("--out", default=str(Path(__file__).with_name("kill_drills.md")))
    a = p.parse_args(argv)
    rng = random.Random(a.seed)
    work = Path(tempfile.mkdtemp(prefix="bcjax-drills-"))
    t0 = time.perf_counter()
    _run([PY, "-m", "bcjax.data", "--n", "2000", "--out", str(work / "train.npz")])
    data_rows = [data_trial(work, a.data_n, rng.uniform(0.0, 6.0)) for _ in range(a.trials)]
    print(json.dumps(data_rows[-1]), file=sys.stderr)
    rc, err = _run(train_cmd(work / "train.npz", work / "ref", a.epochs))
    assert rc == 0, err
    ref = params_of(work / "ref")
    train_rows = [train_trial(work, work / "train.npz", a.epochs, ref, rng.uniform(0.0, 6.0)) for _ in range(a.trials)]
    lines = [
        "# Kill drills (kill -9 at random moments)",
        "",
        f"`python experiments/kill_drills.py --trials {a.trials} --seed {a.seed}`; "
        f"{time.perf_counter() - t0:.0f} s on {os.cpu_count()} CPUs.",
        "",
        f"## Dataset building (`python -m bcjax.data --n {a.data_n}`)",
        "",
        "| kill after the work started [s] | killed | left on disk | temporary files | re-run ok |",
        "|---|---|---|---|---|",
    ]
    lines += [
        f"| {r['kill_after_s']} | {r['killed']} | {r['left']} | {r['temp_files'] or 'none'} | {r['rerun_ok']} |"
        for r in data_rows
    ]
    lines += [
        "",
        f"## Training (`python -m bcjax.train --epochs {a.epochs} --save-every-s 0.5`)",
        "",
        "| kill after the work started [s] | killed | left on disk | temporary dirs | recovered by | equal to an uninterrupted run |",
        "|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {r['kill_after_s']} | {r['killed']} | {r['left']} | {r['temp_dirs'] or 'none'} | {r['recovered_by']} | "
        f"{r['recovered_bitwise']} |"
        for r in train_rows
    ]
    ok_d = sum(r["rerun_ok"] and not r["temp_files"] for r in data_rows)
    ok_t = sum(r["recovered_bitwise"] for r in train_rows)
    lines += [
        "",
        f"Data: {ok_d}/{len(data_rows)} trials left a complete file or none, no temporary file, and re-ran. "
        f"Training: {ok_t}/{len(train_rows)} trials left a loadable checkpoint or none and recovered bit for bit.",
        "",
    ]
    from bcjax._util.atomic import write_text

    write_text(a.out, "\n".join(lines))
    print("\n".join(lines))
    shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
