"""The Panda model: MJCF loading, joint limits and forward kinematics.

``fk`` evaluates the serial chain from the base to the ``ee`` site (the hand
origin) from the MJCF's body offsets and rotations (``body_pos``,
``body_quat``, ``jnt_axis``, ``site_pos``): the same transforms that
``mjx.kinematics`` composes, but only for the seven bodies on the chain, with
no quaternion normalisation, geoms or other sites. The chain is written as
scalar arithmetic on arrays of the batch shape, with its constants folded in
at trace time, so XLA compiles ``fk`` into one fused loop (two kernels on GPUs) with no matrix
products (see "the fused chain" below). It matches CPU MuJoCo to float32
rounding (tests/test_robot.py); ``python -m bcjax.bench fk`` times it.
``fk_mjx`` is the full ``mjx.kinematics`` path, kept as a reference.
"""

from __future__ import annotations

import contextlib
import io

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from bcjax.robot.chain import N_JOINTS, Robot, _snap, check_last_dim

# mujoco.mjx prints "Failed to import warp" when its optional warp backend is
# absent; bcjax uses MJX's JAX backend only, so that line is noise.
with contextlib.redirect_stdout(io.StringIO()):
    from mujoco import mjx


#: float32 matrix products at full precision: on GPUs XLA's default would use
#: TF32 (about 1e-3 relative), far too coarse for millimetre kinematics. (fk
#: itself issues no matrix products; bcjax.ik and bcjax.model use this.)
PRECISION = "highest"

# ------------------------------------------------------------------ the fused chain
#
# The chain is evaluated as scalar arithmetic on arrays of the batch shape
# (structure of arrays): a rotation is nine arrays, a position three. The
# chain's constant transforms (Robot.chain, static) are Python floats folded at
# trace time: a 0 entry drops its term and a +-1 entry its multiply. XLA then
# sees only elementwise multiplies, adds and one sin/cos per joint, and fuses
# the whole chain into one loop kernel; batched 3x3 products (dot_generals), as
# an einsum would issue, do not fuse.

_Num = float | jax.Array  # a trace-time constant or an array of the batch shape


def _mul(a: _Num, b: _Num) -> _Num:
    if isinstance(a, float) and isinstance(b, float):
        return a * b
    if isinstance(a, float) or isinstance(b, float):
        k, x = (a, b) if isinstance(a, float) else (b, a)
        return 0.0 if k == 0.0 else x if k == 1.0 else -x if k == -1.0 else k * x
    return a * b


def _add(a: _Num, b: _Num) -> _Num:
    if isinstance(a, float) and a == 0.0:
        return b
    if isinstance(b, float) and b == 0.0:
        return a
    return a + b


def _dot3(u, v) -> _Num:
    return _add(_add(_mul(u[0], v[0]), _mul(u[1], v[1])), _mul(u[2], v[2]))


def _matvec(r, v) -> list:
    """r @ v for a 3x3 nested list and a 3-list of _Num."""
    return [_dot3(r[i], v) for i in range(3)]


def _matmul(a, b) -> list:
    """a @ b for 3x3 nested lists of _Num."""
    return [[_dot3(a[i], [b[0][j], b[1][j], b[2][j]]) for j in range(3)] for i in range(3)]


def _cross(u, v) -> list:
    return [
        _add(_mul(u[1], v[2]), -_mul(u[2], v[1])),
        _add(_mul(u[2], v[0]), -_mul(u[0], v[2])),
        _add(_mul(u[0], v[1]), -_mul(u[1], v[0])),
    ]


def _axis_angle(axis, c: jax.Array, s: jax.Array) -> list:
    """Rotation about the constant unit ``axis`` (3 floats) with cos/sin ``c``/``s`` (Rodrigues), 3x3 of _Num.

    R_ab = a_a a_b + (delta_ab - a_a a_b) cos + K_ab sin, K the cross-product matrix of a.
    """
    k = ((0.0, -axis[2], axis[1]), (axis[2], 0.0, -axis[0]), (-axis[1], axis[0], 0.0))
    return [
        [
            _add(_add(_snap(axis[i] * axis[j]), _mul(_snap(float(i == j) - axis[i] * axis[j]), c)), _mul(k[i][j], s))
            for j in range(3)
        ]
        for i in range(3)
    ]


def _hinge_columns(x, origins, axes) -> list:
    """Positional Jacobian columns a_i x (x - p_i) (7 3-lists of _Num) from ``_chain_soa``'s hand origin, joint
    origins and world hinge axes."""
    return [_cross(a, [_add(xe, -o) for xe, o in zip(x, orig)]) for a, orig in zip(axes, origins)]


def _as_array(v: _Num, shape: tuple, dtype) -> jax.Array:
    return jnp.broadcast_to(jnp.asarray(v, dtype), shape)


