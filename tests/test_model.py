"""bcjax.model against a numpy forward pass written here: architecture, normalisation, log-std head, clip.

Fast (no training): fresh parameters with a non-trivial normalisation, so a mutated layer count,
scale, shift, activation or clip changes the output. (The trained network's tests are in
tests/test_train.py.)
"""

import bcjax  # noqa: I001  (first: sets XLA_FLAGS before jax starts)

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from bcjax.model.network import (
    X_STD_FLOOR,
    Q_STD_FLOOR,
    Fixed,
    apply_net,
    architecture,
    fit_norm,
    freeze,
    init_params,
    thaw,
)

#: A normalisation far from the identity [m], [rad].
NORM = {
    "x_mean": np.array([0.4, -0.1, 0.3]),
    "x_std": np.array([0.2, 0.3, 0.1]),
    "q_mean": np.linspace(-0.5, 0.5, 7),
    "q_std": np.linspace(0.5, 2.0, 7),
}


def np_mlp(net, z, hidden):
    """The MLP of the paper in numpy float64: ReLU hidden layers fc0.., linear 'out' (and 'log_std')."""
    h = np.asarray(z, np.float64)
    for i in range(len(hidden)):
        h = np.maximum(h @ np.asarray(net[f"fc{i}"]["kernel"], np.float64) + np.asarray(net[f"fc{i}"]["bias"]), 0.0)
    lin = {
        k: h @ np.asarray(net[k]["kernel"], np.float64) + np.asarray(net[k]["bias"])
        for k in ("out", "log_std")
        if k in net
    }
    return lin["out"], lin.get("log_std")


@pytest.fixture(scope="module")
def params(robot):
    """Fresh (32, 16) parameters with NORM and a log-std head whose weights are made non-zero."""
    p = init_params(
        jax.random.PRNGKey(1), hidden=(32, 16), log_std_head=True, norm=NORM, q_min=robot.q_min, q_max=robot.q_max
    )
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


# -- the fixed parts: normalisation and limits are static data, not leaves --------------------------


def _np_policy(p, x):
    """The policy in numpy float64 from a parameter dict: clip(q_mean + q_std * mlp((x - x_mean) / x_std))."""
    n, lim = p["norm"], p["limits"]
    out, _ = np_mlp(p["net"], (x - np.asarray(n["x_mean"])) / np.asarray(n["x_std"]), architecture(p)[0])
    return np.clip(
        np.asarray(n["q_mean"]) + np.asarray(n["q_std"]) * out, np.asarray(lim["q_min"]), np.asarray(lim["q_max"])
    )


def test_grad_of_params_touches_only_the_weights(params, x):
    """jax.grad w.r.t. the whole parameters returns leaves for the network's weights only, equal to the
    gradient w.r.t. params['net'] alone; the norm and limits come back as the same Fixed, untouched."""

    def loss(p):
        return jnp.sum(bcjax.policy(p, x) ** 2)

    g = jax.grad(loss)(params)
    assert len(jax.tree_util.tree_leaves(params)) == len(jax.tree_util.tree_leaves(params["net"])) == 8
    assert jax.tree_util.tree_structure(g) == jax.tree_util.tree_structure(params)
    assert len(jax.tree_util.tree_leaves(g)) == 8
    assert g["norm"] == params["norm"] and g["limits"] == params["limits"]
    g_net = jax.grad(lambda net: loss({**params, "net": net}))(params["net"])
    jax.tree_util.tree_map(lambda a, b: np.testing.assert_array_equal(np.asarray(a), np.asarray(b)), g["net"], g_net)
    # the gradient is the numpy policy's: a central difference along the gradient direction of one kernel
    d = np.asarray(g["net"]["fc0"]["kernel"]) / np.linalg.norm(np.asarray(g["net"]["fc0"]["kernel"]))
    h = 1e-3

    def f(t):
        net = {
            **params["net"],
            "fc0": {**params["net"]["fc0"], "kernel": np.asarray(params["net"]["fc0"]["kernel"], np.float64) + t * d},
        }
        return np.sum(_np_policy({**params, "net": net}, np.asarray(x, np.float64)) ** 2)

    fd = (f(h) - f(-h)) / (2 * h)
    np.testing.assert_allclose(fd, np.sum(np.asarray(g["net"]["fc0"]["kernel"]) * d), rtol=1e-3)


