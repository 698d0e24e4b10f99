"""Batched inverse kinematics: damped least squares on the MJX chain.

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

With ``tool_axis`` set (an ``IKOptions`` field, so ``ik(robot, x,
tool_axis=(0, 0, -1))``) the task gains two rows that hold the hand's z axis
(column 2 of R_base_ee) along that base-frame direction: with B (3, 2) an
orthonormal basis of the plane normal to the axis a, the rows drive B^T z_hand
to zero, weighted by ``rot_scale`` [m/rad] against the position rows. The
5-row task leaves the Panda 2 redundant degrees of freedom, taken by the same
null-space pull. The same step serves ``refine``: k damped Gauss-Newton steps
from a guess (a policy's output), with no pull and no restarts.
"""

from __future__ import annotations

import dataclasses
import functools
import os
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import ArrayLike, Float

from bcjax._util.errors import InvalidArgumentError
from bcjax.ik_solver import fused as ik_fused
from bcjax.ik_solver.constants import E_MAX, LIMIT_EPS
from bcjax.robot.chain import N_JOINTS, Robot, check_finite, check_last_dim, sample_q
from bcjax.robot.kinematics import PRECISION, _style, fk, fk_jac, fk_jac_pose, fk_pose


class IKResult(NamedTuple):
    """Result of ``ik``.

    Attributes:
        q: Joint angles, shape (..., 7) [rad], always inside the limits.
        err: Distance |fk(q) - x_target|, shape (...) [m].
        converged: ``err <= tol`` (and ``tilt <= tol_tilt`` with a tool
            axis), shape (...) bool.
        tilt: Angle between the hand's z axis and the tool axis, shape (...)
            [rad]; None for position-only IK.
    """

    q: jax.Array
    err: jax.Array
    converged: jax.Array
    tilt: jax.Array | None = None


def inv3(a: jax.Array) -> jax.Array:
    """Closed-form inverse of a regular 3x3 matrix (fuses well; no LAPACK call)."""
    c0 = jnp.cross(a[1], a[2])
    c1 = jnp.cross(a[2], a[0])
    c2 = jnp.cross(a[0], a[1])
    det = jnp.sum(a[0] * c0)
    return jnp.stack([c0, c1, c2], axis=-1) / det


# The small products of the step, in the form that runs fastest on the default backend. On GPUs they
# are elementwise multiplies and sums: under vmap a `@` of 3x7 matrices becomes a batched
# dot_general, which XLA:GPU does not fuse with the kinematics around it, and the sums fuse into one
# loop with them. XLA:CPU is the other way round: its batched dot_general beats the multiply-sum
# (ik_jit and refine, timed both ways on CPU; python -m bcjax.bench ik).
def _mm(a: jax.Array, b: jax.Array) -> jax.Array:
    """a (m, k) @ b (k, n)."""
    if _style() == "xla":  # CPU
        return a @ b
    return jnp.sum(a[:, :, None] * b[None, :, :], axis=1)


def _mv(a: jax.Array, v: jax.Array) -> jax.Array:
    """a (m, k) @ v (k,)."""
    if _style() == "xla":
        return a @ v
    return jnp.sum(a * v[None, :], axis=1)


def spd_solve(a: jax.Array, b: jax.Array) -> jax.Array:
    """Solve a x = b for a small symmetric positive definite a (n, n), b (n,): unrolled Cholesky.

    Written out element by element (n <= 6 here) so that it fuses under vmap
    instead of calling a batched LAPACK routine.
    """
    n = a.shape[-1]
    lo = [[None] * n for _ in range(n)]
    for j in range(n):
        lo[j][j] = jnp.sqrt(a[j, j] - sum(lo[j][k] ** 2 for k in range(j)))
        for i in range(j + 1, n):
            lo[i][j] = (a[i, j] - sum(lo[i][k] * lo[j][k] for k in range(j))) / lo[j][j]
    y = []
    for i in range(n):
        y.append((b[i] - sum(lo[i][k] * y[k] for k in range(i))) / lo[i][i])
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = (y[i] - sum(lo[k][i] * x[k] for k in range(i + 1, n))) / lo[i][i]
    return jnp.stack(x)


