"""Online adaptation: fine-tune the policy on IK labels around one path, within a time budget.

The paper's future work, "online learning for real-time model updates": before (or while)
running a given path, the policy is fine-tuned on expert labels near it.

1. Labels (``path_labels``): the path's own points with their IK ground truth q_path (from
   bcjax.eval.ground_truth: warm-started point to point, on the policy's branch), plus
   ``n_near`` targets per point drawn around it (Gaussian, ``radius`` [m] per axis), each
   solved by bcjax.ik warm-started at its path point's label (no restarts, so the labels stay
   on the same branch and vary smoothly along the path). Unsolved ones are dropped.
2. Fine-tuning (``adapt``): Adam (the paper's constants) on the joint MSE to the labels plus
   ``task_weight`` times the squared task error |fk(pi(x)) - x|^2 of the labelled targets, full
   batch, in compiled chunks of ``chunk`` steps, until ``seconds`` of optimisation have passed.
   After every chunk the open-loop error of the path is measured: the error-vs-seconds curve;
   the parameters of its best point are returned.

Seconds are wall-clock time of the optimisation loop (chunks and their evaluation); the labels
and the one compile before the first chunk are timed apart (``labels_s``, ``compile_s``).
"""

from __future__ import annotations

import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from bcjax._util.errors import InvalidArgumentError
from bcjax.ik_solver.solve import ik_jit
from bcjax.model.network import apply_net, policy
from bcjax.robot.chain import N_JOINTS, Robot, check_last_dim
from bcjax.robot.kinematics import fk

#: Label arrays are padded (repeating rows) to a multiple of this many rows: fewer compiles.
LABEL_BUCKET = 512


class AdaptResult(NamedTuple):
    """Adapted parameters and the record of the run.

    Attributes:
        params: The fine-tuned policy parameters (the input's are left untouched).
        curve: One dict per measurement: ``s`` (optimisation seconds), ``step`` (Adam steps),
            ``task_err_mean_mm`` and ``task_err_max_mm`` (open loop on the path); the first
            is the input policy at 0 s.
        info: ``labels_s``, ``compile_s``, ``n_labels``, ``steps``, ``seconds``.
    """

    params: dict
    curve: list
    info: dict


