"""The imitation terms (bcjax.model.loss) against numpy references written from their definitions.

The network's output comes from bcjax.model.apply_net (tested against numpy in test_model.py);
the task term's kinematics from the PANDA.md DH table (conftest.dh_fk), not from bcjax.fk.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import dh_fk

from bcjax.model.loss import LOSSES, SMOOTH_STEP_M, imitation_loss, roughness
from bcjax.model.network import apply_net, identity_norm, init_params


@pytest.fixture(scope="module")
def batch(robot):
    """Policies with and without a log-std head, 16 targets and labels; some outputs beyond the limits."""
    rng = np.random.default_rng(4)
    norm = identity_norm()
    # Mean outputs around the upper limit of joints 1, 3, 5, 7 and the lower limit of the others, spread
    # 1.5 rad: about half of them beyond a limit, on both sides.
    edge = np.where(np.arange(7) % 2 == 0, np.asarray(robot.q_max), np.asarray(robot.q_min))
    norm = {**norm, "q_mean": jnp.asarray(edge, jnp.float32), "q_std": jnp.full((7,), 1.5, jnp.float32)}
    p = init_params(jax.random.PRNGKey(1), (16,), False, norm, robot.q_min, robot.q_max)
    p_nll = init_params(jax.random.PRNGKey(2), (16,), True, norm, robot.q_min, robot.q_max)
    x = jnp.asarray(rng.uniform([0.2, -0.3, 0.2], [0.6, 0.3, 0.7], (16, 3)), jnp.float32)
    q = jnp.asarray(rng.uniform(robot.q_min, robot.q_max, (16, 7)), jnp.float32)
    return p, p_nll, x, q


def test_mse_is_the_mean_squared_joint_error(robot, batch):
    p, _, x, q = batch
    mean = np.asarray(apply_net(p, x)[0], np.float64)
    ref = np.mean((mean - np.asarray(q)) ** 2)
    assert float(imitation_loss("mse", robot, p, x, q, task_weight=0.0)) == pytest.approx(ref, rel=1e-5)


def test_nll_is_the_gaussian_negative_log_likelihood(robot, batch):
    """0.5 z^2 + log std + 0.5 log(2 pi), z = (q - mean) / std, averaged over joints and samples."""
    _, p, x, q = batch
    mean, log_std = (np.asarray(a, np.float64) for a in apply_net(p, x))
    std = np.exp(log_std)
    ref = np.mean(0.5 * ((np.asarray(q) - mean) / std) ** 2 + log_std + 0.5 * np.log(2 * np.pi))
    assert float(imitation_loss("nll", robot, p, x, q, task_weight=0.0)) == pytest.approx(ref, rel=1e-5)
    # It is the log-density of scipy's normal distribution, up to the mean over entries.
    from scipy.stats import norm

    assert ref == pytest.approx(-np.mean(norm.logpdf(np.asarray(q), mean, std)), rel=1e-10)


@pytest.mark.parametrize("weight", [0.0, 10.0, 1e4])
def test_task_is_mse_plus_weighted_hand_error_of_the_clipped_output(robot, batch, weight):
    """task = mse + w * mean |fk(clip(mean)) - x|^2, fk from the DH table; the clip acts on outputs beyond limits."""
    p, _, x, q = batch
    mean = np.asarray(apply_net(p, x)[0], np.float64)
    clipped = np.clip(mean, np.asarray(robot.q_min), np.asarray(robot.q_max))
    # The case the clip exists for is exercised, at both limits.
    assert (mean > np.asarray(robot.q_max)).any() and (mean < np.asarray(robot.q_min)).any()
    mse = np.mean((mean - np.asarray(q)) ** 2)
    hand = np.mean(np.sum((dh_fk(clipped) - np.asarray(x, np.float64)) ** 2, -1))
    got = float(imitation_loss("task", robot, p, x, q, task_weight=weight))
    assert got == pytest.approx(mse + weight * hand, rel=1e-4)
    unclipped = np.mean(np.sum((dh_fk(mean) - np.asarray(x, np.float64)) ** 2, -1))
    if weight > 0:
        assert abs(got - (mse + weight * unclipped)) > 1e-3 * got  # the clip changes the value


def test_position_is_the_hand_error_alone_and_ignores_the_labels(robot, batch):
    """position = mean |fk(clip(mean)) - x|^2 from the DH table; neither the labels nor task_weight change it."""
    p, _, x, q = batch
    clipped = np.clip(np.asarray(apply_net(p, x)[0], np.float64), np.asarray(robot.q_min), np.asarray(robot.q_max))
    ref = np.mean(np.sum((dh_fk(clipped) - np.asarray(x, np.float64)) ** 2, -1))
    got = float(imitation_loss("position", robot, p, x, q, task_weight=0.0))
    assert got == pytest.approx(ref, rel=1e-4)
    assert float(imitation_loss("position", robot, p, x, q + 1.0, task_weight=7.0)) == got


def test_bad_kind_or_missing_head_raises(robot, batch):
    p, _, x, q = batch
    assert LOSSES == ("mse", "nll", "task", "position")
    with pytest.raises(ValueError, match="loss must be one of"):
        imitation_loss("mae", robot, p, x, q, task_weight=0.0)
    with pytest.raises(ValueError, match="log-std head"):
        imitation_loss("nll", robot, p, x, q, task_weight=0.0)


def test_roughness_is_a_third_of_the_squared_jacobian_norm():
    """roughness of a linear map q = A x (7, 3) is |A|_F^2 / 3 (uniform unit directions; 4096 samples, 5%);
    of a constant map 0; of a 1 rad jump across a plane, the fraction of offsets that cross it / step^2."""
    a = np.random.default_rng(0).normal(size=(7, 3)).astype(np.float32)
    x = jnp.asarray(np.random.default_rng(1).uniform(0.2, 0.6, (4096, 3)), jnp.float32)
    key = jax.random.PRNGKey(3)
    r = float(roughness(lambda s: (s - 0.4) @ jnp.asarray(a).T, x, key))
    assert r == pytest.approx(np.sum(a.astype(np.float64) ** 2) / 3, rel=0.05)
    assert float(roughness(lambda s: jnp.zeros(s.shape[:-1] + (7,)), x, key)) == 0.0
    # A 1 rad step in joint 1 across the plane x0 = 0.4: the pairs whose offset crosses it, counted in numpy.
    d = np.asarray(jax.random.normal(key, x.shape, x.dtype), np.float64)
    d = SMOOTH_STEP_M * d / np.linalg.norm(d, axis=-1, keepdims=True)
    xn = np.asarray(x, np.float64)
    crossed = (xn[:, 0] < 0.4) != (xn[:, 0] + d[:, 0] < 0.4)
    r_jump = float(roughness(lambda s: jnp.where(s[:, :1] < 0.4, 0.0, 1.0) * jnp.eye(7)[0], x, key))
    assert crossed.sum() > 0
    assert r_jump == pytest.approx(crossed.mean() / SMOOTH_STEP_M**2, rel=1e-3)