def axis_basis(axis) -> np.ndarray:
    """An orthonormal basis B (3, 2) of the plane normal to the unit ``axis`` (3,) (numpy, static)."""
    a = np.asarray(axis, np.float64)
    a = a / np.linalg.norm(a)
    helper = np.eye(3)[int(np.argmin(np.abs(a)))]
    u = np.cross(a, helper)
    u /= np.linalg.norm(u)
    return np.stack([u, np.cross(a, u)], axis=-1)


def tilt_angle(z_hand: jax.Array, axis) -> jax.Array:
    """Angle [rad] between hand z axes (..., 3) (unit) and a unit axis (3,), accurate near 0."""
    a = jnp.asarray(axis, z_hand.dtype)
    return jnp.arctan2(jnp.linalg.norm(jnp.cross(z_hand, a), axis=-1), jnp.sum(z_hand * a, axis=-1))


#: Named tool axes (base frame) for command lines such as ``--orientation down``.
ORIENTATIONS = {"none": None, "down": (0.0, 0.0, -1.0)}


def tool_tilt(robot: Robot, q: Float[ArrayLike, "*batch 7"], tool_axis) -> jax.Array:
    """Angle [rad] between the hand's z axis at q (..., 7) [rad] and a base-frame ``tool_axis`` (3,), shape (...).

    For metrics such as eval's ``tilt_max_deg`` (= degrees of the max over a trajectory).
    """
    check_last_dim("q", q, N_JOINTS)
    a = np.asarray(tool_axis, np.float64)
    if a.shape != (3,) or not np.isfinite(a).all() or np.linalg.norm(a) < 1e-9:
        raise InvalidArgumentError(f"tool_axis must be 3 finite numbers, not all zero, got {tool_axis!r}")
    _, rot = fk_pose(robot, jnp.asarray(q, jnp.float32))
    return tilt_angle(rot[..., :, 2], a / np.linalg.norm(a))


def axis_task(robot: Robot, q, x_target, axis, rot_scale: float):
    """The 5-row task at q (7,): (e (5,) [m], J (5, 7) [m/rad], position error [m], tilt [rad]).

    Rows 0-2: x_target - fk(q). Rows 3-4: -rot_scale * B^T z_hand, whose
    Jacobian is rot_scale * B^T (w_i x z_hand) for hinge world axes w_i.
    """
    x, r, jp, jw = fk_jac_pose(robot, q)
    z = r[:, 2]
    basis = jnp.asarray(axis_basis(axis), q.dtype)
    jz = jnp.cross(jw, z[:, None], axis=0)  # (3, 7): d z_hand / d q_i = w_i x z_hand
    e_pos = x_target - x
    e = jnp.concatenate([e_pos, -rot_scale * (basis.T @ z)])
    jac = jnp.concatenate([jp, rot_scale * (basis.T @ jz)])
    return e, jac, jnp.sqrt(jnp.dot(e_pos, e_pos)), tilt_angle(z, axis)


def pose_task(robot: Robot, q, x_target, r_target, rot_scale: float):
    """The 6-row full-pose task at q (7,): (e (6,), J (6, 7), position error [m], rotation angle [rad]).

    The rotation rows are rot_scale * (1/2) sum_k r_k x rt_k (columns of R_base_ee
    and of the target R), whose Jacobian near the goal is rot_scale * J_rot.
    """
    x, r, jp, jw = fk_jac_pose(robot, q)
    e_pos = x_target - x
    e_rot = 0.5 * jnp.sum(jnp.cross(r, r_target, axis=0), axis=1)
    e = jnp.concatenate([e_pos, rot_scale * e_rot])
    jac = jnp.concatenate([jp, rot_scale * jw])
    cos = 0.5 * (jnp.sum(r * r_target) - 1.0)  # the angle by atan2(sin, cos): accurate near 0
    return e, jac, jnp.sqrt(jnp.dot(e_pos, e_pos)), jnp.arctan2(jnp.linalg.norm(e_rot), cos)


def capped_error(e):
    """(e scaled down to length <= E_MAX, |e| [m] (inf beyond float32's range)), for any finite e.

    Errors above 1e18 m are measured at the exact scale 2^-70 (their squares would overflow); no
    reciprocal of a huge number is formed (XLA's CPU code flushes the denormal it gives to 0).
    """
    s = 2.0**-70
    big = jnp.max(jnp.abs(e)) > 1e18
    es = jnp.where(big, e * s, e)
    ss = jnp.sum(es * es)
    # sqrt's derivative is infinite at 0: an exactly-zero error (a converged refine under jax.grad)
    # would turn the zero cotangent into NaN, so the root is taken of a positive stand-in there.
    ns = jnp.where(ss > 0, jnp.sqrt(jnp.where(ss > 0, ss, 1.0)), 0.0)
    dist = jnp.where(big, ns / s, ns)
    far = dist > E_MAX
    return jnp.where(far, es * (E_MAX / jnp.where(far, ns, 1.0)), e), dist