def path_labels(
    robot: Robot,
    x_path: np.ndarray,
    q_path: np.ndarray,
    key: jax.Array,
    n_near: int = 1,
    radius: float = 0.003,
    tol: float = 1e-4,
) -> tuple[np.ndarray, np.ndarray]:
    """IK labels on and around a path: (x (M, 3) [m], q (M, 7) [rad]).

    Args:
        robot: From ``load_panda``.
        x_path: Path points (T, 3) [m].
        q_path: Their IK labels (T, 7) [rad] (bcjax.eval.ground_truth).
        key: PRNG key of the nearby targets.
        n_near: Nearby targets per path point, >= 0.
        radius: Standard deviation of their offsets per axis [m], >= 0.
        tol: IK tolerance [m]; nearby targets not solved to it are dropped.
    """
    x_path, q_path = np.asarray(x_path, np.float64), np.asarray(q_path, np.float64)
    check_last_dim("x_path", x_path, 3)
    check_last_dim("q_path", q_path, N_JOINTS)
    if len(x_path) != len(q_path):
        raise InvalidArgumentError(f"x_path and q_path must have the same length, got {len(x_path)} and {len(q_path)}")
    if n_near < 0 or not radius >= 0:
        raise InvalidArgumentError(f"n_near and radius must be >= 0, got {n_near!r} and {radius!r}")
    if n_near == 0:
        return x_path, q_path
    x0 = np.repeat(x_path, n_near, 0)
    q0 = np.repeat(q_path, n_near, 0)
    x_near = x0 + radius * np.asarray(jax.random.normal(key, x0.shape), np.float64)
    m = len(x_near)
    pad = -(-m // LABEL_BUCKET) * LABEL_BUCKET - m
    xs = jnp.asarray(np.concatenate([x_near, np.repeat(x_near[-1:], pad, 0)]), jnp.float32)
    qs = jnp.asarray(np.concatenate([q0, np.repeat(q0[-1:], pad, 0)]), jnp.float32)
    res = ik_jit(robot, xs, qs, restarts=0, tol=tol)
    ok = np.asarray(res.err)[:m] <= tol
    return (np.concatenate([x_path, x_near[ok]]), np.concatenate([q_path, np.asarray(res.q, np.float64)[:m][ok]]))


def _pad_rows(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """a padded to a multiple of LABEL_BUCKET rows, and the 0/1 weights of the real rows."""
    n = len(a)
    pad = -(-n // LABEL_BUCKET) * LABEL_BUCKET - n
    w = np.concatenate([np.ones(n), np.zeros(pad)])
    return np.concatenate([a, np.repeat(a[-1:], pad, 0)]), w


def _make_chunk(robot: Robot, opt, steps: int, task_weight: float):
    def loss(net, fixed, x, q, w):
        params = {**fixed, "net": net}
        mean, _ = apply_net(params, x)
        q_hat = jnp.clip(mean, params["limits"]["q_min"], params["limits"]["q_max"])
        joint = jnp.sum(w[:, None] * (mean - q) ** 2) / (jnp.sum(w) * N_JOINTS)
        task = jnp.sum(w * jnp.sum((fk(robot, q_hat) - x) ** 2, -1)) / jnp.sum(w)
        return joint + task_weight * task

    def chunk(net, opt_state, fixed, x, q, w):
        def step(carry, _):
            net, s = carry
            g = jax.grad(loss)(net, fixed, x, q, w)
            upd, s = opt.update(g, s, net)
            return (optax.apply_updates(net, upd), s), None

        (net, opt_state), _ = jax.lax.scan(step, (net, opt_state), None, length=steps)
        return net, opt_state

    return jax.jit(chunk)


def _path_error_mm(robot, params, x_path):
    return jnp.linalg.norm(fk(robot, policy(params, x_path)) - x_path, axis=-1) * 1e3


_path_error_jit = jax.jit(_path_error_mm)


def adapt(
    robot: Robot,
    params: dict,
    x_path: np.ndarray,
    q_path: np.ndarray,
    seconds: float = 5.0,
    *,
    key: jax.Array | None = None,
    n_near: int = 1,
    radius: float = 0.003,
    lr: float = 3e-3,
    task_weight: float = 100.0,
    chunk: int = 50,
    target_mm: float = 0.0,
) -> AdaptResult:
    """Fine-tune ``params`` for at most ``seconds`` on IK labels around a path.

    Args:
        robot: From ``load_panda``.
        params: Policy parameters (from bcjax.load_policy(...).params or bcjax.train).
        x_path: The path (T, 3) [m].
        q_path: Its IK ground truth (T, 7) [rad] (bcjax.eval.ground_truth).
        seconds: Budget of optimisation wall time [s], > 0: no chunk starts that the last
            chunk's time says would end past it.
        key: PRNG key of the nearby targets; PRNGKey(0) if None.
        n_near, radius: Nearby labels per path point and their spread [m] (``path_labels``).
        lr: Adam learning rate.
        task_weight: Weight of the squared task error [rad^2 / m^2].
        chunk: Adam steps per compiled chunk (one curve point per chunk), >= 1.
        target_mm: Stop early once the path's open-loop mean error is at most this [mm]
            (0: use the whole budget).

    Returns:
        AdaptResult: the parameters of the curve's best point (lowest path mean error; Adam's
        noisy steps can make the last one worse), the curve, info.
    """
    if not (np.isfinite(seconds) and seconds > 0):
        raise InvalidArgumentError(f"seconds must be finite and > 0, got {seconds!r}")
    if int(chunk) != chunk or chunk < 1:
        raise InvalidArgumentError(f"chunk must be an integer >= 1, got {chunk!r}")
    key = jax.random.PRNGKey(0) if key is None else key
    t0 = time.perf_counter()
    x_lab, q_lab = path_labels(robot, x_path, q_path, key, n_near, radius)
    labels_s = time.perf_counter() - t0
    xp, w = _pad_rows(x_lab)
    qp, _ = _pad_rows(q_lab)
    x, q, w = (jnp.asarray(a, jnp.float32) for a in (xp, qp, w))
    x_eval = jnp.asarray(x_path, jnp.float32)
    opt = optax.adam(lr, b1=0.9, b2=0.999, eps=1e-8)
    fixed = {k: v for k, v in params.items() if k != "net"}
    net = jax.tree_util.tree_map(jnp.asarray, params["net"])
    opt_state = opt.init(net)
    run = _make_chunk(robot, opt, int(chunk), float(task_weight))

    def record(s, step, p):
        e = np.asarray(_path_error_jit(robot, p, x_eval), np.float64)
        return {"s": s, "step": step, "task_err_mean_mm": float(e.mean()), "task_err_max_mm": float(e.max())}

    tc = time.perf_counter()
    jax.block_until_ready(run.lower(net, opt_state, fixed, x, q, w).compile())
    _path_error_jit(robot, params, x_eval).block_until_ready()
    compile_s = time.perf_counter() - tc
    curve = [record(0.0, 0, params)]
    best, best_err = params, curve[0]["task_err_mean_mm"]
    steps, start = 0, time.perf_counter()
    while True:
        net, opt_state = run(net, opt_state, fixed, x, q, w)
        steps += int(chunk)
        p = {**fixed, "net": net}
        curve.append(record(time.perf_counter() - start, steps, p))
        if curve[-1]["task_err_mean_mm"] < best_err:  # Adam's steps are noisy: keep the best measured
            best, best_err = p, curve[-1]["task_err_mean_mm"]
        last = curve[-1]["s"] - curve[-2]["s"]
        if curve[-1]["s"] + last > seconds or best_err <= target_mm:
            break
    info = {
        "labels_s": labels_s,
        "compile_s": compile_s,
        "n_labels": int(len(x_lab)),
        "steps": steps,
        "seconds": curve[-1]["s"],
        "best_task_err_mean_mm": best_err,
    }
    return AdaptResult(best, curve, info)