def _chain_soa(chain: tuple, cos_sin: list):
    """The chain on per-joint (cos q_i, sin q_i) arrays: (x_ee, R_ee, origins, axes) as _Num lists.

    Args:
        chain: ``Robot.chain``.
        cos_sin: Seven pairs (cos q_i, sin q_i) of arrays of one batch shape.
    """
    pos, rot, axis = chain
    p: list = [0.0, 0.0, 0.0]
    r: list = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    origins, axes = [], []
    for i in range(N_JOINTS):
        p = [_add(a, b) for a, b in zip(p, _matvec(r, pos[i]))]
        r = _matmul(r, rot[i])
        origins.append(p)
        axes.append(_matvec(r, axis[i]))
        r = _matmul(r, _axis_angle(axis[i], *cos_sin[i]))
    x = [_add(a, b) for a, b in zip(p, _matvec(r, pos[N_JOINTS]))]
    return x, _matmul(r, rot[N_JOINTS]), origins, axes


def _walk_chain(robot: Robot, q: jax.Array, style: str = "xla"):
    """Walk the chain as scalar arithmetic on (...)-shaped arrays.

    Returns:
        ``(x_ee, R_ee, origins, axes, batch, dtype)``: the hand origin (3-list)
        [m], its rotation (3x3 nested list), the joint origins and world hinge
        axes (7 3-lists), all of _Num (float constants or arrays of shape
        ``batch``), and the batch shape and dtype of q.
    """
    check_last_dim("q", q, N_JOINTS)
    q = jnp.asarray(q)
    dtype = jnp.result_type(q.dtype, jnp.float32)
    q = q.astype(dtype)
    if dtype != jnp.float32:
        style = "xla"  # the polynomials are float32's
    return (*_chain_soa(robot.chain, _cos_sin(q, style)), q.shape[:-1], dtype)


def _cos_sin(q: jax.Array, style: str) -> list:
    """Seven (cos q_i, sin q_i) pairs of q (..., 7).

    ``style`` "xla": jnp.cos / jnp.sin per column; XLA:CPU fuses these into the
    chain's loop and runs them fastest. ``style`` "poly": ``sincos_poly``,
    multiplies, adds and selects only. XLA:GPU does not fuse jnp.sin/cos (an
    "expensive" op with several users) into the chain's kernel and writes them
    out per joint; the polynomial form fuses.
    """
    if style == "poly":
        return [sincos_poly(q[..., i]) for i in range(N_JOINTS)]
    return [(jnp.cos(q[..., i]), jnp.sin(q[..., i])) for i in range(N_JOINTS)]


_PIO2_HI = 1.5707963705062866  # pi/2 split for Cody-Waite reduction in float32
_PIO2_LO = -4.371139000186243e-08


def _style() -> str:
    """The chain's form for the default backend: "xla" on CPUs, "poly" elsewhere."""
    return "xla" if jax.default_backend() == "cpu" else "poly"


_TWO_OVER_PI = 0.6366197723675814