def task_step(robot: Robot, q, e, jac, q_rest, free, *, k_null: float, lam_min: float, max_step: float):
    """One damped-least-squares step on a general task (e (m,), J (m, 7)) at q (7,) -> q_new (7,).

    ``free`` (7,) is 1 for the joints that may move and 0 for fixed ones.
    As in ``dls_step``, joints at a limit pushed past it are frozen for the step.
    """
    with jax.default_matmul_precision(PRECISION):
        m = e.shape[0]
        e, _ = capped_error(e)
        lam2 = jnp.dot(e, e) + lam_min**2
        eye = jnp.eye(m, dtype=q.dtype)

        def step(mask):
            j = jac * mask
            jjt = j @ j.T
            dq_task = j.T @ spd_solve(jjt + lam2 * eye, e)
            dq_null = k_null * (q_rest - q) * mask
            return dq_task + dq_null - j.T @ spd_solve(jjt + lam_min**2 * eye, j @ dq_null)

        free = jnp.asarray(free, q.dtype)
        dq = step(free)
        dq = step(jnp.where(_blocked(robot, q, dq), 0.0, free))
        scale = jnp.minimum(1.0, max_step / (jnp.max(jnp.abs(dq)) + 1e-12))
        return jnp.clip(q + scale * dq, robot.q_min, robot.q_max)


def dls_step(robot: Robot, q, x_target, q_rest, *, k_null: float, lam_min: float, max_step: float):
    """One damped-least-squares step for a single target: q (7,) -> (q_new (7,), err [m]).

    Joints that sit at a limit and would be pushed past it are frozen for the
    step (their Jacobian columns are zeroed and the step recomputed), so the
    other joints take up the motion instead of the step being lost to clipping.
    """
    with jax.default_matmul_precision(PRECISION):
        return _dls_step(robot, q, x_target, q_rest, k_null, lam_min, max_step)


def _dls_step(robot, q, x_target, q_rest, k_null, lam_min, max_step):
    jac, e, lam2, dist = _position_task(robot, q, x_target, lam_min)
    dq = _dls_dq(jac, e, lam2, jnp.ones_like(q), q, q_rest, k_null, lam_min)
    blocked = _blocked(robot, q, dq)
    dq = _dls_dq(jac, e, lam2, jnp.where(blocked, 0.0, 1.0).astype(q.dtype), q, q_rest, k_null, lam_min)
    return _capped_step(robot, q, dq, max_step), dist


def _position_task(robot, q, x_target, lam_min):
    """(J (3, 7), capped error e (3,), damping lam2 = |e|^2 + lam_min^2, |e| [m]) of q (7,) for x_target (3,)."""
    x, jac = fk_jac(robot, q)
    e, dist = capped_error(x_target - x)
    return jac, e, jnp.sum(e * e) + lam_min**2, dist


def _dls_dq(jac, e, lam2, free, q, q_rest, k_null, lam_min):
    """The damped least-squares step (7,) with the joints where ``free`` is 0 held (their columns zeroed)."""
    eye = jnp.eye(3, dtype=jac.dtype)
    j = jac * free
    jjt = _mm(j, j.T)
    dq_task = _mv(j.T, _mv(inv3(jjt + lam2 * eye), e))
    # Null-space projection with the nearly undamped pseudo-inverse J^+ = J^T (J J^T + lam_min^2)^-1.
    if isinstance(k_null, (int, float)) and k_null == 0:  # refine: no null-space pull to project
        return dq_task
    dq_null = k_null * (q_rest - q) * free
    return dq_task + dq_null - _mv(j.T, _mv(inv3(jjt + lam_min**2 * eye), _mv(j, dq_null)))


def _blocked(robot, q, dq):
    """Joints (..., 7) that sit at a limit and that dq (..., 7) would push past it."""
    return ((q <= robot.q_min + LIMIT_EPS) & (dq < 0)) | ((q >= robot.q_max - LIMIT_EPS) & (dq > 0))


