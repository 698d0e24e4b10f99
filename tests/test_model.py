"""bcjax.model against a numpy forward pass written here: architecture, normalisation, log-std head, clip.

Fast (no training): fresh parameters with a non-trivial normalisation, so a mutated layer count,
scale, shift, activation or clip changes the output. (The trained network's tests are in
tests/test_train.py.)
"""

import bcjax  # noqa: I001  (first: sets XLA_FLAGS before jax starts)

import jax
import numpy as np
import pytest

from bcjax.model.network import X_STD_FLOOR, Q_STD_FLOOR, apply_net, architecture, fit_norm, init_params

#: A normalisation far from the identity [m], [rad].
NORM = {"x_mean": np.array([0.4, -0.1, 0.3]), "x_std": np.array([0.2, 0.3, 0.1]),
        "q_mean": np.linspace(-0.5, 0.5, 7), "q_std": np.linspace(0.5, 2.0, 7)}


def np_mlp(net, z, hidden):
    """The MLP of the paper in numpy float64: ReLU hidden layers fc0.., linear 'out' (and 'log_std')."""
    h = np.asarray(z, np.float64)
    for i in range(len(hidden)):
        h = np.maximum(h @ np.asarray(net[f"fc{i}"]["kernel"], np.float64) + np.asarray(net[f"fc{i}"]["bias"]), 0.0)
    lin = {k: h @ np.asarray(net[k]["kernel"], np.float64) + np.asarray(net[k]["bias"]) for k in ("out", "log_std") if k in net}
    return lin["out"], lin.get("log_std")


@pytest.fixture(scope="module")
def params(robot):
    """Fresh (32, 16) parameters with NORM and a log-std head whose weights are made non-zero."""
    p = init_params(jax.random.PRNGKey(1), hidden=(32, 16), log_std_head=True, norm=NORM,
                    q_min=robot.q_min, q_max=robot.q_max)
    # init_params makes the head, zero-initialised (a unit std at the start of NLL training).
    assert p["net"]["log_std"]["kernel"].shape == (16, 7) and not np.asarray(p["net"]["log_std"]["kernel"]).any()
    k1, k2 = jax.random.split(jax.random.PRNGKey(2))
    p["net"]["log_std"] = {"kernel": 0.1 * jax.random.normal(k1, (16, 7)), "bias": 0.1 * jax.random.normal(k2, (7,))}
    return p


@pytest.fixture(scope="module")
def x():
    """64 targets around the workspace [m]."""
    return np.random.default_rng(0).uniform([0.1, -0.5, 0.0], [0.7, 0.5, 0.8], (64, 3)).astype(np.float32)


def test_architecture_read_off_params(params):
    """architecture() gives the hidden widths in order and the log-std head."""
    assert architecture(params) == ((32, 16), True)
    plain = init_params(jax.random.PRNGKey(0), hidden=(5, 6, 7), q_min=-np.ones(7), q_max=np.ones(7))
    assert architecture(plain) == ((5, 6, 7), False)


def test_apply_net_matches_numpy(params, x):
    """apply_net: q_mean + q_std * net((x - x_mean) / x_std), log_std + log(q_std), to 1e-5 (float32)."""
    out, log_std = np_mlp(params["net"], (x - NORM["x_mean"]) / NORM["x_std"], (32, 16))
    mean, ls = apply_net(params, x)
    np.testing.assert_allclose(np.asarray(mean), NORM["q_mean"] + NORM["q_std"] * out, rtol=0, atol=1e-5)
    np.testing.assert_allclose(np.asarray(ls), log_std + np.log(NORM["q_std"]), rtol=0, atol=1e-5)


def test_policy_is_clipped_apply_net(robot, params, x):
    """policy = clip(apply_net mean, q_min, q_max) of the numpy reference, with some joints at a limit."""
    out, _ = np_mlp(params["net"], (x - NORM["x_mean"]) / NORM["x_std"], (32, 16))
    raw = NORM["q_mean"] + NORM["q_std"] * out
    lo, hi = np.asarray(robot.q_min), np.asarray(robot.q_max)
    ref = np.clip(raw, lo, hi)
    assert (raw < lo).any() or (raw > hi).any()  # the clip is exercised
    assert (ref > lo).any() and (ref < hi).any()
    np.testing.assert_allclose(np.asarray(bcjax.policy(params, x)), ref, rtol=0, atol=1e-5)


def test_identity_norm_is_neutral(robot):
    """Without a normalisation, policy is clip(net(x)) (identity_norm: zero means, unit stds)."""
    p = init_params(jax.random.PRNGKey(4), q_min=robot.q_min, q_max=robot.q_max)
    x = np.array([[0.5, 0.1, 0.4], [-0.3, 0.2, 0.9]], np.float32)
    out, _ = np_mlp(p["net"], x, (64, 64, 64))
    ref = np.clip(out, np.asarray(robot.q_min), np.asarray(robot.q_max))
    np.testing.assert_allclose(np.asarray(bcjax.policy(p, x)), ref, rtol=0, atol=1e-5)
    assert apply_net(p, x)[1] is None


def test_fit_norm_is_mean_and_floored_std():
    """fit_norm: per-axis mean and std of the data, the std floored at X_STD_FLOOR [m] and Q_STD_FLOOR [rad]."""
    rng = np.random.default_rng(1)
    x = rng.normal([0.4, 0.0, 0.3], [0.1, 0.2, 0.05], (500, 3))
    x[:, 2] = 0.3  # planar data: no spread in z
    q = rng.normal(0.0, 0.5, (500, 7))
    q[:, 6] = 0.7  # a joint that never moves
    n = fit_norm(x, q)
    np.testing.assert_allclose(n["x_mean"], x.mean(0), rtol=0, atol=1e-12)
    np.testing.assert_allclose(n["q_mean"], q.mean(0), rtol=0, atol=1e-12)
    np.testing.assert_allclose(n["x_std"][:2], x.std(0)[:2], rtol=1e-12)
    np.testing.assert_allclose(n["q_std"][:6], q.std(0)[:6], rtol=1e-12)
    assert n["x_std"][2] == X_STD_FLOOR and n["q_std"][6] == Q_STD_FLOOR
