"""Property-based tests (hypothesis) of the public contracts: fk, ik, policy, rollout (and refine, if present).

For each entry point:
- any leading batch shape ((), (N,), (A, B)) and input dtype (float32 or float64) gives the same
  result as a loop over the single inputs, to an explicit tolerance;
- outputs stay inside the joint limits for any finite input (policy and IK), and finite (rollout);
- a wrong last dimension or a non-finite input raises a ValueError that names the argument.

Every new input shape is an XLA compile (seconds on 2 cores, tens of seconds for an MJX rollout),
so shapes come from small fixed sets shared by the examples, examples are few and derandomized
(the same examples every run, so CI is reproducible), and the rollout property runs one compiled
program of fixed shape whose values hypothesis draws.
"""

import bcjax  # noqa: I001  (first: sets XLA_FLAGS before jax starts)

import jax
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from bcjax.model.network import init_params

#: Few derandomized examples without a per-example deadline (the first example of a shape compiles).
FAST = settings(max_examples=12, deadline=None, derandomize=True, database=None)  # writes nothing into the tree

#: Leading batch shapes: ((), (N,), (A, B)) from a small fixed set, so compiles are shared.
BATCH_SHAPES = [(), (1,), (2,), (3,), (1, 3), (3, 1), (2, 3)]
#: For IK (ik_jit compiles per flattened size): flattened sizes 1 and 3 only.
IK_BATCH_SHAPES = [(), (1,), (3,), (1, 3), (3, 1)]
DTYPES = [np.float32, np.float64]
#: Any finite float32 value, up to +-3.4e38.
ANY_FINITE = st.floats(allow_nan=False, allow_infinity=False, width=32)
WRONG_DIMS = [0, 1, 2, 4, 6, 8]


def _array(shape, elements, dtype=np.float32):
    return hnp.arrays(dtype, shape, elements=elements)


@st.composite
def batched(draw, n, shapes, lo, hi):
    """(x (*batch, n), batch) with batch from ``shapes``, dtype float32 or float64, values in [lo, hi]."""
    batch = draw(st.sampled_from(shapes))
    dtype = draw(st.sampled_from(DTYPES))
    x = draw(_array(batch + (n,), st.floats(lo, hi, width=32), dtype))
    return x, batch


@st.composite
def wrong_last_dim(draw, n):
    """An array (*batch, d) with d != n (or a scalar)."""
    batch = draw(st.sampled_from([(), (2,), (2, 3)]))
    d = draw(st.sampled_from([d for d in WRONG_DIMS if d != n]))
    shape = draw(st.sampled_from([batch + (d,), ()]))
    return np.zeros(shape, np.float32)


@st.composite
def with_non_finite(draw, n, shapes, lo, hi):
    """A finite (*batch, n) array with one entry replaced by nan, +inf or -inf."""
    x, batch = draw(batched(n, shapes, lo, hi))
    flat = x.reshape(-1)
    i = draw(st.integers(0, flat.size - 1))
    flat[i] = draw(st.sampled_from([np.nan, np.inf, -np.inf]))
    return flat.reshape(x.shape)


def _loop(fn, x, n_in):
    """fn applied to each single input x[idx] (n_in,), stacked back into the batch shape."""
    batch = x.shape[:-1]
    outs = [np.asarray(fn(x[idx])) for idx in np.ndindex(*batch)] if batch else [np.asarray(fn(x))]
    return np.stack(outs).reshape(batch + outs[0].shape)


def _q_limits(robot):
    return np.asarray(robot.q_min), np.asarray(robot.q_max)


# --- fk ----------------------------------------------------------------------------------------


@FAST
@given(batched(7, BATCH_SHAPES, -6.25, 6.25))
def test_fk_batch_equals_loop(robot, fk_jit, qb):
    """fk of any batch shape and input dtype equals fk of each single q, to 1e-6 m."""
    q, batch = qb
    x = np.asarray(fk_jit(robot, q))
    assert x.shape == batch + (3,)
    np.testing.assert_allclose(x, _loop(lambda qi: fk_jit(robot, qi), q, 7), rtol=0, atol=1e-6)


@FAST
@given(wrong_last_dim(7))
def test_fk_wrong_last_dim_raises(robot, q):
    """fk raises a ValueError naming q for any last dimension other than 7."""
    with pytest.raises(ValueError, match=r"q must have shape \(\.\.\., 7\)"):
        bcjax.fk(robot, q)


# --- ik ----------------------------------------------------------------------------------------

#: Short solves: the consistent branch only (no random restarts), 5 iterations.
IK_OPTS = bcjax.IKOptions(iters=5, restarts=0)


