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
import dataclasses
import functools
import io
import os
from pathlib import Path
from typing import Union

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jaxtyping import Array, ArrayLike, Float

# mujoco.mjx prints "Failed to import warp" when its optional warp backend is
# absent; bcjax uses MJX's JAX backend only, so that line is noise.
with contextlib.redirect_stdout(io.StringIO()):
    from mujoco import mjx



def _assets_dir() -> Path:
    """assets/panda/: inside an installed wheel (bcjax/_assets/panda) or in a checkout (../assets/panda)."""
    here = Path(__file__).resolve().parent
    for d in (here / "_assets" / "panda", here.parent / "assets" / "panda"):
        if (d / "panda.xml").is_file():
            return d
    raise FileNotFoundError(f"the Panda MJCF is missing: neither {here / '_assets' / 'panda'} nor "
                            f"{here.parent / 'assets' / 'panda'} holds panda.xml (a broken install?)")


ASSETS = _assets_dir()
PANDA_XML = ASSETS / "panda.xml"
N_JOINTS = 7
EE_SITE = "ee"
#: Joint velocity limits qd_max of PANDA.md [rad/s] (the MJCF holds the position limits).
QD_MAX = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])
#: The ready pose of PANDA.md [rad]: the paper's start pose and the IK rest posture.
Q_READY = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])


@dataclasses.dataclass(frozen=True, eq=False)
class Robot:
    """The Panda as a pytree: pass it to jitted functions as an argument.

    Attributes:
        mx: The MJX model (rigid-body parameters, actuators, options).
        q_min: Lower joint limits, shape (7,) [rad].
        q_max: Upper joint limits, shape (7,) [rad].
        q_rest: Rest posture for IK redundancy resolution, shape (7,) [rad].
        chain_pos: Body offsets in the parent frame along the chain, (8, 3) [m];
            row 7 is the ee site offset in the last body.
        chain_rot: Body rotations in the parent frame, (8, 3, 3); row 7 is the
            fixed hand body (its ee site has no rotation of its own).
        joint_axis: Hinge axes in the body frames, (7, 3).
        mj_model: The CPU MuJoCo model (static, for rendering and references).
        ee_site: Index of the ``ee`` site.
        chain: The same chain as static Python floats, ``(pos, rot, axis)``
            nested tuples of shapes (8, 3), (8, 3, 3), (7, 3), with rounding
            noise snapped to 0 and +-1. ``fk``, ``fk_pose`` and ``fk_jac``
            compile these constants into their kernel; ``chain_pos``,
            ``chain_rot`` and ``joint_axis`` are their float32 arrays, kept for
            inspection (replacing them does not change fk: load another MJCF).
    """

    mx: mjx.Model
    q_min: jax.Array
    q_max: jax.Array
    q_rest: jax.Array
    chain_pos: jax.Array
    chain_rot: jax.Array
    joint_axis: jax.Array
    mj_model: mujoco.MjModel
    ee_site: int
    chain: tuple = ()

    def replace(self, **changes) -> "Robot":
        """A copy with the given fields replaced."""
        return dataclasses.replace(self, **changes)


class _Static:
    """A Robot's pytree metadata: the MJX model's tree structure and the static fields.

    Hashed once, and equal to itself by identity first: a jitted call compares
    the metadata of its arguments with the cached ones, and comparing two MJX
    model structures field by field costs about half a millisecond.
    """

    __slots__ = ("mx_def", "mj_model", "ee_site", "chain", "_hash")

    def __init__(self, mx_def, mj_model, ee_site, chain):
        self.mx_def, self.mj_model, self.ee_site, self.chain = mx_def, mj_model, ee_site, chain
        self._hash = hash((mx_def, id(mj_model), ee_site, chain))

    def _key(self):
        return self.mx_def, self.mj_model, self.ee_site, self.chain

    def __hash__(self):
        return self._hash

    def __eq__(self, other):
        return self is other or (isinstance(other, _Static) and self._hash == other._hash and self._key() == other._key())


_ARRAY_FIELDS = ("q_min", "q_max", "q_rest", "chain_pos", "chain_rot", "joint_axis")


def _robot_flatten(robot: Robot):
    """(children, metadata) of a Robot; the MJX model is flattened once per Robot and cached on it.

    Flattening ``mjx.Model`` walks its ~130 fields in Python (about 0.4 ms on
    this project's CPU): done on every call, it was most of a jitted fk's time
    at batch 1M on a GPU.
    """
    cached = robot.__dict__.get("_flat")
    if cached is None:
        mx_leaves, mx_def = jax.tree_util.tree_flatten(robot.mx)
        cached = (tuple(mx_leaves), _Static(mx_def, robot.mj_model, robot.ee_site, robot.chain))
        object.__setattr__(robot, "_flat", cached)
    mx_leaves, static = cached
    return mx_leaves + tuple(getattr(robot, f) for f in _ARRAY_FIELDS), static


