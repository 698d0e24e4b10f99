"""The arm's model: its MJCF, the kinematic chain read from it, joint limits and input checks.

``load_panda`` compiles the MJCF with CPU MuJoCo, puts it on the device with MJX and reads the serial
chain from the base to the end-effector site; ``Robot`` is the pytree that carries both to jitted code.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import io
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from bcjax._util.errors import InvalidArgumentError, MissingFileError

# mujoco.mjx prints "Failed to import warp" when its optional warp backend is
# absent; bcjax uses MJX's JAX backend only, so that line is noise.
with contextlib.redirect_stdout(io.StringIO()):
    from mujoco import mjx


def _assets_dir() -> Path:
    """assets/panda/: inside an installed wheel (bcjax/_assets/panda) or in a checkout (../assets/panda)."""
    here = Path(__file__).resolve().parent.parent  # the bcjax package
    for d in (here / "_assets" / "panda", here.parent / "assets" / "panda"):
        if (d / "panda.xml").is_file():
            return d
    raise MissingFileError(
        f"the Panda MJCF is missing: neither {here / '_assets' / 'panda'} nor "
        f"{here.parent / 'assets' / 'panda'} holds panda.xml (a broken install?)"
    )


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

    def replace(self, **changes) -> Robot:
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
        return self is other or (
            isinstance(other, _Static) and self._hash == other._hash and self._key() == other._key()
        )


_ARRAY_FIELDS = ("q_min", "q_max", "q_rest", "chain_pos", "chain_rot", "joint_axis")


def _robot_flatten(robot: Robot):
    """(children, metadata) of a Robot; the MJX model is flattened once per Robot and cached on it.

    Flattening ``mjx.Model`` walks its ~130 fields in Python: done on every
    call, it would be most of a jitted fk's time on a GPU, even at large batches.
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
    robot = Robot(
        static.mx_def.unflatten(children[:n]),
        *children[n:],
        mj_model=static.mj_model,
        ee_site=static.ee_site,
        chain=static.chain,
    )
    object.__setattr__(robot, "_flat", (children[:n], static))
    return robot


jax.tree_util.register_pytree_node(Robot, _robot_flatten, _robot_unflatten)


def _quat_to_mat(quat: np.ndarray) -> np.ndarray:
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, np.asarray(quat, float) / np.linalg.norm(quat))
    return m.reshape(3, 3)


def _snap(v: float) -> float:
    """Round the rounding noise of the MJCF's quaternions (~1e-17) to exactly 0 or +-1."""
    for exact in (0.0, 1.0, -1.0):
        if abs(v - exact) < 1e-12:
            return exact
    return float(v)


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
        raise InvalidArgumentError(f"expected {N_JOINTS} jointed bodies to the ee site, got {len(jointed)}")
    for i, b in enumerate(jointed):
        j = int(m.body_jntadr[b])
        if m.body_jntnum[b] != 1 or m.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
            raise InvalidArgumentError(f"body {m.body(b).name!r} must carry exactly one hinge joint")
        if m.jnt_qposadr[j] != i or np.any(m.jnt_pos[j] != 0):
            raise InvalidArgumentError(f"joint {m.joint(j).name!r} must be qpos[{i}] at its body origin")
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
        raise MissingFileError(f"Panda MJCF not found: {path}")
    m = mujoco.MjModel.from_xml_path(str(path))
    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, EE_SITE)
    if site < 0:
        raise InvalidArgumentError(f"{path} has no site named {EE_SITE!r}")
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
        tuple(tuple(_snap(v) for v in row) for row in a)
        if a.ndim == 2
        else tuple(tuple(tuple(_snap(v) for v in row) for row in mat) for mat in a)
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
        raise InvalidArgumentError(f"{name} must have shape (..., {n}), got {tuple(shape)}")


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
        raise InvalidArgumentError(f"{name} must hold numbers, got {type(a).__name__}") from None
    bad = ~np.isfinite(x)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])[:-1]  # the batch index of the vector
        raise InvalidArgumentError(f"{name} has non-finite values at index {idx}: {x[idx]}")


def sample_q(robot: Robot, key: jax.Array, shape: tuple[int, ...] = ()) -> jax.Array:
    """Uniform in-limit joint angles of shape shape + (7,) [rad]."""
    u = jax.random.uniform(key, shape + (N_JOINTS,))
    return robot.q_min + u * (robot.q_max - robot.q_min)


@functools.cache
def joint_limits() -> tuple[np.ndarray, np.ndarray]:
    """(q_min (7,), q_max (7,)) [rad]: the joint ranges of assets/panda/panda.xml (CPU MuJoCo, no JAX)."""
    r = mujoco.MjModel.from_xml_path(str(PANDA_XML)).jnt_range[:N_JOINTS]
    return r[:, 0].copy(), r[:, 1].copy()


@functools.cache
def default_robot() -> Robot:
    """The Panda of assets/panda/, loaded once per process."""
    return load_panda()