@FAST
@given(batched(3, IK_BATCH_SHAPES, -1.0, 1.0))
def test_ik_batch_equals_loop(robot, xb):
    """ik of any batch shape and dtype equals ik of each single target: q to 1e-5 rad, err to 1e-6 m."""
    x, batch = xb
    res = bcjax.ik_jit(robot, x, opts=IK_OPTS)
    assert res.q.shape == batch + (7,) and res.err.shape == batch
    q_loop = _loop(lambda xi: bcjax.ik_jit(robot, xi, opts=IK_OPTS).q, x, 3)
    err_loop = _loop(lambda xi: bcjax.ik_jit(robot, xi, opts=IK_OPTS).err[..., None], x, 3)[..., 0]
    np.testing.assert_allclose(np.asarray(res.q), q_loop, rtol=0, atol=1e-5)
    np.testing.assert_allclose(np.asarray(res.err), err_loop, rtol=0, atol=1e-6)


@FAST
@given(_array((3, 3), ANY_FINITE))
def test_ik_inside_limits_for_any_finite_target(robot, x):
    """ik returns q inside the joint limits for any finite target, even +-3e38 m."""
    q = np.asarray(bcjax.ik_jit(robot, x, opts=IK_OPTS).q)
    lo, hi = _q_limits(robot)
    assert np.all((q >= lo) & (q <= hi)), q


@FAST
@given(wrong_last_dim(3))
def test_ik_wrong_last_dim_raises(robot, x):
    """ik raises a ValueError naming x_target for any last dimension other than 3."""
    with pytest.raises(ValueError, match=r"x_target must have shape \(\.\.\., 3\)"):
        bcjax.ik_jit(robot, x, opts=IK_OPTS)


@FAST
@given(with_non_finite(3, IK_BATCH_SHAPES, -1.0, 1.0))
def test_ik_non_finite_target_raises(robot, x):
    """ik raises a ValueError naming x_target for a nan or inf anywhere in the targets."""
    with pytest.raises(ValueError, match="x_target has non-finite values"):
        bcjax.ik_jit(robot, x, opts=IK_OPTS)


# --- policy ------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def fresh_params(robot):
    """A fresh bcjax.model.init_params network (the paper's MLP, identity normalisation)."""
    return init_params(jax.random.PRNGKey(3), q_min=robot.q_min, q_max=robot.q_max)


@pytest.fixture(scope="module")
def policy_jit():
    return jax.jit(bcjax.policy)


@FAST
@given(batched(3, BATCH_SHAPES, -2.0, 2.0))
def test_policy_batch_equals_loop(fresh_params, policy_jit, xb):
    """policy of any batch shape and dtype equals policy of each single x, to 1e-6 rad."""
    x, batch = xb
    q = np.asarray(policy_jit(fresh_params, x))
    assert q.shape == batch + (7,)
    np.testing.assert_allclose(q, _loop(lambda xi: policy_jit(fresh_params, xi), x, 3), rtol=0, atol=1e-6)


@FAST
@given(_array((3, 3), ANY_FINITE))
def test_policy_inside_limits_for_any_finite_x(robot, fresh_params, policy_jit, x):
    """policy returns q inside the joint limits for any finite x, even +-3e38 m."""
    q = np.asarray(policy_jit(fresh_params, x))
    lo, hi = _q_limits(robot)
    assert np.all((q >= lo) & (q <= hi)), q


@FAST
@given(wrong_last_dim(3))
def test_policy_wrong_last_dim_raises(fresh_params, x):
    """policy raises a ValueError naming x for any last dimension other than 3."""
    with pytest.raises(ValueError, match=r"x must have shape \(\.\.\., 3\)"):
        bcjax.policy(fresh_params, x)


@FAST
@given(with_non_finite(3, BATCH_SHAPES, -1.0, 1.0))
def test_policy_non_finite_x_raises(fresh_params, x):
    """policy raises a ValueError naming x for a nan or inf anywhere in the input."""
    with pytest.raises(ValueError, match="x has non-finite values"):
        bcjax.policy(fresh_params, x)


# --- rollout -----------------------------------------------------------------------------------

#: Rollout steps of the property (each one MJX step, 2 ms).
HORIZON = 3
#: The one batch shape (A, B) of the rollout property: one compile holds the batched call and the
#: loop over single commands (lax.map of a (7,) rollout), so hypothesis only draws values.
ROLL_BATCH = (2, 3)


@pytest.fixture(scope="module")
def rollout_vs_loop():
    """jit(robot, q_cmd (2, 3, 7), key) -> (batched qpos, qvel (2, 3, T, 7), looped qpos, qvel, (N,) qpos)."""

    def run(robot, q, key):
        a = bcjax.rollout(robot, q, key, horizon=HORIZON)
        b = jax.lax.map(lambda qi: tuple(bcjax.rollout(robot, qi, key, horizon=HORIZON)), q.reshape(-1, 7))
        return a.qpos, a.qvel, b[0].reshape(a.qpos.shape), b[1].reshape(a.qvel.shape)

    return jax.jit(run)