def _capped_step(robot, q, dq, max_step):
    """q + dq with dq scaled to at most max_step [rad] in any joint, clipped into the limits."""
    scale = jnp.minimum(1.0, max_step / (jnp.max(jnp.abs(dq), axis=-1, keepdims=True) + 1e-12))
    return jnp.clip(q + scale * dq, robot.q_min, robot.q_max)


def _refine_step(robot, q, x_target, lam_min, max_step):
    """``dls_step`` with k_null = 0 for a batch q (N, 7), x_target (N, 3), the same numbers.

    The re-solve with blocked joints held changes only the elements that have one; it runs for
    the batch only where some element does (a real branch outside vmap; a policy's outputs on
    workspace targets have none, so their steps skip the re-solve).
    """
    with jax.default_matmul_precision(PRECISION):
        jac, e, lam2, _ = jax.vmap(_position_task, in_axes=(None, 0, 0, None))(robot, q, x_target, lam_min)
        solve = jax.vmap(lambda j, ei, l2, f: _dls_dq(j, ei, l2, f, None, None, 0.0, lam_min))
        dq = solve(jac, e, lam2, jnp.ones_like(q))
        blocked = _blocked(robot, q, dq)
        dq = jax.lax.cond(
            jnp.any(blocked), lambda: solve(jac, e, lam2, jnp.where(blocked, 0.0, 1.0).astype(q.dtype)), lambda: dq
        )
        return _capped_step(robot, q, dq, max_step)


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
        tool_axis: Base-frame direction (3,) to hold the hand's z axis along
            (normalised here), e.g. (0, 0, -1) for pointing down; None for
            position-only IK.
        tol_tilt: Convergence tolerance on the tilt from ``tool_axis`` [rad].
        rot_scale: Weight of the axis rows against the position rows [m/rad].
    """

    iters: int = 40
    restarts: int = 4
    tol: float = 1e-4
    k_null: float = 0.2
    lam_min: float = 1e-3
    max_step: float = 0.4
    tool_axis: tuple[float, float, float] | None = None
    tol_tilt: float = float(np.radians(0.1))
    rot_scale: float = 0.1

    def __post_init__(self):
        for name in ("iters", "restarts"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < (1 if name == "iters" else 0):
                raise InvalidArgumentError(
                    f"IK option {name} must be an integer >= {1 if name == 'iters' else 0}, got {v!r}"
                )
        for name in ("tol", "lam_min", "max_step", "tol_tilt", "rot_scale"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise InvalidArgumentError(f"IK option {name} must be a finite number > 0, got {v!r}")
        if not (isinstance(self.k_null, (int, float)) and 0.0 <= self.k_null <= 1.0):
            raise InvalidArgumentError(f"IK option k_null must be in [0, 1], got {self.k_null!r}")
        if self.tool_axis is not None:
            a = np.asarray(self.tool_axis, dtype=np.float64) if _is_vector(self.tool_axis) else None
            if a is None or a.shape != (3,) or not np.isfinite(a).all() or np.linalg.norm(a) < 1e-9:
                raise InvalidArgumentError(
                    f"IK option tool_axis must be 3 finite numbers, not all zero, got {self.tool_axis!r}"
                )
            object.__setattr__(self, "tool_axis", tuple(float(v) for v in a / np.linalg.norm(a)))


def _is_vector(v) -> bool:
    try:
        return all(not isinstance(e, bool) and isinstance(e, (int, float, np.number)) for e in v)
    except TypeError:
        return False


def options(opts: IKOptions | None = None, **overrides) -> IKOptions:
    """``opts`` (the defaults if None) with keyword overrides, e.g. ``options(restarts=0)``."""
    return dataclasses.replace(opts or IKOptions(), **overrides)


def _phase(robot, x_target, q, q_rest, k_null, o: IKOptions):
    """``o.iters`` DLS iterations from q (7,); returns (q, err [m], tilt [rad], merit [m]).

    The merit orders candidate solutions: the position error alone, or with a
    tool axis the larger of err and tilt * tol / tol_tilt (so merit <= tol
    means both tolerances hold). Position-only IK reports tilt 0.
    """
    if o.tool_axis is None:

        def body(_, q):
            return dls_step(robot, q, x_target, q_rest, k_null=k_null, lam_min=o.lam_min, max_step=o.max_step)[0]

        q = jax.lax.fori_loop(0, o.iters, body, q)
        err = jnp.linalg.norm(fk(robot, q) - x_target)
        return q, err, jnp.zeros_like(err), err

    def body_axis(_, q):
        e, jac, _, _ = axis_task(robot, q, x_target, o.tool_axis, o.rot_scale)
        return task_step(
            robot, q, e, jac, q_rest, jnp.ones(N_JOINTS), k_null=k_null, lam_min=o.lam_min, max_step=o.max_step
        )

    q = jax.lax.fori_loop(0, o.iters, body_axis, q)
    _, _, err, tilt = axis_task(robot, q, x_target, o.tool_axis, o.rot_scale)
    return q, err, tilt, jnp.maximum(err, tilt * (o.tol / o.tol_tilt))


def _first(robot, x_target, q_init, q_rest, o: IKOptions):
    """The consistent branch: from q_init with the pull toward q_rest."""
    return _phase(robot, x_target, q_init, q_rest, o.k_null, o)


def _restarts(robot, x_target, best, key, q_rest, o: IKOptions):
    """Up to ``o.restarts`` phases from random seeds while merit > tol; keeps the best.

    ``best`` is the (q, err, tilt, merit) of the first phase.
    """

    def cond(c):
        i, _, best = c
        return (i < o.restarts) & (best[3] > o.tol)

    def restart(c):
        i, key, best = c
        key, sub = jax.random.split(key)
        # Restarts drop the rest-posture pull: they exist for the targets that
        # the consistent branch cannot reach (e.g. behind or under the arm).
        cand = _phase(robot, x_target, sample_q(robot, sub), q_rest, 0.0, o)
        better = cand[3] < best[3]
        return i + 1, key, tuple(jnp.where(better, c_, b_) for c_, b_ in zip(cand, best))

    _, _, best = jax.lax.while_loop(cond, restart, (0, key, tuple(best)))
    return best


def _prepare(robot, x_target, q_init, key, q_rest):
    """Flatten inputs: (x (n, 3), q_init (n, 7), keys (n, 2), q_rest (7,), batch shape)."""
    x_target = jnp.asarray(x_target, jnp.float32)
    batch = x_target.shape[:-1]
    q_rest = robot.q_rest if q_rest is None else jnp.asarray(q_rest, jnp.float32)
    q_init = q_rest if q_init is None else jnp.asarray(q_init, jnp.float32)
    check_last_dim("q_init", q_init, N_JOINTS)
    x, q0, keys = _flat_inputs(robot, x_target, q_init, key, batch)
    return x, q0, keys, q_rest, batch


@functools.partial(jax.jit, static_argnames="batch")
def _flat_inputs(robot, x_target, q_init, key, batch):
    """_prepare's arrays in one program (eager, its few small ops cost more than the IK of a small batch)."""
    q_init = jnp.clip(jnp.broadcast_to(q_init, batch + (N_JOINTS,)), robot.q_min, robot.q_max)
    key = jax.random.PRNGKey(0) if key is None else key
    n = int(np.prod(batch, dtype=np.int64))
    keys = jax.random.split(key, max(n, 1))[:n]
    return x_target.reshape(-1, 3), q_init.reshape(-1, N_JOINTS), keys


