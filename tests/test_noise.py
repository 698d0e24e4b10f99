"""The Euler-Maruyama noise of bcjax.rollout: increments of variance sigma^2 dt on the joint velocities.

With the same key and commands, a rollout with sigma > 0 and one with sigma = 0 take the same
deterministic step, so after one step their qvel differ by exactly the noise increment
sigma sqrt(dt) N(0, I_7). Its variance is checked against sigma^2 dt, with dt read from the CPU
MuJoCo model of the MJCF (not from bcjax's scale).
"""

import bcjax  # noqa: I001  (first: sets XLA_FLAGS before jax starts)

import jax
import mujoco
import numpy as np
import pytest

from bcjax.robot.chain import PANDA_XML

#: Rollouts of one step: 4096 x 7 = 28672 increments, so the sample variance is within
#: sqrt(2 / 28672) = 0.84% (one standard deviation) of the true one.
N = 4096
SIGMA = 0.5


@pytest.fixture(scope="module")
def increments(robot):
    """qvel(sigma = SIGMA) - qvel(sigma = 0) after one step from rest at the ready pose, (N, 7) [rad/s]."""
    run = jax.jit(lambda r, q, k, s: bcjax.rollout(r, q, k, sigma=s, horizon=1).qvel[:, 0])
    q = np.broadcast_to(bcjax.Q_READY.astype(np.float32), (N, 7))
    key = jax.random.PRNGKey(7)
    noisy = np.asarray(run(robot, q, key, np.float32(SIGMA)), np.float64)
    clean = np.asarray(run(robot, q, key, np.float32(0.0)), np.float64)
    return noisy - clean


def test_increment_variance_is_sigma_squared_dt(increments):
    """One step's velocity increment has variance sigma^2 dt (dt of the MJCF) within 5%, per joint within 10%."""
    dt = mujoco.MjModel.from_xml_path(str(PANDA_XML)).opt.timestep
    expected = SIGMA**2 * dt
    assert abs(increments.var() / expected - 1.0) < 0.05, (increments.var(), expected)
    per_joint = increments.var(axis=0) / expected
    assert np.all(np.abs(per_joint - 1.0) < 0.10), per_joint


def test_increment_is_zero_mean_and_independent(increments):
    """The increments have mean 0 and are uncorrelated across joints and across batch elements."""
    sd = np.sqrt(increments.var())
    # Mean within 5 standard errors of 0.
    assert abs(increments.mean()) < 5 * sd / np.sqrt(increments.size)
    corr = np.corrcoef(increments.T)
    assert np.max(np.abs(corr - np.eye(7))) < 0.05, corr
    # Neighbouring batch elements do not share a noise path.
    c = np.corrcoef(increments[:-1].ravel(), increments[1:].ravel())[0, 1]
    assert abs(c) < 0.05, c


def test_increment_is_gaussian(increments):
    """The standardised increments have the normal's kurtosis 3 (not uniform's 1.8) within 0.15."""
    z = increments / increments.std()
    assert abs(np.mean(z**4) - 3.0) < 0.15