def _robot_unflatten(static: _Static, children) -> Robot:
    children = tuple(children)
    n = static.mx_def.num_leaves
    robot = Robot(static.mx_def.unflatten(children[:n]), *children[n:], mj_model=static.mj_model,
                  ee_site=static.ee_site, chain=static.chain)
    object.__setattr__(robot, "_flat", (children[:n], static))
    return robot


jax.tree_util.register_pytree_node(Robot, _robot_flatten, _robot_unflatten)


def _quat_to_mat(quat: np.ndarray) -> np.ndarray:
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, np.asarray(quat, float) / np.linalg.norm(quat))
    return m.reshape(3, 3)


def _chain(m: mujoco.MjModel, site: int):
    """Bodies from the base to the site's body, checked to be a hinge chain."""
    bodies = []
    b = int(m.site_bodyid[site])
    while b != 0:
        bodies.append(b)
        b = int(m.body_parentid[b])
    bodies.reverse()
    jointed = [b for b in bodies if m.body_jntnum[b] > 0]
    if len(jointed) != N_JOINTS:
        raise ValueError(f"expected {N_JOINTS} jointed bodies to the ee site, got {len(jointed)}")
    for i, b in enumerate(jointed):
        j = int(m.body_jntadr[b])
        if m.body_jntnum[b] != 1 or m.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
            raise ValueError(f"body {m.body(b).name!r} must carry exactly one hinge joint")
        if m.jnt_qposadr[j] != i or np.any(m.jnt_pos[j] != 0):
            raise ValueError(f"joint {m.joint(j).name!r} must be qpos[{i}] at its body origin")
    return bodies


def load_panda(xml_path: str | os.PathLike | None = None) -> Robot:
    """Load the Panda of assets/panda/ (or another 7-hinge-chain MJCF).

    Args:
        xml_path: MJCF file; defaults to ``assets/panda/panda.xml``.

    Returns:
        A ``Robot`` pytree holding the MJX model, joint limits and the chain.
    """
    path = Path(xml_path) if xml_path is not None else PANDA_XML
    if not path.is_file():
        raise FileNotFoundError(f"Panda MJCF not found: {path}")
    m = mujoco.MjModel.from_xml_path(str(path))
    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, EE_SITE)
    if site < 0:
        raise ValueError(f"{path} has no site named {EE_SITE!r}")
    bodies = _chain(m, site)
    jointed = [b for b in bodies if m.body_jntnum[b] > 0]
    # Fixed bodies between jointed ones are folded into the next offset.
    pos, rot = [], []
    p_acc, r_acc = np.zeros(3), np.eye(3)
    for b in bodies:
        r_b = _quat_to_mat(m.body_quat[b])
        p_acc = p_acc + r_acc @ m.body_pos[b]
        r_acc = r_acc @ r_b
        if b in jointed:
            pos.append(p_acc)
            rot.append(r_acc)
            p_acc, r_acc = np.zeros(3), np.eye(3)
    pos.append(p_acc + r_acc @ m.site_pos[site])
    rot.append(r_acc @ _quat_to_mat(m.site_quat[site]))
    axes = np.stack([m.jnt_axis[m.body_jntadr[b]] for b in jointed])
    lim = m.jnt_range[:N_JOINTS].astype(np.float32)
    pos, rot = np.stack(pos), np.stack(rot)
    chain = tuple(
        tuple(tuple(_snap(v) for v in row) for row in a) if a.ndim == 2 else
        tuple(tuple(tuple(_snap(v) for v in row) for row in mat) for mat in a)
        for a in (pos, rot, axes)
    )
    return Robot(
        mx=mjx.put_model(m),
        q_min=jnp.asarray(lim[:, 0]),
        q_max=jnp.asarray(lim[:, 1]),
        q_rest=jnp.asarray(Q_READY, jnp.float32),
        chain_pos=jnp.asarray(pos, jnp.float32),
        chain_rot=jnp.asarray(rot, jnp.float32),
        joint_axis=jnp.asarray(axes, jnp.float32),
        mj_model=m,
        ee_site=int(site),
        chain=chain,
    )


def check_last_dim(name: str, a, n: int):
    """Raise ValueError unless ``a`` has shape (..., n)."""
    shape = np.shape(a)
    if len(shape) == 0 or shape[-1] != n:
        raise ValueError(f"{name} must have shape (..., {n}), got {tuple(shape)}")