def _result(q, err, tilt, merit, batch, o: IKOptions) -> IKResult:
    err = err.reshape(batch)
    q = q.reshape(batch + (N_JOINTS,))
    if o.tool_axis is None:
        return IKResult(q=q, err=err, converged=err <= o.tol)
    return IKResult(q=q, err=err, converged=merit.reshape(batch) <= o.tol, tilt=tilt.reshape(batch))


def ik(
    robot: Robot,
    x_target: Float[ArrayLike, "*batch 3"],
    q_init: Float[ArrayLike, "*batch 7"] | None = None,
    *,
    key: jax.Array | None = None,
    q_rest: Float[ArrayLike, 7] | None = None,
    opts: IKOptions | None = None,
    **overrides,
) -> IKResult:
    """Solve position IK (optionally with the tool axis held) for any batch of hand-origin targets.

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
            ``k_null``, ``lam_min``, ``max_step``, ``tool_axis``, ``tol_tilt``,
            ``rot_scale``), applied over ``opts``; e.g. ``tool_axis=(0, 0, -1)``
            holds the hand pointing down.

    Returns:
        IKResult with q (..., 7) in limits, err (...) [m], converged (...),
        and tilt (...) [rad] where a tool axis is held.

    Raises:
        ValueError: for a wrong last dimension, a bad option, or (outside jit,
            where values are known) a non-finite target or seed.
    """
    o = options(opts, **overrides)
    check_inputs(x_target, q_init)
    x, q0, keys, q_rest, batch = _prepare(robot, x_target, q_init, key, q_rest)

    def one(x, q0, k):
        best = _first(robot, x, q0, q_rest, o)
        return _restarts(robot, x, best, k, q_rest, o)

    q, err, tilt, merit = jax.vmap(one)(x, q0, keys)
    return _result(q, err, tilt, merit, batch, o)


