"""Planted-bug drills (issue 15): plant each bug in a temporary copy of the tree, run the test meant to catch it.

    python experiments/planted_bugs.py                 # every drill, then the clean tree
    python experiments/planted_bugs.py --only noise_sigma_dt ik_seed_unreachable
    python experiments/planted_bugs.py --list

Each drill is a string replacement in one library file (the original must occur exactly once) of a
fresh copy of the checkout (tracked and untracked, non-ignored files), and a pytest run of the named
tests in that copy. A drill is CAUGHT when pytest fails (exit 1) and MISSED when it passes; the
clean tree must pass the same tests (``--clean``, on by default), which shows that the failure
comes from the plant. Nothing in the checkout is modified. Prints a markdown table.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import NamedTuple

ROOT = Path(__file__).resolve().parents[1]


class Drill(NamedTuple):
    name: str
    bug: str
    path: str
    old: str
    new: str
    tests: tuple[str, ...]


DRILLS = [
    Drill(
        "noise_sigma_dt",
        "Euler-Maruyama scale sigma * dt (22x too small)",
        "bcjax/sim/dynamics.py",
        "scale = sigma * jnp.sqrt(m.opt.timestep)",
        "scale = sigma * m.opt.timestep",
        ("tests/test_noise.py::test_increment_variance_is_sigma_squared_dt",),
    ),
    Drill(
        "noise_no_sqrt_dt",
        "Euler-Maruyama scale without sqrt(dt) (22x too large)",
        "bcjax/sim/dynamics.py",
        "scale = sigma * jnp.sqrt(m.opt.timestep)",
        "scale = sigma",
        ("tests/test_noise.py::test_increment_variance_is_sigma_squared_dt",),
    ),
    Drill(
        "noise_shared_path",
        "one noise path shared by the whole batch (key not split)",
        "bcjax/sim/dynamics.py",
        "keys = jax.random.split(key, flat[0].shape[0])",
        "keys = jnp.broadcast_to(key, (flat[0].shape[0],) + key.shape)",
        ("tests/test_noise.py::test_increment_is_zero_mean_and_independent",),
    ),
    Drill(
        "noise_uniform",
        "uniform instead of Gaussian increments (same variance)",
        "bcjax/sim/dynamics.py",
        "scale * jax.random.normal(k, d.qvel.shape, d.qvel.dtype))\n        return d, (d.qpos, d.qvel)",
        "scale * jnp.sqrt(3.0) * jax.random.uniform(k, d.qvel.shape, d.qvel.dtype, -1.0, 1.0))\n"
        "        return d, (d.qpos, d.qvel)",
        ("tests/test_noise.py::test_increment_is_gaussian",),
    ),
    Drill(
        "task_term_off",
        "task term switched off in imitation_loss",
        "bcjax/model/loss.py",
        "return mse + task_weight * task_error(robot, mean, x)",
        "return mse",
        (
            "tests/test_train.py::test_task_loss_is_mse_plus_weighted_fk_error",
            "tests/test_loss.py::test_task_is_mse_plus_weighted_hand_error_of_the_clipped_output",
        ),
    ),
    Drill(
        "nll_no_log_std",
        "NLL without its log-std term",
        "bcjax/model/loss.py",
        "return jnp.mean(0.5 * z**2 + log_std + 0.5 * jnp.log(2 * jnp.pi))",
        "return jnp.mean(0.5 * z**2 + 0.5 * jnp.log(2 * jnp.pi))",
        (
            "tests/test_train.py::test_nll_std_tracks_the_residuals",
            "tests/test_loss.py::test_nll_is_the_gaussian_negative_log_likelihood",
        ),
    ),
    Drill(
        "position_uses_labels",
        "the position loss adds the joint MSE to the hand error",
        "bcjax/model/loss.py",
        "        return task_error(robot, mean, x)\n",
        "        return task_error(robot, mean, x) + jnp.mean((mean - q) ** 2)\n",
        ("tests/test_loss.py::test_position_is_the_hand_error_alone_and_ignores_the_labels",),
    ),
    Drill(
        "ik_seed_unreachable",
        "IK returns the seed for targets it does not reach",
        "bcjax/ik/solve.py",
        "        q = jax.lax.fori_loop(0, o.iters, body, q)\n",
        "        q1 = jax.lax.fori_loop(0, o.iters, body, q)\n"
        "        q = jnp.where(jnp.linalg.norm(fk_jac(robot, q1)[0] - x_target) > 1e-2, q, q1)\n",
        ("tests/test_ik.py::test_ik_unreachable",),
    ),
    Drill(
        "ik_q_init_ignored",
        "IK ignores q_init (always seeds at q_rest)",
        "bcjax/ik/solve.py",
        "    if q_init is None:\n        q_init = q_rest\n",
        "    q_init = q_rest\n",
        ("tests/test_ik.py::test_ik_q_init_and_null_space_pull",),
    ),
    Drill(
        "ik_no_null_pull",
        "IK null-space pull toward q_rest off",
        "bcjax/ik/solve.py",
        "dq_null = k_null * (q_rest - q) * free",
        "dq_null = 0.0 * (q_rest - q) * free",
        ("tests/test_ik.py::test_ik_q_init_and_null_space_pull",),
    ),
    Drill(
        "ik_huge_target_nan",
        "IK without the error cap (nan q for targets beyond ~1e9 m)",
        "bcjax/ik/solve.py",
        "e, dist = capped_error(x_target - x)",
        "e = x_target - x; dist = jnp.sqrt(jnp.dot(e, e))",
        ("tests/test_properties.py::test_ik_inside_limits_for_any_finite_target",),
    ),
    Drill(
        "fk_joint_sign",
        "FK rotates joint 1..7 the wrong way (transposed joint rotation)",
        "bcjax/robot/kinematics.py",
        "_axis_angle(axis[i], *cos_sin[i])",
        "_axis_angle(axis[i], cos_sin[i][0], -cos_sin[i][1])",
        ("tests/test_robot.py::test_fk_matches_mujoco",),
    ),
    Drill(
        "policy_no_clip",
        "policy output not clipped into the joint limits",
        "bcjax/model/network.py",
        'return jnp.clip(q, params["limits"]["q_min"], params["limits"]["q_max"])',
        "return q",
        ("tests/test_properties.py::test_policy_inside_limits_for_any_finite_x",),
    ),
    Drill(
        "policy_no_finite_check",
        "policy accepts nan/inf inputs silently",
        "bcjax/model/network.py",
        '    check_finite("x", x)',
        "    pass",
        ("tests/test_properties.py::test_policy_non_finite_x_raises",),
    ),
    Drill(
        "rollout_batch_mixup",
        "rollout pairs commands with the wrong start states (batch mix-up)",
        "bcjax/sim/dynamics.py",
        "*flat, q0.reshape(-1, N_JOINTS), qd0",
        "*flat, q0.reshape(-1, N_JOINTS)[::-1], qd0",
        ("tests/test_properties.py::test_rollout_batch_equals_loop",),
    ),
    Drill(
        "sde_tail_flipped",
        "SDE loss averages the first part of the horizon, not the tail",
        "bcjax/sim/sde.py",
        "t0 = min(t - 1, int(round((1.0 - tail) * t)))",
        "t0 = min(t - 1, int(round(tail * t)))",
        ("tests/test_sde.py::test_settle_error_averages_the_tail",),
    ),
]


def copy_tree(dst: Path) -> None:
    """Copy the checkout's tracked and untracked non-ignored files to dst."""
    out = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT,
        check=True,
        capture_output=True,
    ).stdout
    for rel in filter(None, out.decode().split("\0")):
        src = ROOT / rel
        if src.is_file():
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / rel)


