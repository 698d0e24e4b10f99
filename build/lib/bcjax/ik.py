"""Batched position inverse kinematics: damped least squares on the MJX chain.

Each iteration solves the damped normal equations of the 3-row position task

    dq = J^T (J J^T + lam2 I)^-1 e  +  (I - J^+ J) k_null (q_rest - q),

with an error-dependent damping lam2 = |e|^2 + lam_min^2 (Sugihara's
Levenberg-Marquardt rule: strong far from the goal, vanishing at it), a step
capped at ``max_step`` rad, and the result projected into the joint limits.
The null-space pull toward a rest posture (the ready pose by default) resolves
the Panda's 4-dimensional redundancy the same way for every target, so nearby
targets get nearby solutions: the labels are a smooth function of the target.

All seeds start at ``q_init`` (the rest posture unless given). Elements not
converged after a phase of ``iters`` iterations restart from a random in-limit
configuration for up to ``restarts`` further phases; the phase loop stops as
soon as every element of the batch has converged, so restarts cost nothing when
they are not needed.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from bcjax.robot import N_JOINTS, PRECISION, Robot, check_last_dim, fk_jac, sample_q


class IKResult(NamedTuple):
    """Result of ``ik``.

    Attributes:
        q: Joint angles, shape (..., 7) [rad], always inside the limits.
        err: Distance |fk(q) - x_target|, shape (...) [m].
        converged: ``err <= tol``, shape (...) bool.
    """

    q: jax.Array
    err: jax.Array
    converged: jax.Array


def inv3(a: jax.Array) -> jax.Array:
    """Closed-form inverse of a regular 3x3 matrix (fuses well; no LAPACK call)."""
    c0 = jnp.cross(a[1], a[2])
    c1 = jnp.cross(a[2], a[0])
    c2 = jnp.cross(a[0], a[1])
    det = jnp.dot(a[0], c0)
    return jnp.stack([c0, c1, c2], axis=-1) / det


def dls_step(robot: Robot, q, x_target, q_rest, *, k_null: float, lam_min: float, max_step: float):
    """One damped-least-squares step for a single target: q (7,) -> (q_new (7,), err [m]).

    Joints that sit at a limit and would be pushed past it are frozen for the
    step (their Jacobian columns are zeroed and the step recomputed), so the
    other joints take up the motion instead of the step being lost to clipping.
    """
    with jax.default_matmul_precision(PRECISION):
        return _dls_step(robot, q, x_target, q_rest, k_null, lam_min, max_step)


def _dls_step(robot, q, x_target, q_rest, k_null, lam_min, max_step):
    x, jac = fk_jac(robot, q)
    e = x_target - x
    lam2 = jnp.dot(e, e) + lam_min**2
    eye = jnp.eye(3, dtype=q.dtype)

    def step(free):
        j = jac * free
        jjt = j @ j.T
        dq_task = j.T @ (inv3(jjt + lam2 * eye) @ e)
        # Null-space projector of the nearly undamped pseudo-inverse J^+ = J^T (J J^T + lam_min^2)^-1.
        j_pinv = j.T @ inv3(jjt + lam_min**2 * eye)
        dq_null = k_null * (q_rest - q) * free
        return dq_task + dq_null - j_pinv @ (j @ dq_null)

    dq = step(jnp.ones_like(q))
    eps = 1e-6
    blocked = ((q <= robot.q_min + eps) & (dq < 0)) | ((q >= robot.q_max - eps) & (dq > 0))
    dq = step(jnp.where(blocked, 0.0, 1.0).astype(q.dtype))
    scale = jnp.minimum(1.0, max_step / (jnp.max(jnp.abs(dq)) + 1e-12))
    q_new = jnp.clip(q + scale * dq, robot.q_min, robot.q_max)
    return q_new, jnp.sqrt(jnp.dot(e, e))


def _phase(robot, x_target, q, q_rest, k_null, *, iters, lam_min, max_step):
    """``iters`` DLS iterations from q (7,); returns (q, err [m])."""

    def body(_, q):
        return dls_step(robot, q, x_target, q_rest, k_null=k_null, lam_min=lam_min, max_step=max_step)[0]

    q = jax.lax.fori_loop(0, iters, body, q)
    return q, jnp.linalg.norm(fk_jac(robot, q)[0] - x_target)


def _first(robot, x_target, q_init, q_rest, *, iters, tol, k_null, lam_min, max_step):
    """The consistent branch: from q_init with the pull toward q_rest."""
    return _phase(robot, x_target, q_init, q_rest, k_null, iters=iters, lam_min=lam_min, max_step=max_step)


def _restarts(robot, x_target, best_q, best_err, key, q_rest, *, iters, restarts, tol, lam_min, max_step):
    """Up to ``restarts`` phases from random seeds while err > tol; keeps the best."""

    def cond(c):
        i, _, _, best_err = c
        return (i < restarts) & (best_err > tol)

    def restart(c):
        i, key, best_q, best_err = c
        key, sub = jax.random.split(key)
        # Restarts drop the rest-posture pull: they exist for the targets that
        # the consistent branch cannot reach (e.g. behind or under the arm).
        q, err = _phase(robot, x_target, sample_q(robot, sub), q_rest, 0.0, iters=iters, lam_min=lam_min, max_step=max_step)
        better = err < best_err
        return i + 1, key, jnp.where(better, q, best_q), jnp.where(better, err, best_err)

    _, _, best_q, best_err = jax.lax.while_loop(cond, restart, (0, key, best_q, best_err))
    return best_q, best_err


def _prepare(robot, x_target, q_init, key, q_rest):
    """Flatten inputs: (x (n, 3), q_init (n, 7), keys (n, 2), q_rest (7,), batch shape)."""
    x_target = jnp.asarray(x_target, jnp.float32)
    batch = x_target.shape[:-1]
    q_rest = robot.q_rest if q_rest is None else jnp.asarray(q_rest, jnp.float32)
    if q_init is None:
        q_init = q_rest
    check_last_dim("q_init", q_init, N_JOINTS)
    q_init = jnp.clip(jnp.broadcast_to(jnp.asarray(q_init, jnp.float32), batch + (N_JOINTS,)), robot.q_min, robot.q_max)
    key = jax.random.PRNGKey(0) if key is None else key
    n = int(np.prod(batch, dtype=np.int64))
    keys = jax.random.split(key, max(n, 1))[:n]
    return x_target.reshape(-1, 3), q_init.reshape(-1, N_JOINTS), keys, q_rest, batch


def _result(q, err, batch, tol) -> IKResult:
    err = err.reshape(batch)
    return IKResult(q=q.reshape(batch + (N_JOINTS,)), err=err, converged=err <= tol)


def ik(
    robot: Robot,
    x_target: jax.Array,
    q_init: jax.Array | None = None,
    *,
    key: jax.Array | None = None,
    q_rest: jax.Array | None = None,
    iters: int = 40,
    restarts: int = 4,
    tol: float = 1e-4,
    k_null: float = 0.2,
    lam_min: float = 1e-3,
    max_step: float = 0.4,
) -> IKResult:
    """Solve position IK for any batch of hand-origin targets.

    Pure and jit-friendly (call it under ``jax.jit`` with the keyword options
    static, or use ``ik_jit``); vmaps over any leading shape of ``x_target``.

    Args:
        robot: From ``load_panda``.
        x_target: Targets for the hand origin, shape (..., 3) [m], base frame.
        q_init: Seeds, shape (..., 7) or (7,) [rad]; the rest posture if None.
        key: PRNG key for restart seeds; a fixed key if None (deterministic).
        q_rest: Rest posture (7,) [rad] for the null-space pull; robot.q_rest if None.
        iters: Iterations per phase.
        restarts: Further phases from random seeds for unconverged targets.
        tol: Convergence tolerance on |fk(q) - x_target| [m].
        k_null: Null-space gain toward q_rest per iteration (0..1).
        lam_min: Minimum damping [m]; keeps the solve regular at singularities.
        max_step: Largest joint change per iteration [rad].

    Returns:
        IKResult with q (..., 7) in limits, err (...) [m], converged (...).

    Raises:
        ValueError: for a wrong last dimension, or (outside jit, where values
            are known) a non-finite target.
    """
    if isinstance(x_target, jax.core.Tracer):
        check_last_dim("x_target", x_target, 3)
    else:
        check_targets(x_target)
    x, q0, keys, q_rest, batch = _prepare(robot, x_target, q_init, key, q_rest)
    opts = dict(iters=iters, lam_min=lam_min, max_step=max_step)

    def one(x, q0, k):
        q, err = _first(robot, x, q0, q_rest, tol=tol, k_null=k_null, **opts)
        return _restarts(robot, x, q, err, k, q_rest, restarts=restarts, tol=tol, **opts)

    q, err = jax.vmap(one)(x, q0, keys)
    return _result(q, err, batch, tol)


_OPTS = ("iters", "tol", "k_null", "lam_min", "max_step")


@functools.partial(jax.jit, static_argnames=_OPTS)
def _first_batch(robot, x, q0, q_rest, **opts):
    return jax.vmap(lambda xi, qi: _first(robot, xi, qi, q_rest, **opts))(x, q0)


@functools.partial(jax.jit, static_argnames=("iters", "restarts", "tol", "lam_min", "max_step"))
def _restart_batch(robot, x, q, err, keys, q_rest, **opts):
    return jax.vmap(lambda *a: _restarts(robot, *a, q_rest, **opts))(x, q, err, keys)


def ik_jit(
    robot: Robot,
    x_target,
    q_init=None,
    *,
    key=None,
    q_rest=None,
    iters: int = 40,
    restarts: int = 4,
    tol: float = 1e-4,
    k_null: float = 0.2,
    lam_min: float = 1e-3,
    max_step: float = 0.4,
) -> IKResult:
    """``ik`` for concrete arrays, compiled, with restarts on the failures only.

    Same arguments and the same result as ``ik`` (element for element: each
    target gets the same seeds), but faster on large batches: the first,
    consistent-branch phase runs on the whole batch, and the random restarts
    run on the compacted subset of unconverged targets (padded to a power of
    two, so few shapes compile). Under a user's jit it falls back to ``ik``.
    """
    kw = dict(iters=iters, tol=tol, lam_min=lam_min, max_step=max_step)
    if isinstance(x_target, jax.core.Tracer):
        return ik(robot, x_target, q_init, key=key, q_rest=q_rest, restarts=restarts, k_null=k_null, **kw)
    check_targets(x_target)
    x, q0, keys, q_rest, batch = _prepare(robot, x_target, q_init, key, q_rest)
    q, err = _first_batch(robot, x, q0, q_rest, k_null=k_null, **kw)
    if restarts > 0:
        idx = np.flatnonzero(np.asarray(err) > tol)
        if idx.size:
            size = max(64, 1 << int(np.ceil(np.log2(idx.size))))
            pad = np.concatenate([idx, np.full(size - idx.size, idx[0])])
            qr, er = _restart_batch(robot, x[pad], q[pad], err[pad], keys[pad], q_rest, restarts=restarts, **kw)
            q = q.at[idx].set(qr[: idx.size])
            err = err.at[idx].set(er[: idx.size])
    return _result(q, err, batch, tol)


def check_targets(x_target) -> None:
    """Validate targets at the Python boundary: (..., 3) finite floats [m].

    Device arrays are checked on the device (one scalar comes back).
    """
    check_last_dim("x_target", x_target, 3)
    if isinstance(x_target, jax.Array) and bool(jnp.isfinite(x_target).all()):
        return
    x = np.asarray(x_target, dtype=np.float64)
    bad = ~np.isfinite(x).all(axis=-1)
    if bad.any():
        idx = np.argwhere(bad)[0]
        raise ValueError(f"x_target has non-finite values at index {tuple(int(i) for i in idx)}: {x[tuple(idx)]}")
