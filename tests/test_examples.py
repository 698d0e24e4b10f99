"""examples/: each script runs at a tiny size as a user would run it (a subprocess, cwd a temporary
folder) and prints what it says it shows; each stays under MAX_LINES lines (issue 31).

Each script ends with one JSON line of its results (--json), which the tests read. One tiny
checkpoint, trained by examples/train_on_json.py in the module fixture, serves the others. The
subprocesses inherit tests/conftest.py's compilation cache and XLA flags through the environment.
The SDE fine-tune compiles a training chunk with the SDE term, the file's main cost.
"""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
MAX_LINES = 80
SCRIPTS = ("jit_fk_ik_policy.py", "train_on_json.py", "sde_finetune.py", "batched_rollouts.py")


def run_example(name: str, cwd: Path, *args: str) -> tuple[str, object]:
    """Run examples/NAME with --json in cwd; returns (stdout, the parsed last line)."""
    proc = subprocess.run(
        [sys.executable, str(EXAMPLES / name), *args, "--json"],
        cwd=cwd,
        env=dict(os.environ),
        capture_output=True,
        text=True,
        timeout=900,
        check=False,
    )
    assert proc.returncode == 0, f"{name} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr[-3000:]}"
    return proc.stdout, json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def trained_json(tmp_path_factory):
    """examples/train_on_json.py on 200 IK-labelled demos it writes, 200 full-batch epochs."""
    d = tmp_path_factory.mktemp("examples")
    out, res = run_example(
        "train_on_json.py",
        d,
        "--make-demo",
        "200",
        "--data",
        "demos.json",
        "--out",
        "ckpt",
        "--epochs",
        "200",
        "--batch-size",
        "0",
        "--reports",
        "4",
    )
    return {"dir": d, "data": d / "demos.json", "ckpt": d / "ckpt", "stdout": out, "res": res}


def test_examples_are_short_and_runnable_scripts():
    """Every examples/*.py is under MAX_LINES lines, has a module docstring and a main guard, and is tested here."""
    found = sorted(p.name for p in EXAMPLES.glob("*.py"))
    assert sorted(SCRIPTS) == found, f"untested or missing examples: {sorted(set(found) ^ set(SCRIPTS))}"
    for p in EXAMPLES.glob("*.py"):
        text = p.read_text()
        n = len(text.splitlines())
        assert n < MAX_LINES, f"{p.name} has {n} lines (the limit is under {MAX_LINES})"
        assert text.startswith('"""') and 'if __name__ == "__main__":\n    main()' in text, p.name


def test_train_on_json(trained_json):
    """The JSON file holds the paper's schema; training lowers the held-out error well below a centimetre."""
    demos = json.loads(trained_json["data"].read_text())
    assert len(demos) >= 180 and set(demos[0]) == {"desired_end_effector_position", "joint_angles"}
    assert len(demos[0]["desired_end_effector_position"]) == 3 and len(demos[0]["joint_angles"]) == 7
    res = trained_json["res"]
    assert res["n"] == len(demos) and len(res["curve_mm"]) == 4
    assert res["curve_mm"][-1] < res["curve_mm"][0], res  # measured: 8.9 -> 3.7 mm
    assert res["val_median_mm"] < 10.0, res
    assert (trained_json["ckpt"] / "meta.json").is_file()
    assert "held-out task-space error" in trained_json["stdout"]


@pytest.mark.parametrize("weights", ["fresh", "checkpoint"])
def test_jit_fk_ik_policy(trained_json, weights):
    """The gradient through policy and fk is finite and non-zero and its steps lower the loss; ik solves."""
    extra = ["--checkpoint", str(trained_json["ckpt"])] if weights == "checkpoint" else []
    _, res = run_example(
        "jit_fk_ik_policy.py", trained_json["dir"], "--n", "16", "--steps", "5", "--lr", "1e-2", *extra
    )
    assert math.isfinite(res["grad_norm"]) and res["grad_norm"] > 0, res
    assert res["loss1"] < res["loss0"], res
    if weights == "checkpoint":  # the trained policy is millimetre-grade already; fresh weights are not
        assert res["loss0"] < 1e-3, res
    assert res["ik_converged"] == 16 and res["ik_err_max_mm"] < 0.1, res


def test_batched_rollouts_spread_grows_with_sigma(trained_json):
    """No noise, no spread; the spread of the final hand positions grows with sigma."""
    _, rows = run_example(
        "batched_rollouts.py",
        trained_json["dir"],
        "--seeds",
        "8",
        "--horizon",
        "50",
        "--sigmas",
        "0,0.5,1",
        "--checkpoint",
        str(trained_json["ckpt"]),
    )
    spread = [r["spread_mm"] for r in rows]
    assert [r["sigma"] for r in rows] == [0.0, 0.5, 1.0]
    assert spread[0] < 1e-3 and 0 < spread[1] < spread[2] < 50.0, rows
    assert rows[0]["miss_mm"] < 10.0, rows  # the trained policy's command lands near the target


def test_sde_finetune_base_and_finetune_closed_loop(trained_json):
    """Both policies are evaluated closed loop with noise; the errors are finite and small, the policies differ."""
    out, res = run_example(
        "sde_finetune.py",
        trained_json["dir"],
        "--base",
        str(trained_json["ckpt"]),
        "--data",
        str(trained_json["data"]),
        "--out",
        "sde",
        "--epochs",
        "10",
        "--horizon",
        "20",
        "--sde-batch",
        "8",
        "--sde-samples",
        "1",
        "--points",
        "10",
    )
    for name in ("base", "finetune"):
        m = res[name]
        assert all(math.isfinite(v) for v in m.values()), res
        assert 0 < m["sim_err_mean_mm"] < 20.0, res  # sigma 0.5 noise alone moves the hand by millimetres
    assert res["base"] != res["finetune"], res
    assert (trained_json["dir"] / "sde" / "finetune" / "meta.json").is_file()
    assert "fine-tune against base" in out