@FAST
@given(st.sampled_from(DTYPES).flatmap(lambda dt: _array(ROLL_BATCH + (7,), st.floats(-3.5, 3.5, width=32), dt)))
def test_rollout_batch_equals_loop(robot, rollout_vs_loop, q):
    """rollout (sigma 0) of a (2, 3) batch of commands equals the loop over single commands: 1e-5 rad, 1e-3 rad/s."""
    qpos, qvel, qpos_loop, qvel_loop = (np.asarray(a) for a in rollout_vs_loop(robot, q, jax.random.PRNGKey(0)))
    assert qpos.shape == ROLL_BATCH + (HORIZON, 7)
    assert np.all(np.isfinite(qpos)) and np.all(np.isfinite(qvel))
    np.testing.assert_allclose(qpos, qpos_loop, rtol=0, atol=1e-5)
    np.testing.assert_allclose(qvel, qvel_loop, rtol=0, atol=1e-3)


@FAST
@given(_array(ROLL_BATCH + (7,), ANY_FINITE))
def test_rollout_finite_for_any_finite_command(robot, rollout_vs_loop, q):
    """rollout stays finite for any finite command (commands are clipped into the limits first)."""
    qpos, qvel, _, _ = (np.asarray(a) for a in rollout_vs_loop(robot, q, jax.random.PRNGKey(0)))
    assert np.all(np.isfinite(qpos)) and np.all(np.isfinite(qvel))


@FAST
@given(wrong_last_dim(7))
def test_rollout_wrong_last_dim_raises(robot, q):
    """rollout raises a ValueError naming q_cmd for any last dimension other than 7."""
    with pytest.raises(ValueError, match=r"q_cmd must have shape \(\.\.\., 7\)"):
        bcjax.rollout(robot, q, jax.random.PRNGKey(0), horizon=HORIZON)


# --- refine ------------------------------------------------------------------------------------

#: refine compiles per input shape: three shapes, (), (N,) and (A, B).
REFINE_BATCH_SHAPES = [(), (3,), (1, 3)]


@pytest.fixture(scope="module")
def refine_jit():
    return jax.jit(bcjax.refine, static_argnames="steps")


@st.composite
def refine_inputs(draw, elements_x, elements_q):
    """(x_target (*batch, 3), q0 (*batch, 7), batch), one dtype for both."""
    batch = draw(st.sampled_from(REFINE_BATCH_SHAPES))
    dtype = draw(st.sampled_from(DTYPES))
    return draw(_array(batch + (3,), elements_x, dtype)), draw(_array(batch + (7,), elements_q, dtype)), batch


@FAST
@given(refine_inputs(st.floats(-1.0, 1.0, width=32), st.floats(-3.5, 3.5, width=32)))
def test_refine_batch_equals_loop(robot, refine_jit, inp):
    """refine of any batch shape and dtype equals refine of each single (x_target, q0), to 1e-5 rad."""
    x, q0, batch = inp
    q = np.asarray(refine_jit(robot, x, q0, steps=2))
    assert q.shape == batch + (7,)
    single = [np.asarray(refine_jit(robot, x[i], q0[i], steps=2)) for i in np.ndindex(*batch)]
    np.testing.assert_allclose(q, np.stack(single).reshape(q.shape), rtol=0, atol=1e-5)


@FAST
@given(refine_inputs(ANY_FINITE, ANY_FINITE))
def test_refine_inside_limits_for_any_finite_input(robot, refine_jit, inp):
    """refine returns q inside the joint limits for any finite target and guess, even +-3e38."""
    x, q0, _ = inp
    q = np.asarray(refine_jit(robot, x, q0, steps=2))
    lo, hi = _q_limits(robot)
    assert np.all((q >= lo) & (q <= hi)), q


@FAST
@given(wrong_last_dim(3), wrong_last_dim(7))
def test_refine_wrong_last_dim_raises(robot, x, q0):
    """refine raises a ValueError naming the argument whose last dimension is wrong."""
    with pytest.raises(ValueError, match=r"x_target must have shape \(\.\.\., 3\)"):
        bcjax.refine(robot, x, np.zeros(7, np.float32))
    with pytest.raises(ValueError, match=r"q0 must have shape \(\.\.\., 7\)"):
        bcjax.refine(robot, np.zeros(3, np.float32), q0)


@FAST
@given(with_non_finite(3, REFINE_BATCH_SHAPES, -1.0, 1.0), with_non_finite(7, REFINE_BATCH_SHAPES, -1.0, 1.0))
def test_refine_non_finite_input_raises(robot, x, q0):
    """refine raises a ValueError naming x_target or q0 for a nan or inf anywhere in it."""
    with pytest.raises(ValueError, match="x_target has non-finite values"):
        bcjax.refine(robot, x, np.zeros(x.shape[:-1] + (7,), np.float32))
    with pytest.raises(ValueError, match="q0 has non-finite values"):
        bcjax.refine(robot, np.zeros(q0.shape[:-1] + (3,), np.float32), q0)