@jax.custom_jvp
def sincos_poly(x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(cos x, sin x) [rad] from multiplies, adds and selects only, any finite x.

    Reduction to r in [-pi/4, pi/4] by the nearest multiple of pi/2 (two-part
    pi/2), then the float32 minimax polynomials of Cephes' sinf/cosf; the
    quadrant picks signs and swaps. Within 1e-7 of float64 sin/cos for |x| <= 50
    (tests/test_robot.py). The derivative is defined as (-sin, cos) of the
    same values.
    """
    k = jnp.round(x * _TWO_OVER_PI)
    r = (x - k * _PIO2_HI) - k * _PIO2_LO
    z = r * r
    s = r + r * z * (-1.6666654611e-1 + z * (8.3321608736e-3 + z * -1.9515295891e-4))
    c = 1.0 - 0.5 * z + z * z * (4.166664568298827e-2 + z * (-1.388731625493765e-3 + z * 2.443315711809948e-5))
    n = k.astype(jnp.int32) & 3
    sin = jnp.where(n == 0, s, jnp.where(n == 1, c, jnp.where(n == 2, -s, -c)))
    cos = jnp.where(n == 0, c, jnp.where(n == 1, -s, jnp.where(n == 2, -c, s)))
    return cos, sin


@sincos_poly.defjvp
def _sincos_poly_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    c, s = sincos_poly(x)
    return (c, s), (-s * dx, c * dx)


def fk_pose(
    robot: Robot, q: Float[ArrayLike, "*batch 7"]
) -> tuple[Float[Array, "*batch 3"], Float[Array, "*batch 3 3"]]:
    """Hand-origin pose in the base frame.

    Args:
        robot: From ``load_panda``.
        q: Joint angles, shape (..., 7) [rad].

    Returns:
        ``(p_base_ee, R_base_ee)``: position (..., 3) [m] and rotation (..., 3, 3).
    """
    x, r_ee, _, _, batch, dtype = _walk_chain(robot, q)
    p = jnp.stack([_as_array(v, batch, dtype) for v in x], axis=-1)
    rows = [jnp.stack([_as_array(v, batch, dtype) for v in row], axis=-1) for row in r_ee]
    return p, jnp.stack(rows, axis=-2)


def fk(robot: Robot, q: Float[ArrayLike, "*batch 7"]) -> Float[Array, "*batch 3"]:
    """Forward kinematics of the hand origin (the project's end-effector point).

    Args:
        robot: From ``load_panda``.
        q: Joint angles, shape (..., 7) [rad], any leading batch shape.

    Returns:
        Hand-origin positions in the base frame, shape (..., 3) [m].

    Raises:
        ValueError: if the last dimension of ``q`` is not 7.
    """
    return _fk(robot, q, _style())


def _fk(robot: Robot, q: jax.Array, style: str) -> jax.Array:
    """fk in the given form ("xla" or "poly"; see ``_cos_sin``)."""
    x, _, _, _, batch, dtype = _walk_chain(robot, q, style)
    x = [_as_array(v, batch, dtype) for v in x]
    if style == "poly":
        # Keeps the chain out of the output concatenate, whose emitter evaluates
        # each operand (x, y, z) separately: the chain becomes one multi-output
        # kernel, then a small copy interleaves (B,) x 3 into (B, 3).
        x = jax.lax.optimization_barrier(x)
    return jnp.stack(x, axis=-1)


def fk_mjx(robot: Robot, q: Float[ArrayLike, "*batch 7"]) -> Float[Array, "*batch 3"]:
    """Reference FK through the full ``mjx.kinematics``: (..., 7) rad -> (..., 3) m."""
    check_last_dim("q", q, N_JOINTS)
    q = jnp.asarray(q, jnp.float32)
    d0 = mjx.make_data(robot.mx)

    def one(qi):
        d = mjx.kinematics(robot.mx, d0.replace(qpos=qi))
        return d.site_xpos[robot.ee_site]

    flat = q.reshape(-1, N_JOINTS)
    return jax.vmap(one)(flat).reshape(q.shape[:-1] + (3,))


def fk_jac(
    robot: Robot, q: Float[ArrayLike, "*batch 7"]
) -> tuple[Float[Array, "*batch 3"], Float[Array, "*batch 3 7"]]:
    """Hand-origin position and its positional Jacobian in one pass.

    For hinge i with world axis a_i through the point p_i, column i of the
    Jacobian is a_i x (p_ee - p_i) (the same quantity as MuJoCo's mj_jacSite).

    Args:
        robot: From ``load_panda``.
        q: Joint angles, shape (..., 7) [rad].

    Returns:
        ``(x, J)``: positions (..., 3) [m] and Jacobians (..., 3, 7) [m/rad].
    """
    x, _, origins, axes, batch, dtype = _walk_chain(robot, q)
    cols = _hinge_columns(x, origins, axes)
    vals = [_as_array(v, batch, dtype) for v in x] + [_as_array(c[k], batch, dtype) for k in range(3) for c in cols]
    # The barrier keeps the chain out of the output concatenates, whose emitter
    # evaluates each of the 24 operands separately (the chain 24 times over);
    # fk_jac and the IK built on it are faster with it on GPUs (python -m bcjax.bench fk / ik).
    vals = jax.lax.optimization_barrier(vals)
    jac = jnp.stack([jnp.stack(vals[3 + N_JOINTS * k : 3 + N_JOINTS * (k + 1)], axis=-1) for k in range(3)], axis=-2)
    return jnp.stack(vals[:3], axis=-1), jac


def fk_jac_pose(robot: Robot, q: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """Hand-origin pose and its positional and rotational Jacobians in one pass.

    Column i of the rotational Jacobian is the world axis w_i of hinge i (the
    angular velocity of the hand per unit joint rate, as MuJoCo's mj_jacSite
    ``jacr``); the positional one is ``fk_jac``'s.

    Args:
        robot: From ``load_panda``.
        q: Joint angles, shape (..., 7) [rad].

    Returns:
        ``(p_base_ee, R_base_ee, J_pos, J_rot)``: (..., 3) [m], (..., 3, 3),
        (..., 3, 7) [m/rad] and (..., 3, 7) [rad/rad].
    """
    x, r_ee, origins, axes, batch, dtype = _walk_chain(robot, q)
    cols = _hinge_columns(x, origins, axes)

    flat = (
        list(x)
        + [v for row in r_ee for v in row]
        + [c[k] for k in range(3) for c in cols]
        + [w[k] for k in range(3) for w in axes]
    )
    vals = jax.lax.optimization_barrier([_as_array(v, batch, dtype) for v in flat])  # as in fk_jac
    n = N_JOINTS
    p = jnp.stack(vals[:3], axis=-1)
    r = jnp.stack([jnp.stack(vals[3 + 3 * i : 6 + 3 * i], axis=-1) for i in range(3)], axis=-2)
    j_pos = jnp.stack([jnp.stack(vals[12 + n * k : 12 + n * (k + 1)], axis=-1) for k in range(3)], axis=-2)
    j_rot = jnp.stack(
        [jnp.stack(vals[12 + 3 * n + n * k : 12 + 3 * n + n * (k + 1)], axis=-1) for k in range(3)], axis=-2
    )
    return p, r, j_pos, j_rot
