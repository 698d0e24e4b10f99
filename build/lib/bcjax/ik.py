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

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxtyping import ArrayLike, Float

from bcjax.robot import N_JOINTS, PRECISION, Robot, check_finite, check_last_dim, fk_jac, sample_q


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


@dataclasses.dataclass(frozen=True)
class IKOptions:
    """Options of the IK solver (hashable: a static argument under jit).

    Attributes:
        iters: Damped-least-squares iterations per phase.
        restarts: Further phases from random seeds for unconverged targets.
        tol: Convergence tolerance on |fk(q) - x_target| [m].
        k_null: Null-space gain toward q_rest per iteration (0..1).
        lam_min: Minimum damping [m]; keeps the solve regular at singularities.
        max_step: Largest joint change per iteration [rad].
    """

    iters: int = 40
    restarts: int = 4
    tol: float = 1e-4
    k_null: float = 0.2
    lam_min: float = 1e-3
    max_step: float = 0.4

    def __post_init__(self):
        for name in ("iters", "restarts"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < (1 if name == "iters" else 0):
                raise ValueError(f"IK option {name} must be an integer >= {1 if name == 'iters' else 0}, got {v!r}")
        for name in ("tol", "lam_min", "max_step"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise ValueError(f"IK option {name} must be a finite number > 0, got {v!r}")
        if not (isinstance(self.k_null, (int, float)) and 0.0 <= self.k_null <= 1.0):
            raise ValueError(f"IK option k_null must be in [0, 1], got {self.k_null!r}")


def options(opts: IKOptions | None = None, **overrides) -> IKOptions:
    """``opts`` (the defaults if None) with keyword overrides, e.g. ``options(restarts=0)``."""
    return dataclasses.replace(opts or IKOptions(), **overrides)


def _phase(robot, x_target, q, q_rest, k_null, o: IKOptions):
    """``o.iters`` DLS iterations from q (7,); returns (q, err [m])."""

    def body(_, q):
        return dls_step(robot, q, x_target, q_rest, k_null=k_null, lam_min=o.lam_min, max_step=o.max_step)[0]

    q = jax.lax.fori_loop(0, o.iters, body, q)
    return q, jnp.linalg.norm(fk_jac(robot, q)[0] - x_target)


def _first(robot, x_target, q_init, q_rest, o: IKOptions):
    """The consistent branch: from q_init with the pull toward q_rest."""
    return _phase(robot, x_target, q_init, q_rest, o.k_null, o)


def _restarts(robot, x_target, best_q, best_err, key, q_rest, o: IKOptions):
    """Up to ``o.restarts`` phases from random seeds while err > tol; keeps the best."""

    def cond(c):
        i, _, _, best_err = c
        return (i < o.restarts) & (best_err > o.tol)

    def restart(c):
        i, key, best_q, best_err = c
        key, sub = jax.random.split(key)
        # Restarts drop the rest-posture pull: they exist for the targets that
        # the consistent branch cannot reach (e.g. behind or under the arm).
        q, err = _phase(robot, x_target, sample_q(robot, sub), q_rest, 0.0, o)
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
    x_target: Float[ArrayLike, "*batch 3"],
    q_init: Float[ArrayLike, "*batch 7"] | None = None,
    *,
    key: jax.Array | None = None,
    q_rest: Float[ArrayLike, "7"] | None = None,
    opts: IKOptions | None = None,
    **overrides,
) -> IKResult:
    """Solve position IK for any batch of hand-origin targets.

    Pure and jit-friendly (call it under ``jax.jit`` with the options static,
    or use ``ik_jit``); vmaps over any leading shape of ``x_target``.

    Args:
        robot: From ``load_panda``.
        x_target: Targets for the hand origin, shape (..., 3) [m], base frame.
        q_init: Seeds, shape (..., 7) or (7,) [rad]; the rest posture if None.
        key: PRNG key for restart seeds; a fixed key if None (deterministic).
        q_rest: Rest posture (7,) [rad] for the null-space pull; robot.q_rest if None.
        opts: Solver options (``IKOptions``); the defaults if None.
        **overrides: Single options by name (``iters``, ``restarts``, ``tol``,
            ``k_null``, ``lam_min``, ``max_step``), applied over ``opts``.

    Returns:
        IKResult with q (..., 7) in limits, err (...) [m], converged (...).

    Raises:
        ValueError: for a wrong last dimension, a bad option, or (outside jit,
            where values are known) a non-finite target or seed.
    """
    o = options(opts, **overrides)
    check_inputs(x_target, q_init)
    x, q0, keys, q_rest, batch = _prepare(robot, x_target, q_init, key, q_rest)

    def one(x, q0, k):
        q, err = _first(robot, x, q0, q_rest, o)
        return _restarts(robot, x, q, err, k, q_rest, o)

    q, err = jax.vmap(one)(x, q0, keys)
    return _result(q, err, batch, o.tol)


@functools.partial(jax.jit, static_argnames="o")
def _first_batch(robot, x, q0, q_rest, o):
    return jax.vmap(lambda xi, qi: _first(robot, xi, qi, q_rest, o))(x, q0)


@functools.partial(jax.jit, static_argnames="o")
def _restart_batch(robot, x, q, err, keys, q_rest, o):
    return jax.vmap(lambda *a: _restarts(robot, *a, q_rest, o))(x, q, err, keys)


def ik_jit(
    robot: Robot,
    x_target: Float[ArrayLike, "*batch 3"],
    q_init: Float[ArrayLike, "*batch 7"] | None = None,
    *,
    key: jax.Array | None = None,
    q_rest: Float[ArrayLike, "7"] | None = None,
    opts: IKOptions | None = None,
    **overrides,
) -> IKResult:
    """``ik`` for concrete arrays, compiled, with restarts on the failures only.

    Same arguments and the same result as ``ik`` (element for element: each
    target gets the same seeds), but faster on large batches: the first,
    consistent-branch phase runs on the whole batch, and the random restarts
    run on the compacted subset of unconverged targets (padded to a power of
    two, so few shapes compile). Under a user's jit it falls back to ``ik``.
    """
    o = options(opts, **overrides)
    if isinstance(x_target, jax.core.Tracer):
        return ik(robot, x_target, q_init, key=key, q_rest=q_rest, opts=o)
    check_inputs(x_target, q_init)
    x, q0, keys, q_rest, batch = _prepare(robot, x_target, q_init, key, q_rest)
    q, err = _first_batch(robot, x, q0, q_rest, o)
    if o.restarts > 0:
        idx = np.flatnonzero(np.asarray(err) > o.tol)
        if idx.size:
            size = max(64, 1 << int(np.ceil(np.log2(idx.size))))
            pad = np.concatenate([idx, np.full(size - idx.size, idx[0])])
            qr, er = _restart_batch(robot, x[pad], q[pad], err[pad], keys[pad], q_rest, o)
            q = q.at[idx].set(qr[: idx.size])
            err = err.at[idx].set(er[: idx.size])
    return _result(q, err, batch, o.tol)


def check_inputs(x_target, q_init=None) -> None:
    """Validate IK inputs where values are known: x_target (..., 3), q_init (..., 7), finite."""
    check_last_dim("x_target", x_target, 3)
    if q_init is not None:
        check_last_dim("q_init", q_init, N_JOINTS)
    check_finite("x_target", x_target)
    if q_init is not None:
        check_finite("q_init", q_init)


def check_targets(x_target) -> None:
    """Validate targets at the Python boundary: (..., 3) finite floats [m]."""
    check_last_dim("x_target", x_target, 3)
    check_finite("x_target", x_target)