#: Targets per chunk of ik_jit's XLA phases on CPUs (None elsewhere): a chunk's intermediate arrays stay in cache,
#: where the whole batch's would not. The first phase steps each chunk together (``_first_chunk``), with the
#: blocked-joint re-solve on the compacted blocked targets. Of the sizes timed (256 to 2,048, interleaved runs)
#: 512 was the fastest; ik_jit's rate at it: python -m bcjax.bench ik, bench/cpu_ik.md.
CPU_CHUNK = 512


def _chunk_size() -> int | None:
    return CPU_CHUNK if jax.default_backend() == "cpu" else None


def _batched(f, args, chunk: int | None):
    """vmap of f over the leading axis of args, in chunks of ``chunk`` elements (``_chunked``) where that is set."""
    if chunk is None or jax.tree_util.tree_leaves(args)[0].shape[0] <= chunk:
        return jax.vmap(f)(*args)
    return _chunked(jax.vmap(f), args, chunk)


#: In a chunk, the re-solve with blocked joints held runs on at most this fraction of the targets
#: (compacted); a step with more blocked targets re-solves the whole chunk.
BLOCKED_SHARE = 0.25


def _dls_step_chunk(robot, q, x_target, q_rest, k_null, lam_min, max_step):
    """``dls_step`` for a chunk q (c, 7), x_target (c, 3): the same numbers, element for element.

    The re-solve with blocked joints held changes only the targets that have one (a small share
    of them a step on workspace targets), so it runs on those alone: their indices compacted into
    a fixed BLOCKED_SHARE of the chunk, or on the whole chunk where more are blocked.
    """
    c = q.shape[0]
    jac, e, lam2, dist = jax.vmap(_position_task, in_axes=(None, 0, 0, None))(robot, q, x_target, lam_min)
    solve = jax.vmap(lambda j, ei, l2, f, qi: _dls_dq(j, ei, l2, f, qi, q_rest, k_null, lam_min))
    dq = solve(jac, e, lam2, jnp.ones_like(q), q)
    blocked = _blocked(robot, q, dq)
    free = jnp.where(blocked, 0.0, 1.0).astype(q.dtype)
    hit = jnp.any(blocked, axis=-1)
    k = max(1, int(c * BLOCKED_SHARE))

    def some():
        # Unused slots point at target 0 and recompute its step with its own mask: the same value.
        (idx,) = jnp.nonzero(hit, size=k, fill_value=0)
        return dq.at[idx].set(solve(jac[idx], e[idx], lam2[idx], free[idx], q[idx]))

    dq = jax.lax.cond(jnp.sum(hit) <= k, some, lambda: solve(jac, e, lam2, free, q))
    return _capped_step(robot, q, dq, max_step), dist


def _first_chunk(robot, x, q0, q_rest, o: IKOptions):
    """``_first`` (position-only) for a chunk x (c, 3), q0 (c, 7), stepping the chunk together."""
    body = lambda _, q: _dls_step_chunk(robot, q, x, q_rest, o.k_null, o.lam_min, o.max_step)[0]  # noqa: E731
    with jax.default_matmul_precision(PRECISION):
        q = jax.lax.fori_loop(0, o.iters, body, q0)
    err = jnp.linalg.norm(fk(robot, q) - x, axis=-1)
    return q, err, jnp.zeros_like(err), err


