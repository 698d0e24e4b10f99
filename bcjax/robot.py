"""The Panda model: MJCF loading, joint limits and forward kinematics.

``fk`` evaluates the serial chain from the base to the ``ee`` site (the hand
origin) directly on the arrays of the ``mjx.Model`` (``body_pos``,
``body_quat``, ``jnt_axis``, ``site_pos``): the same transforms that
``mjx.kinematics`` composes, but only for the seven bodies on the chain, with
no quaternion normalisation, geoms or other sites. It matches CPU MuJoCo to
float32 rounding (tests/test_robot.py) and is several times faster than a full
``mjx.kinematics`` call (``python -m bcjax.bench fk`` reports both).
``fk_mjx`` is the full ``mjx.kinematics`` path, kept as a reference.
"""

from __future__ import annotations

import contextlib
import functools
import io
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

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


@struct.dataclass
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
    """

    mx: mjx.Model
    q_min: jax.Array
    q_max: jax.Array
    q_rest: jax.Array
    chain_pos: jax.Array
    chain_rot: jax.Array
    joint_axis: jax.Array
    mj_model: mujoco.MjModel = struct.field(pytree_node=False)
    ee_site: int = struct.field(pytree_node=False)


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
    return Robot(
        mx=mjx.put_model(m),
        q_min=jnp.asarray(lim[:, 0]),
        q_max=jnp.asarray(lim[:, 1]),
        q_rest=jnp.asarray(Q_READY, jnp.float32),
        chain_pos=jnp.asarray(np.stack(pos), jnp.float32),
        chain_rot=jnp.asarray(np.stack(rot), jnp.float32),
        joint_axis=jnp.asarray(axes, jnp.float32),
        mj_model=m,
        ee_site=int(site),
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


def _axis_angle(axis: jax.Array, angle: jax.Array) -> jax.Array:
    """Rotation matrices (..., 3, 3) about unit ``axis`` (3,) by ``angle`` (...) [rad]."""
    k = jnp.array(
        [[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]],
        dtype=angle.dtype,
    )
    s, c = jnp.sin(angle)[..., None, None], jnp.cos(angle)[..., None, None]
    return jnp.eye(3, dtype=angle.dtype) + s * k + (1.0 - c) * (k @ k)


#: float32 matrix products at full precision: on GPUs XLA's default would use
#: TF32 (about 1e-3 relative), far too coarse for millimetre kinematics.
PRECISION = "highest"


def _walk_chain(robot: Robot, q: jax.Array):
    """Walk the chain: (x_ee (..., 3), R_ee (..., 3, 3), joint origins [7 x (..., 3)], world axes [7 x (..., 3)])."""
    check_last_dim("q", q, N_JOINTS)
    q = jnp.asarray(q)
    dtype = jnp.result_type(q.dtype, jnp.float32)
    q = q.astype(dtype)
    pos = robot.chain_pos.astype(dtype)
    rot = robot.chain_rot.astype(dtype)
    with jax.default_matmul_precision(PRECISION):
        p = jnp.zeros(q.shape[:-1] + (3,), dtype)
        r = jnp.broadcast_to(jnp.eye(3, dtype=dtype), q.shape[:-1] + (3, 3))
        origins, axes = [], []
        for i in range(N_JOINTS):
            p = p + jnp.einsum("...ij,j->...i", r, pos[i])
            r = r @ rot[i]
            axis = robot.joint_axis[i].astype(dtype)
            origins.append(p)
            axes.append(jnp.einsum("...ij,j->...i", r, axis))
            r = r @ _axis_angle(axis, q[..., i])
        x = p + jnp.einsum("...ij,j->...i", r, pos[N_JOINTS])
        return x, r @ rot[N_JOINTS], origins, axes


def fk_pose(robot: Robot, q: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Hand-origin pose in the base frame.

    Args:
        robot: From ``load_panda``.
        q: Joint angles, shape (..., 7) [rad].

    Returns:
        ``(p_base_ee, R_base_ee)``: position (..., 3) [m] and rotation (..., 3, 3).
    """
    x, r_ee, _, _ = _walk_chain(robot, q)
    return x, r_ee


def fk(robot: Robot, q: jax.Array) -> jax.Array:
    """Forward kinematics of the hand origin (the project's end-effector point).

    Args:
        robot: From ``load_panda``.
        q: Joint angles, shape (..., 7) [rad], any leading batch shape.

    Returns:
        Hand-origin positions in the base frame, shape (..., 3) [m].

    Raises:
        ValueError: if the last dimension of ``q`` is not 7.
    """
    return fk_pose(robot, q)[0]


def fk_mjx(robot: Robot, q: jax.Array) -> jax.Array:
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


def fk_jac(robot: Robot, q: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Hand-origin position and its positional Jacobian in one pass.

    For hinge i with world axis a_i through the point p_i, column i of the
    Jacobian is a_i x (p_ee - p_i) (the same quantity as MuJoCo's mj_jacSite).

    Args:
        robot: From ``load_panda``.
        q: Joint angles, shape (..., 7) [rad].

    Returns:
        ``(x, J)``: positions (..., 3) [m] and Jacobians (..., 3, 7) [m/rad].
    """
    x, _, origins, axes = _walk_chain(robot, q)
    cols = [jnp.cross(a, x - o) for a, o in zip(axes, origins)]
    return x, jnp.stack(cols, axis=-1)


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
    x, r_ee, origins, axes = _walk_chain(robot, q)
    cols = [jnp.cross(a, x - o) for a, o in zip(axes, origins)]
    return x, r_ee, jnp.stack(cols, axis=-1), jnp.stack(axes, axis=-1)
