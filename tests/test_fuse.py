"""bcjax.sim.fuse: a function evaluated as scalar arithmetic, against lax's own ops, the function as written and MJX's step."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bcjax.robot.chain import default_robot
from bcjax.sim import dynamics as sim
from bcjax.sim import fuse


def _rand(key, shape):
    return jax.random.normal(jax.random.PRNGKey(key), shape, jnp.float32)


@pytest.mark.parametrize(
    "shapes, dims",
    [
        (((3,), (3,)), (((0,), (0,)), ((), ()))),  # dot of vectors
        (((3, 3), (3,)), (((1,), (0,)), ((), ()))),  # matrix-vector
        (((6, 7), (7, 5)), (((1,), (0,)), ((), ()))),  # matrix-matrix
        (((4, 3, 3), (4, 3)), (((2,), (1,)), ((0,), (0,)))),  # batched, as MJX's rotations
        (((2, 4, 3), (3, 2, 5)), (((2,), (0,)), ((0,), (1,)))),  # batch axes in different places
        (((2, 3, 4), (4, 3, 5)), (((1, 2), (1, 0)), ((), ()))),  # two contracted axes
    ],
)
def test_dot_general_matches_lax(shapes, dims):
    x, y = _rand(0, shapes[0]), _rand(1, shapes[1])
    want = jax.lax.dot_general(x, y, dims, precision=jax.lax.Precision.HIGHEST)
    got = fuse.scalarise(lambda a, b: jax.lax.dot_general(a, b, dims))(x, y)
    assert got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)


def _check(f, *args, rtol=1e-5, atol=1e-6):
    want = jax.jit(jax.vmap(f))(*args)
    got = jax.jit(jax.vmap(fuse.scalarise(f)))(*args)
    for g, w in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
        assert g.shape == w.shape and g.dtype == w.dtype
        np.testing.assert_allclose(g, w, rtol=rtol, atol=atol)


TABLE = np.array([[0.0, 1.0, 2.0], [3.0, 0.0, 5.0], [6.0, 7.0, 0.0], [1.5, -2.0, 0.5]], np.float32)
IDX = np.array([2, 0, 3, 3, 1])


@pytest.mark.parametrize(
    "name, f",
    [
        (
            "gather and scatter-add at constant indices (one repeated)",
            lambda x: jnp.zeros(4).at[IDX].add(x[:5] * x[1:]) + x[IDX].sum(),
        ),
        ("scatter (overwrite)", lambda x: x.at[np.array([1, 4])].set(x[0] * 2.0)),
        (
            "concatenate, pad, reverse, transpose",
            lambda x: (
                jnp.concatenate([jnp.pad(x[:3], (2, 1)), x[::-1]]) + jnp.tile(x[:2], 6).reshape(3, 4).T.reshape(12)
            ),
        ),
        (
            "reductions and cumsum",
            lambda x: jnp.stack([x.sum(), x.max(), x.min(), jnp.cumsum(x)[-2], jnp.cumsum(x[::-1])[3]]),
        ),
        ("a product with a constant sparse table", lambda x: TABLE @ (jnp.sin(x[:3]) + (TABLE.T @ TABLE) @ x[3:6])),
        (
            "select, comparisons, integer arithmetic",
            lambda x: (
                jnp.where(x > 0.1, jnp.sqrt(jnp.abs(x)), -x) + (jnp.arange(6) % 4).astype(jnp.float32) * jnp.floor(x)
            ),
        ),
        ("data-dependent indices (evaluated as written)", lambda x: x[jnp.argmax(x)] * x + jnp.sort(x)),
    ],
)
def test_matches_as_written(name, f):
    _check(f, _rand(0, (5, 6)))


def test_constant_zeros_cost_nothing():
    """The product with TABLE (3 zeros and a one in 12) issues only the nonzero terms: 8 products (the one is
    free) and 5 sums for 4 rows."""
    jaxpr = jax.make_jaxpr(fuse.scalarise(lambda x: TABLE @ x))(jnp.ones(3))
    ops = [e.primitive.name for e in jaxpr.jaxpr.eqns]
    assert ops.count("mul") == 8 and ops.count("add") == 5, ops
    assert "dot_general" not in ops


def test_gradient_matches_as_written():
    f = lambda x: jnp.sum(jnp.linalg.cholesky(jnp.outer(x, x) + 4 * jnp.eye(4)) @ jnp.sin(x))  # noqa: E731
    x = _rand(1, (3, 4))
    want = jax.vmap(jax.grad(f))(x)
    got = jax.vmap(jax.grad(fuse.scalarise(f)))(x)
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5)


def test_traced_constants_are_staged():
    """Arrays closed over under jit (here the table, passed as an argument) are traced, not constants:
    the result is the same."""
    x = _rand(2, (5, 3))

    @jax.jit
    def run(table, x):
        return jax.vmap(fuse.scalarise(lambda v: jnp.tanh(table @ v)))(x)

    np.testing.assert_allclose(run(TABLE, x), jax.vmap(lambda v: jnp.tanh(TABLE @ v))(x), rtol=1e-5, atol=1e-6)


def _spd(key, n, batch=()):
    a = _rand(key, batch + (n, n))
    return a @ jnp.swapaxes(a, -1, -2) + n * jnp.eye(n)


def test_cholesky_matches_lax():
    a = _spd(2, 7, (3,))
    got = fuse.scalarise(lambda m: jax.lax.linalg.cholesky(m, symmetrize_input=False))(a)
    np.testing.assert_allclose(got, jax.lax.linalg.cholesky(a, symmetrize_input=False), rtol=1e-5, atol=1e-5)
    assert np.all(np.triu(np.asarray(got)[0], 1) == 0.0)


@pytest.mark.parametrize("left_side", [True, False])
@pytest.mark.parametrize("lower", [True, False])
@pytest.mark.parametrize("transpose_a", [True, False])
@pytest.mark.parametrize("unit", [True, False])
def test_triangular_solve_matches_lax(left_side, lower, transpose_a, unit):
    a = _rand(3, (2, 5, 5)) + 5 * jnp.eye(5)  # both triangles filled: only one may be read
    b = _rand(4, (2, 5, 3) if left_side else (2, 3, 5))
    kw = dict(left_side=left_side, lower=lower, transpose_a=transpose_a, unit_diagonal=unit)
    want = jax.lax.linalg.triangular_solve(a, b, **kw)
    got = fuse.scalarise(lambda a_, b_: jax.lax.linalg.triangular_solve(a_, b_, **kw))(a, b)
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5)


def test_large_ops_are_left_alone():
    x = _rand(5, (4, fuse.SMALL + 1))
    jaxpr = jax.make_jaxpr(fuse.scalarise(lambda a: a @ a.T))(x)
    assert any(e.primitive.name == "dot_general" for e in jaxpr.jaxpr.eqns)
    jaxpr = jax.make_jaxpr(fuse.scalarise(lambda a: a[:, :3] @ a[:3, :4]))(x)
    assert not any(e.primitive.name == "dot_general" for e in jaxpr.jaxpr.eqns)


@pytest.fixture(scope="module")
def robot():
    return default_robot()


def test_fused_plant_step_matches_mjx_with_derivatives(robot):
    """One control period of the impedance law with feedforward, fused and as written: values and derivatives."""
    m = sim.sim_model(robot, "impedance")
    k = jax.random.split(jax.random.PRNGKey(6), 4)
    q = jnp.clip(jnp.asarray(robot.q_rest) + 0.3 * jax.random.normal(k[0], (8, 7)), robot.q_min, robot.q_max)
    qd = jax.random.normal(k[1], (8, 7))
    q_d = q + 0.05 * jax.random.normal(k[2], (8, 7))
    qdd = jax.random.normal(k[3], (8, 7))
    mass = jax.vmap(lambda a: jnp.eye(7) * 0.5 + 0.01 * jnp.outer(a, a))(qd)

    def run(fused, q_d):
        period = sim.plant(m, "impedance", True, fused)
        s = jax.vmap(lambda *a: period(sim.PlantState(*a[:3]), *a[3:]))(q, qd, mass, q_d, qd, qdd, jnp.zeros_like(q))
        return s

    # Values and derivatives along one direction of the commands, in one program per path (forward
    # mode: the rewritten ops' rules are JAX's own, so reverse mode, their transpose, follows).
    tangent = jax.random.normal(jax.random.PRNGKey(8), q_d.shape)
    both = lambda fused: jax.jit(lambda c: jax.jvp(lambda c_: run(fused, c_), (c,), (tangent,)))  # noqa: E731
    (a, da), (b, db) = both(False)(q_d), both(True)(q_d)
    for x, y in zip(a, b):
        np.testing.assert_allclose(y, x, rtol=1e-5, atol=1e-5)
    assert float(jnp.abs(a.qvel - qd).max()) > 1e-3  # the step moved the arm
    assert float(jnp.abs(da.qvel).max()) > 1.0
    np.testing.assert_allclose(db.qvel, da.qvel, rtol=1e-4, atol=1e-4 * float(jnp.abs(da.qvel).max()))
    # reverse mode, through the checkpoint: the gradient of a weighted sum of the new state
    w = jax.random.normal(jax.random.PRNGKey(9), q.shape)
    grad = lambda fused: jax.jit(jax.grad(lambda c: jnp.sum(w * run(fused, c).qvel)))  # noqa: E731
    ga, gb = grad(False)(q_d), grad(True)(q_d)
    assert float(jnp.abs(ga).max()) > 1.0
    np.testing.assert_allclose(gb, ga, rtol=1e-4, atol=1e-4 * float(jnp.abs(ga).max()))


def test_fused_rollout_matches_mjx(robot, monkeypatch):
    """A noisy 40-step rollout of command sequences through the fused step equals the one through mjx.step."""
    k = jax.random.split(jax.random.PRNGKey(7), 2)
    q_cmd = jnp.asarray(robot.q_rest) + 0.2 * jnp.sin(jnp.linspace(0, 3, 40))[:, None] * jax.random.normal(
        k[0], (3, 1, 7)
    )

    def roll():
        return np.asarray(sim.rollout(robot, q_cmd, k[1], sigma=0.5).qpos)

    monkeypatch.setattr(sim, "fused_step", lambda: False)
    want = roll()
    monkeypatch.setattr(sim, "fused_step", lambda: True)
    got = roll()
    assert np.abs(want - want[:, :1]).max() > 1e-2
    np.testing.assert_allclose(got, want, atol=2e-5)


def test_fuse_env_switch(monkeypatch):
    monkeypatch.setenv(sim.FUSE_ENV, "1")
    assert sim.fused_step()
    monkeypatch.setenv(sim.FUSE_ENV, "0")
    assert not sim.fused_step()
    monkeypatch.setenv(sim.FUSE_ENV, "yes")
    with pytest.raises(ValueError, match="BCJAX_FUSE must be 0 or 1, got 'yes'"):
        sim.fused_step()