def plant(tree: Path, d: Drill) -> None:
    p = tree / d.path
    s = p.read_text()
    if s.count(d.old) != 1:
        raise SystemExit(f"drill {d.name}: the original text occurs {s.count(d.old)} times in {d.path}, not once")
    p.write_text(s.replace(d.old, d.new))


def run_tests(tree: Path, tests, timeout: float) -> tuple[str, float, str]:
    """(passed | failed | timeout | error (exit N), seconds, pytest's first FAILED/ERROR summary line)."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    cmd = [sys.executable, "-m", "pytest", "-q", "-x", "-rfE", "-p", "no:cacheprovider", *tests]
    t0 = time.time()
    try:
        p = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return "timeout", time.time() - t0, ""
    why = next((ln for ln in p.stdout.splitlines() if ln.startswith(("FAILED", "ERROR"))), "")
    return {0: "passed", 1: "failed"}.get(p.returncode, f"error (exit {p.returncode})"), time.time() - t0, why


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", default=None, help="drill names to run (default: all)")
    ap.add_argument("--list", action="store_true", help="list the drills and exit")
    ap.add_argument("--no-clean", dest="clean", action="store_false", help="skip the clean-tree run")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per pytest run")
    a = ap.parse_args(argv)
    drills = [d for d in DRILLS if a.only is None or d.name in a.only]
    if a.list or not drills:
        for d in DRILLS:
            print(f"{d.name:24s} {d.bug}")
        return
    print("| drill | planted bug | file | test | result | time [s] | pytest's summary |")
    print("|---|---|---|---|---|---|---|")
    for d in drills:
        with tempfile.TemporaryDirectory(prefix=f"bcjax-drill-{d.name}-") as tmp:
            tree = Path(tmp)
            copy_tree(tree)
            plant(tree, d)
            res, dt, why = run_tests(tree, d.tests, a.timeout)
        verdict = {"failed": "CAUGHT", "passed": "MISSED"}.get(res, res)
        why = why.replace("|", "/")[:160]
        print(f"| {d.name} | {d.bug} | {d.path} | {' '.join(d.tests)} | {verdict} | {dt:.0f} | {why} |", flush=True)
    if a.clean:
        tests = sorted({t for d in drills for t in d.tests})
        with tempfile.TemporaryDirectory(prefix="bcjax-drill-clean-") as tmp:
            copy_tree(Path(tmp))
            res, dt, why = run_tests(Path(tmp), tests, a.timeout * 2)
        print(f"| (clean tree) | none | | all tests above | {res} | {dt:.0f} | {why} |", flush=True)


if __name__ == "__main__":
    main()