def test_optax_on_whole_params_updates_only_the_weights(params, x):
    """Adam initialised and stepped on the whole parameters moves the weights and keeps norm and limits."""
    opt = optax.adam(1e-2)
    state = opt.init(params)
    g = jax.grad(lambda p: jnp.sum(bcjax.policy(p, x) ** 2))(params)
    upd, _ = opt.update(g, state, params)
    new = optax.apply_updates(params, upd)
    assert new["norm"] == params["norm"] and new["limits"] == params["limits"]
    assert float(jnp.max(jnp.abs(new["net"]["fc0"]["kernel"] - params["net"]["fc0"]["kernel"]))) > 1e-3


def test_jit_vmap_and_thaw_agree_with_numpy(params, x):
    """jit(policy) with Fixed (constants), with thawed arrays (arguments), and vmapped over a stack of two
    networks sharing the norm, all equal the numpy reference to 1e-5 rad."""
    ref = _np_policy(params, np.asarray(x, np.float64))
    a = np.asarray(jax.jit(bcjax.policy)(params, x))
    b = np.asarray(jax.jit(bcjax.policy)(thaw(params), x))
    np.testing.assert_allclose(a, ref, rtol=0, atol=1e-5)
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-6)
    other = init_params(
        jax.random.PRNGKey(9),
        hidden=(32, 16),
        log_std_head=True,
        norm=NORM,
        q_min=params["limits"]["q_min"],
        q_max=params["limits"]["q_max"],
    )
    nets = jax.tree_util.tree_map(lambda u, v: jnp.stack([u, v]), params["net"], other["net"])
    both = jax.vmap(lambda net: bcjax.policy({**params, "net": net}, x))(nets)
    np.testing.assert_allclose(np.asarray(both[1]), _np_policy(other, np.asarray(x, np.float64)), rtol=0, atol=1e-5)


def test_jit_compiles_once_per_fixed(params, x):
    """A jitted function of the parameters retraces for another norm, not for other weights of one norm."""
    traces = []

    @jax.jit
    def f(p, x):
        traces.append(1)
        return bcjax.policy(p, x)

    f(params, x)
    f({**params, "net": jax.tree_util.tree_map(lambda a: a + 1.0, params["net"])}, x)
    f({**params, "norm": Fixed(NORM)}, x)  # equal by value: the same program
    assert len(traces) == 1
    f({**params, "norm": params["norm"].replace(x_mean=np.zeros(3))}, x)
    assert len(traces) == 2


def test_fixed_is_a_read_only_mapping_with_a_short_repr(params):
    """Fixed: float32 arrays read like a dict, equal and hashed by value, not writable, a one-line repr."""
    n = params["norm"]
    assert isinstance(n, Fixed) and set(n) == {"x_mean", "x_std", "q_mean", "q_std"}
    assert n["x_std"].dtype == np.float32 and np.array_equal(n["x_std"], NORM["x_std"].astype(np.float32))
    assert n == Fixed(NORM) and hash(n) == hash(Fixed(NORM)) and n != n.replace(q_std=np.ones(7))
    with pytest.raises(ValueError, match="read-only"):
        n["x_mean"][0] = 1.0
    with pytest.raises(TypeError):
        n["x_mean"] = np.zeros(3)
    assert repr(n) == "Fixed(x_mean(3,), x_std(3,), q_mean(7,), q_std(7,))"
    with pytest.raises(TypeError, match="traced value"):
        jax.jit(lambda a: Fixed(x_mean=a))(jnp.zeros(3))


def test_freeze_and_thaw_are_inverse(params):
    """thaw gives plain dicts of arrays (leaves); freeze gives the same Fixed back; both keep the weights."""
    t = thaw(params)
    assert type(t["norm"]) is dict and len(jax.tree_util.tree_leaves(t)) == 8 + 6
    f = freeze(t)
    assert f["norm"] == params["norm"] and f["limits"] == params["limits"] and f["net"] is t["net"]
    assert freeze(params)["norm"] is params["norm"]


def test_init_params_without_limits_is_refused():
    """init_params without q_min / q_max raises InvalidArgumentError naming them."""
    with pytest.raises(ValueError, match="q_min and q_max"):
        init_params(jax.random.PRNGKey(0))
