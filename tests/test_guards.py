"""Non-finite and malformed input at the Python API: clear ValueErrors where ik, policy and load_policy meet numbers."""

import bcjax  # noqa: F401, I001  (first: sets XLA_FLAGS before jax starts)

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bcjax.model.checkpoint import Policy
from bcjax.model.network import init_params, policy
from bcjax.robot.chain import default_robot


@pytest.fixture(scope="module")
def pi():
    robot = default_robot()
    p = init_params(jax.random.PRNGKey(0), (8,), q_min=robot.q_min, q_max=robot.q_max)
    return Policy(p, {"hidden": [8]}, {}, None)


def test_policy_takes_a_list(pi):
    """pi([0.4, 0, 0.5]) (a Python list) gives seven joint angles inside the limits."""
    q = np.asarray(pi([0.4, 0.0, 0.5]))
    r = default_robot()
    assert q.shape == (7,) and np.all(q >= np.asarray(r.q_min)) and np.all(q <= np.asarray(r.q_max))
    np.testing.assert_allclose(q, np.asarray(policy(pi.params, [0.4, 0.0, 0.5])), atol=1e-6)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_policy_rejects_non_finite_input(pi, bad):
    """A NaN or inf target gives a ValueError naming its index, from the Policy and from the pure policy."""
    x = np.array([[0.4, 0.0, 0.5], [0.3, bad, 0.5]])
    with pytest.raises(ValueError, match=r"non-finite values at index \(1,\)"):
        pi(x)
    with pytest.raises(ValueError, match="non-finite"):
        policy(pi.params, x)


def test_policy_wrong_last_dimension(pi):
    """A (..., 2) target is refused naming the expected shape."""
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        pi(np.zeros((4, 2)))


def test_ik_rejects_non_finite_seed():
    """ik with a NaN q_init raises instead of returning NaN."""
    q0 = np.zeros(7)
    q0[2] = np.nan
    with pytest.raises(ValueError, match="q_init has non-finite"):
        bcjax.ik(default_robot(), jnp.array([0.4, 0.0, 0.5]), q_init=q0)


def test_ik_options_are_validated():
    """A nonsense IK option (negative iterations, tolerance 0) is refused by name."""
    with pytest.raises(ValueError, match="iters"):
        bcjax.IKOptions(iters=-1)
    with pytest.raises(ValueError, match="tol"):
        bcjax.ik(default_robot(), jnp.array([0.4, 0.0, 0.5]), tol=0.0)


@pytest.mark.parametrize("horizon", [0, -1, 2.5])
def test_rollout_rejects_a_bad_horizon(horizon):
    """rollout with horizon 0, -1 or a non-integer raises a ValueError naming the horizon."""
    with pytest.raises(ValueError, match="horizon must be a positive number of steps"):
        bcjax.rollout(default_robot(), jnp.zeros(7), jax.random.PRNGKey(0), horizon=horizon)
