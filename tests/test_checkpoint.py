"""bcjax.checkpoint.Policy: the numpy single-target route against the pure JAX policy."""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bcjax.model.checkpoint import Policy
from bcjax.model.network import fit_norm, init_params, policy

TOL = 1e-6  # rad


@pytest.fixture(scope="module", params=[False, True], ids=["mean", "log_std_head"])
def pi(robot, request):
    """A fresh policy with non-trivial normalisation (fit on random data), with and without a log-std head."""
    rng = np.random.default_rng(0)
    x = rng.uniform([0.2, -0.5, 0.1], [0.7, 0.5, 0.8], (500, 3))
    q = rng.uniform(np.asarray(robot.q_min), np.asarray(robot.q_max), (500, 7))
    params = init_params(jax.random.PRNGKey(3), log_std_head=request.param, norm=fit_norm(x, q),
                         q_min=robot.q_min, q_max=robot.q_max)
    return Policy(params=params, config={}, meta={}, path=Path("unused"))


def test_numpy_single_target_equals_policy(pi):
    """pi(np (3,)) returns float32 numpy (7,) equal to bcjax.policy within 1e-6 rad, limits-clipped rows included."""
    rng = np.random.default_rng(1)
    xs = np.concatenate([rng.uniform([0.2, -0.5, 0.1], [0.7, 0.5, 0.8], (200, 3)),
                         rng.uniform(-5.0, 5.0, (50, 3))]).astype(np.float32)  # far targets drive joints to limits
    ref = np.asarray(jax.jit(policy)(pi.params, jnp.asarray(xs)))
    got = np.stack([pi(x) for x in xs])
    assert all(type(pi(x)) is np.ndarray for x in xs[:3]) and got.dtype == np.float32 and got.shape == (250, 7)
    np.testing.assert_allclose(got, ref, rtol=0, atol=TOL)
    lo, hi = np.asarray(pi.params["limits"]["q_min"]), np.asarray(pi.params["limits"]["q_max"])
    assert np.any(got == lo) or np.any(got == hi)  # the clip was exercised
    assert np.all((got >= lo) & (got <= hi))


def test_float64_target_is_cast_like_policy(pi):
    """A float64 numpy target gives the same answer as its float32 cast through bcjax.policy."""
    x = np.array([0.41, -0.13, 0.52])
    np.testing.assert_allclose(pi(x), np.asarray(policy(pi.params, jnp.asarray(x, jnp.float32))), rtol=0, atol=TOL)


def test_other_inputs_take_the_jax_route(pi):
    """Batches, jax arrays and tracers go through the jitted policy and return jax arrays."""
    xb = np.array([[0.4, 0.0, 0.5], [0.3, 0.2, 0.6]], np.float32)
    assert isinstance(pi(xb), jax.Array) and pi(xb).shape == (2, 7)
    assert isinstance(pi(jnp.asarray(xb[0])), jax.Array)
    g = jax.grad(lambda x: pi(x).sum())(jnp.asarray(xb[0]))
    assert g.shape == (3,) and np.isfinite(np.asarray(g)).all()
    np.testing.assert_allclose(np.asarray(pi(xb)), np.stack([pi(x) for x in xb]), rtol=0, atol=TOL)


def test_bad_shape_raises(pi):
    """A numpy target whose last dim is not 3 raises ValueError naming (..., 3)."""
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        pi(np.zeros(4, np.float32))


@pytest.mark.parametrize("x", [np.array([0.4, np.nan, 0.5]), np.array([np.inf, 0.0, 0.5], np.float32)], ids=["nan", "inf"])
def test_non_finite_numpy_target_raises(pi, x):
    """A non-finite single numpy target raises ValueError naming the values, as the JAX route does."""
    with pytest.raises(ValueError, match="non-finite"):
        pi(x)
