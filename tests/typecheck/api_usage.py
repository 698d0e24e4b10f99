"""The public API as a user's code calls it, for the type checker (`make typecheck`; not run by pytest).

mypy reads the real signatures behind bcjax's lazy names (bcjax/__init__.py's TYPE_CHECKING imports)
and checks that these calls and the types of their results fit together.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

import bcjax


def kinematics(robot: bcjax.Robot) -> jax.Array:
    q = jnp.asarray(bcjax.Q_READY)
    x: jax.Array = bcjax.fk(robot, q)
    pos, rot = bcjax.fk_pose(robot, q)
    res: bcjax.IKResult = bcjax.ik(robot, x[None], tool_axis=(0.0, 0.0, -1.0))
    q2: jax.Array = bcjax.refine(robot, x[None], res.q, steps=2)
    return x + pos + rot[..., 0] + q2[0, :3] + res.err.sum()


def policy(pi: bcjax.Policy, x: jax.Array) -> jax.Array:
    q = pi(x)
    q2 = bcjax.policy(pi.params, x)
    loss = lambda p: jnp.sum((bcjax.policy(p, x) - q) ** 2)  # noqa: E731
    grads = jax.grad(loss)(pi.params)
    return q2 + jax.tree_util.tree_leaves(grads)[0].sum()


def simulation(robot: bcjax.Robot, q: jax.Array, key: jax.Array) -> jax.Array:
    traj: bcjax.Rollout = bcjax.rollout(robot, q, key, sigma=0.5, horizon=10)
    term = bcjax.sde_loss(robot, q, jnp.zeros(q.shape[:-1] + (3,)), key, bcjax.SDEConfig(sigma=0.5))
    return traj.qpos[..., -1, :].sum() + term


def data(path: str) -> np.ndarray:
    ds: bcjax.Dataset = bcjax.load_dataset(path)
    return ds.x


def errors() -> str:
    try:
        bcjax.load_policy("no/such/run")
    except bcjax.BcjaxError as e:
        return str(e)
    return bcjax.__version__


def main() -> None:
    robot = bcjax.load_panda()
    kinematics(robot)