def _chunked(f, args, chunk: int):
    """f over chunks of ``chunk`` elements of args (lax.map; the batch padded with its first element)."""
    n = jax.tree_util.tree_leaves(args)[0].shape[0]
    m = -(-n // chunk)
    pad = lambda a: jnp.concatenate([a, jnp.broadcast_to(a[:1], (m * chunk - n,) + a.shape[1:])])  # noqa: E731
    split = jax.tree_util.tree_map(lambda a: pad(a).reshape((m, chunk) + a.shape[1:]), args)
    out = jax.lax.map(lambda a: f(*a), split)
    return jax.tree_util.tree_map(lambda a: a.reshape((m * chunk,) + a.shape[2:])[:n], out)


@functools.partial(jax.jit, static_argnames=("o", "chunk"))
def _first_batch(robot, x, q0, q_rest, o, chunk=None):
    if chunk is not None and o.tool_axis is None and x.shape[0] > chunk:
        return _chunked(lambda xi, qi: _first_chunk(robot, xi, qi, q_rest, o), (x, q0), chunk)
    return _batched(lambda xi, qi: _first(robot, xi, qi, q_rest, o), (x, q0), chunk)


@functools.partial(jax.jit, static_argnames=("o", "chunk"))
def _restart_batch(robot, x, best, keys, q_rest, o, chunk=None):
    return _batched(lambda xi, bi, ki: _restarts(robot, xi, bi, ki, q_rest, o), (x, best, keys), chunk)


def _kernel_mode(o: IKOptions) -> str | None:
    """How ik_jit runs its phases: "kernel" (ik_fused's GPU kernel) for position-only IK on GPUs, else None (XLA).

    ``BCJAX_IK_KERNEL=0`` in the environment keeps the XLA path everywhere.
    """
    if os.environ.get("BCJAX_IK_KERNEL", "1") == "0" or ik_fused.unavailable():
        return None
    return "kernel" if o.tool_axis is None and jax.default_backend() == "gpu" else None


def _restart_seeds(robot, keys, restarts: int):
    """The seeds that ``_restarts`` draws for each element, (restarts, n, 7) [rad]: each key split as in its loop."""

    def draw(keys, _):
        pairs = jax.vmap(jax.random.split)(keys)
        return pairs[:, 0], jax.vmap(lambda k: sample_q(robot, k))(pairs[:, 1])

    return jax.lax.scan(draw, keys, None, length=restarts)[1]


@functools.partial(jax.jit, static_argnames=("consts", "o", "mode", "batch"))
def _solve_fused(robot, x, q0, keys, consts, o, mode, batch):
    """The first phase and the restarts in one ik_fused kernel: the IKResult of the batch."""
    seeds = _restart_seeds(robot, keys, o.restarts) if o.restarts else None
    q, err = ik_fused.solve(
        x,
        q0,
        seeds,
        consts=consts,
        iters=o.iters,
        tol=o.tol,
        k_null=o.k_null,
        lam_min=o.lam_min,
        max_step=o.max_step,
        interpret=mode == "interpret",
    )
    return _result(q, err, jnp.zeros_like(err), err, batch, o)


def ik_jit(
    robot: Robot,
    x_target: Float[ArrayLike, "*batch 3"],
    q_init: Float[ArrayLike, "*batch 7"] | None = None,
    *,
    key: jax.Array | None = None,
    q_rest: Float[ArrayLike, 7] | None = None,
    opts: IKOptions | None = None,
    **overrides,
) -> IKResult:
    """``ik`` for concrete arrays, compiled, with restarts on the failures only.

    Same arguments and the same result as ``ik`` (element for element: each
    target gets the same seeds), but faster on large batches. On GPUs,
    position-only IK runs as one fused kernel (``bcjax.ik_solver.fused.solve``: the
    same arithmetic, equal to ``ik`` up to float32 rounding), in which a block
    of targets runs a restart only while one of them is unconverged.
    Elsewhere (the XLA path) the first, consistent-branch phase runs on the
    whole batch, and the random restarts on the compacted subset of
    unconverged targets (padded to a power of two, so few shapes compile).
    Under a user's jit it falls back to ``ik``.
    """
    o = options(opts, **overrides)
    if isinstance(x_target, jax.core.Tracer):
        return ik(robot, x_target, q_init, key=key, q_rest=q_rest, opts=o)
    check_inputs(x_target, q_init)
    x, q0, keys, q_rest, batch = _prepare(robot, x_target, q_init, key, q_rest)
    mode = _kernel_mode(o)
    if mode:
        try:
            return _solve_fused(robot, x, q0, keys, ik_fused.constants(robot, q_rest), o, mode, batch)
        except Exception as e:  # a GPU stack whose Pallas cannot build the kernel: the XLA path still can
            ik_fused.mark_unavailable(e)
    chunk = _chunk_size()
    best = _first_batch(robot, x, q0, q_rest, o, chunk)
    if o.restarts > 0:
        idx = np.flatnonzero(np.asarray(best[3]) > o.tol)
        if idx.size:
            size = max(64, 1 << int(np.ceil(np.log2(idx.size))))
            pad = np.concatenate([idx, np.full(size - idx.size, idx[0])])
            sub = _restart_batch(robot, x[pad], tuple(b[pad] for b in best), keys[pad], q_rest, o, chunk)
            best = tuple(b.at[idx].set(s_[: idx.size]) for b, s_ in zip(best, sub))
    return _result(*best, batch, o)


MAX_REFINE = 20  # the most refine steps the CLIs and configs accept (2 already reach float32 rounding)


def check_refine_steps(steps) -> None:
    """A config's or CLI's refine count: an integer in 0..MAX_REFINE, else ValueError naming it."""
    if isinstance(steps, bool) or not isinstance(steps, int) or not 0 <= steps <= MAX_REFINE:
        raise InvalidArgumentError(f"refine must be an integer number of steps in 0..{MAX_REFINE}, got {steps!r}")


def refine(
    robot: Robot,
    x_target: Float[ArrayLike, "*batch 3"],
    q0: Float[ArrayLike, "*batch 7"],
    steps: int = 2,
    *,
    opts: IKOptions | None = None,
    **overrides,
) -> jax.Array:
    """k damped Gauss-Newton steps on fk from a guess (e.g. a policy's output), inside the limits.

    Each step is ``dq = J^T (J J^T + (|e|^2 + lam_min^2) I)^-1 e`` (the
    minimum-norm correction, no null-space pull), capped at ``max_step`` and
    clipped into the joint limits; with ``tool_axis`` set the 5-row task of
    ``ik`` is refined instead. Convergence is quadratic from a close guess:
    2 mm off goes to about 1e-6 m in one step, float32 rounding in two.
    Pure: works under jax.jit, jax.vmap and jax.grad (``steps`` and the
    options are static), with any leading batch shape (x_target and q0 broadcast).

    Args:
        robot: From ``load_panda``.
        x_target: Hand-origin targets (..., 3) [m], base frame.
        q0: Initial guesses (..., 7) [rad]; clipped into the limits first.
        steps: Number of Gauss-Newton steps k >= 0.
        opts: Solver options; ``lam_min``, ``max_step``, ``tool_axis`` and
            ``rot_scale`` apply.
        **overrides: Single options by name over ``opts``.

    Returns:
        Refined joint angles (..., 7) [rad], inside the limits.

    Raises:
        ValueError: for a wrong last dimension, a negative or non-integer
            ``steps``, a bad option, or (outside jit) non-finite inputs.
    """
    o = options(opts, **overrides)
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 0:
        raise InvalidArgumentError(f"refine steps must be an integer >= 0, got {steps!r}")
    check_last_dim("q0", q0, N_JOINTS)
    check_targets(x_target)
    check_finite("q0", q0)  # named q0 here (check_inputs would call it q_init)
    x_target = jnp.asarray(x_target)
    q0 = jnp.asarray(q0)
    dtype = jnp.result_type(x_target.dtype, q0.dtype, jnp.float32)
    batch = jnp.broadcast_shapes(x_target.shape[:-1], q0.shape[:-1])
    x = jnp.broadcast_to(x_target.astype(dtype), batch + (3,)).reshape(-1, 3)
    q = jnp.clip(jnp.broadcast_to(q0.astype(dtype), batch + (N_JOINTS,)), robot.q_min, robot.q_max).reshape(
        -1, N_JOINTS
    )

    if o.tool_axis is None:
        for _ in range(steps):
            q = _refine_step(robot, q, x, o.lam_min, o.max_step)
        return q.reshape(batch + (N_JOINTS,))

    def one(xi, qi):
        for _ in range(steps):
            e, jac, _, _ = axis_task(robot, qi, xi, o.tool_axis, o.rot_scale)
            qi = task_step(
                robot, qi, e, jac, qi, jnp.ones(N_JOINTS), k_null=0.0, lam_min=o.lam_min, max_step=o.max_step
            )
        return qi

    return jax.vmap(one)(x, q).reshape(batch + (N_JOINTS,))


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