def check_finite(name: str, a) -> None:
    """Raise ValueError naming the batch index of the first non-finite vector of ``a`` (..., n); no-op under tracing.

    Device arrays are checked on the device (one scalar comes back).
    """
    if isinstance(a, jax.core.Tracer):
        return
    if isinstance(a, jax.Array):
        if bool(jnp.isfinite(a).all()):
            return
        a = np.asarray(a)
    try:
        x = np.asarray(a, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must hold numbers, got {type(a).__name__}") from None
    bad = ~np.isfinite(x)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])[:-1]  # the batch index of the vector
        raise ValueError(f"{name} has non-finite values at index {idx}: {x[idx]}")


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

_Num = Union[float, jax.Array]  # a trace-time constant or an array of the batch shape


def _snap(v: float) -> float:
    """Round the rounding noise of the MJCF's quaternions (~1e-17) to exactly 0 or +-1."""
    for exact in (0.0, 1.0, -1.0):
        if abs(v - exact) < 1e-12:
            return exact
    return float(v)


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
        [_add(_add(_snap(axis[i] * axis[j]), _mul(_snap(float(i == j) - axis[i] * axis[j]), c)), _mul(k[i][j], s))
         for j in range(3)]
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
    out per joint; the polynomial form fuses (bench/gpu_probe_h100_4.json).
    """
    if style == "poly":
        return [sincos_poly(q[..., i]) for i in range(N_JOINTS)]
    return [(jnp.cos(q[..., i]), jnp.sin(q[..., i])) for i in range(N_JOINTS)]


def _style() -> str:
    """The chain's form for the default backend: "xla" on CPUs, "poly" elsewhere."""
    return "xla" if jax.default_backend() == "cpu" else "poly"


_PIO2_HI = 1.5707963705062866  # pi/2 split for Cody-Waite reduction in float32
_PIO2_LO = -4.371139000186243e-08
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


def fk_pose(robot: Robot, q: Float[ArrayLike, "*batch 7"]) -> tuple[Float[Array, "*batch 3"], Float[Array, "*batch 3 3"]]:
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


def sample_q(robot: Robot, key: jax.Array, shape: tuple[int, ...] = ()) -> jax.Array:
    """Uniform in-limit joint angles of shape shape + (7,) [rad]."""
    u = jax.random.uniform(key, shape + (N_JOINTS,))
    return robot.q_min + u * (robot.q_max - robot.q_min)


@functools.lru_cache(maxsize=None)
def joint_limits() -> tuple[np.ndarray, np.ndarray]:
    """(q_min (7,), q_max (7,)) [rad]: the joint ranges of assets/panda/panda.xml (CPU MuJoCo, no JAX)."""
    r = mujoco.MjModel.from_xml_path(str(PANDA_XML)).jnt_range[:N_JOINTS]
    return r[:, 0].copy(), r[:, 1].copy()


@functools.lru_cache(maxsize=None)
def default_robot() -> Robot:
    """The Panda of assets/panda/, loaded once per process."""
    return load_panda()


def fk_jac(robot: Robot, q: Float[ArrayLike, "*batch 7"]) -> tuple[Float[Array, "*batch 3"], Float[Array, "*batch 3 7"]]:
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
    # evaluates each of the 24 operands separately (the chain 24 times over):
    # 2.3x on an H100 at batch 10M, and IK 1.2x (bench/gpu_probe_h100_3.json).
    vals = jax.lax.optimization_barrier(vals)
    jac = jnp.stack([jnp.stack(vals[3 + N_JOINTS * k: 3 + N_JOINTS * (k + 1)], axis=-1) for k in range(3)], axis=-2)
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

    flat = list(x) + [v for row in r_ee for v in row] + [c[k] for k in range(3) for c in cols] + \
        [w[k] for k in range(3) for w in axes]
    vals = jax.lax.optimization_barrier([_as_array(v, batch, dtype) for v in flat])  # as in fk_jac
    n = N_JOINTS
    p = jnp.stack(vals[:3], axis=-1)
    r = jnp.stack([jnp.stack(vals[3 + 3 * i: 6 + 3 * i], axis=-1) for i in range(3)], axis=-2)
    j_pos = jnp.stack([jnp.stack(vals[12 + n * k: 12 + n * (k + 1)], axis=-1) for k in range(3)], axis=-2)
    j_rot = jnp.stack([jnp.stack(vals[12 + 3 * n + n * k: 12 + 3 * n + n * (k + 1)], axis=-1) for k in range(3)], axis=-2)
    return p, r, j_pos, j_rot
