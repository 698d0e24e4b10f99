"""bcjax.model.checkpoint.Policy: the numpy single-target route against the pure JAX policy."""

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
    params = init_params(
        jax.random.PRNGKey(3), log_std_head=request.param, norm=fit_norm(x, q), q_min=robot.q_min, q_max=robot.q_max
    )
    return Policy(params=params, config={}, meta={}, path=Path("unused"))


def test_numpy_single_target_equals_policy(pi):
    """pi(np (3,)) returns float32 numpy (7,) equal to bcjax.policy within 1e-6 rad, limits-clipped rows included."""
    rng = np.random.default_rng(1)
    xs = np.concatenate(
        [rng.uniform([0.2, -0.5, 0.1], [0.7, 0.5, 0.8], (200, 3)), rng.uniform(-5.0, 5.0, (50, 3))]
    ).astype(np.float32)  # far targets drive joints to limits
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


@pytest.mark.parametrize(
    "x", [np.array([0.4, np.nan, 0.5]), np.array([np.inf, 0.0, 0.5], np.float32)], ids=["nan", "inf"]
)
def test_non_finite_numpy_target_raises(pi, x):
    """A non-finite single numpy target raises ValueError naming the values, as the JAX route does."""
    with pytest.raises(ValueError, match="non-finite"):
        pi(x)


# -- the params tree: only the weights are leaves; repr; checkpoints of the old format -------------

import hashlib  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402

from flax import serialization  # noqa: E402

import bcjax  # noqa: E402
from bcjax._util import manifest as mf  # noqa: E402
from bcjax._util.versions import __version__  # noqa: E402
from bcjax.model import checkpoint  # noqa: E402
from bcjax.model.network import Fixed, thaw  # noqa: E402


def test_grad_through_loaded_policy_touches_only_the_weights(pi):
    """jax.grad of a loss through bcjax.policy w.r.t. pi.params: leaves for the weights only (as many as
    params['net'] has), equal to the gradient w.r.t. the weights alone; norm and limits unchanged."""
    x = jnp.asarray(np.random.default_rng(2).uniform([0.2, -0.5, 0.1], [0.7, 0.5, 0.8], (32, 3)), jnp.float32)

    def loss(p):
        return jnp.mean((bcjax.policy(p, x) - 0.3) ** 2)

    g = jax.grad(loss)(pi.params)
    n_net = len(jax.tree_util.tree_leaves(pi.params["net"]))
    assert len(jax.tree_util.tree_leaves(pi.params)) == n_net == len(jax.tree_util.tree_leaves(g))
    assert isinstance(g["norm"], Fixed) and g["norm"] == pi.params["norm"] and g["limits"] == pi.params["limits"]
    g_net = jax.grad(lambda net: loss({**thaw(pi.params), "net": net}))(pi.params["net"])
    for a, b in zip(jax.tree_util.tree_leaves(g["net"]), jax.tree_util.tree_leaves(g_net)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=1e-9)


def test_repr_is_a_short_summary(pi):
    """repr(Policy) is one line of at most 300 characters naming the path, the layers, the joints and refine,
    also for a very long path."""
    r = repr(pi)
    assert len(r) <= 300 and "\n" not in r and "'unused'" in r and "3-64-64-64-7" in r and "refine=0" in r
    assert "n_joints=7" in r
    long = Policy(params=pi.params, config={}, meta={}, path=Path("/" + "d" * 500), refine=2)
    assert len(repr(long)) <= 300 and "refine=2" in repr(long)


def _np_forward(plain, x):
    """The policy in numpy float64 from a checkpoint's plain parameter dict."""
    net, n, lim = plain["net"], plain["norm"], plain["limits"]
    h = (x - n["x_mean"]) / n["x_std"]
    i = 0
    while f"fc{i}" in net:
        h = np.maximum(h @ np.asarray(net[f"fc{i}"]["kernel"], np.float64) + net[f"fc{i}"]["bias"], 0.0)
        i += 1
    out = h @ np.asarray(net["out"]["kernel"], np.float64) + net["out"]["bias"]
    return np.clip(n["q_mean"] + n["q_std"] * out, lim["q_min"], lim["q_max"])


def _write_old_checkpoint(path: Path, robot, hidden=(16, 16)) -> dict:
    """A checkpoint folder exactly as bcjax wrote it before the manifest and Fixed: params.msgpack of a plain
    dict whose norm and limits are arrays, opt_state.msgpack, config.json, meta.json; returns that dict."""
    rng = np.random.default_rng(5)
    key = jax.random.PRNGKey(7)
    net = bcjax.model.ImitationLearningModel(hidden=hidden).init(key, jnp.zeros((1, 3)))["params"]
    plain = {
        "net": net,
        "norm": {
            "x_mean": jnp.asarray(rng.uniform(0.2, 0.5, 3), jnp.float32),
            "x_std": jnp.asarray(rng.uniform(0.1, 0.3, 3), jnp.float32),
            "q_mean": jnp.asarray(rng.uniform(-0.5, 0.5, 7), jnp.float32),
            "q_std": jnp.asarray(rng.uniform(0.5, 1.5, 7), jnp.float32),
        },
        "limits": {"q_min": jnp.asarray(robot.q_min, jnp.float32), "q_max": jnp.asarray(robot.q_max, jnp.float32)},
    }
    path.mkdir()
    (path / "params.msgpack").write_bytes(serialization.to_bytes(jax.device_get(plain)))
    (path / "opt_state.msgpack").write_bytes(serialization.msgpack_serialize(serialization.to_state_dict({})))
    (path / "config.json").write_text(json.dumps({"hidden": list(hidden)}, indent=2) + "\n")
    (path / "meta.json").write_text(json.dumps({"epochs_done": 3}, indent=2) + "\n")
    return jax.tree_util.tree_map(lambda a: np.asarray(a, np.float64), jax.device_get(plain))


def test_old_checkpoint_loads_through_the_migration(robot, tmp_path, caplog):
    """A checkpoint without manifest.json (an older bcjax's) loads as migrated format 0, with one info line;
    its predictions equal a numpy forward pass of the file's arrays to 1e-5 rad."""
    plain = _write_old_checkpoint(tmp_path / "old", robot)
    with caplog.at_level(logging.INFO, logger="bcjax._util.manifest"):
        old = bcjax.load_policy(tmp_path / "old")
    info = [r for r in caplog.records if r.name == "bcjax._util.manifest"]
    assert len(info) == 1 and "old" in info[0].getMessage() and "version 0" in info[0].getMessage()
    assert isinstance(old.params["norm"], Fixed) and isinstance(old.params["limits"], Fixed)
    assert old.manifest["migrated_from"] == 0 and old.manifest["robot"] == {"name": "panda"}
    assert old.manifest["params_layout"]["hidden"] == [16, 16]
    assert set(old.manifest["files"]) == {"params.msgpack", "opt_state.msgpack", "config.json", "meta.json"}
    x = np.random.default_rng(3).uniform([0.2, -0.5, 0.1], [0.7, 0.5, 0.8], (40, 3)).astype(np.float32)
    ref = _np_forward(plain, x.astype(np.float64))
    np.testing.assert_allclose(np.asarray(old(x)), ref, rtol=0, atol=1e-5)
    np.testing.assert_allclose(old(x[0]), ref[0], rtol=0, atol=1e-5)
    # re-saved, it carries a manifest and the same arrays
    checkpoint.save(tmp_path / "new", old.params, {}, old.config, old.meta)
    new = bcjax.load_policy(tmp_path / "new")
    assert "migrated_from" not in new.manifest and new.params["norm"] == old.params["norm"]
    np.testing.assert_array_equal(np.asarray(new(x)), np.asarray(old(x)))


def test_saved_checkpoint_carries_the_manifest(pi, tmp_path):
    """save writes manifest.json: the format and version, the robot, each other file's sha256 (hashlib over the
    bytes on disk) and the params layout; the params file holds plain arrays as before."""
    out = checkpoint.save(tmp_path / "c", pi.params, {}, {"hidden": [64, 64, 64]}, {"epochs_done": 1})
    m = json.loads((out / "manifest.json").read_text())
    assert m["format"] == "bcjax-checkpoint" and m["format_version"] == mf.FORMAT_VERSION
    assert m["bcjax_version"] == __version__ and m["robot"] == {"name": "panda"}
    assert set(m["files"]) == {"params.msgpack", "opt_state.msgpack", "config.json", "meta.json"}
    for name, e in m["files"].items():
        assert e["sha256"] == hashlib.sha256((out / name).read_bytes()).hexdigest()
    has_std = "log_std" in pi.params["net"]
    assert m["params_layout"] == {
        "version": 1,
        "file": "params.msgpack",
        "inputs": 3,
        "outputs": 7,
        "hidden": [64, 64, 64],
        "log_std_head": has_std,
        "trained": ["net"],
        "fixed": {"norm": ["x_mean", "x_std", "q_mean", "q_std"], "limits": ["q_min", "q_max"]},
    }
    raw = serialization.msgpack_restore((out / "params.msgpack").read_bytes())
    np.testing.assert_array_equal(raw["norm"]["x_std"], pi.params["norm"]["x_std"])
    back = bcjax.load_policy(out)
    assert back.params["norm"] == pi.params["norm"] and back.manifest == m


def test_newer_checkpoint_format_is_refused(pi, tmp_path):
    """A manifest.json of a newer format version is refused in one line naming the folder, its version and
    this bcjax's version."""
    out = checkpoint.save(tmp_path / "c", pi.params, {}, {}, {})
    m = json.loads((out / "manifest.json").read_text())
    (out / "manifest.json").write_text(json.dumps({**m, "format_version": mf.FORMAT_VERSION + 1}))
    with pytest.raises(checkpoint.NewerCheckpointError) as e:
        bcjax.load_policy(out)
    msg = str(e.value)
    assert "\n" not in msg and str(out) in msg and f"version {mf.FORMAT_VERSION + 1}" in msg and __version__ in msg
    assert isinstance(e.value, checkpoint.CheckpointError) and isinstance(e.value, bcjax.BcjaxError)
    (out / "manifest.json").write_text(json.dumps({**m, "format": "bcjax-dataset"}))
    with pytest.raises(checkpoint.CheckpointError, match="expected 'bcjax-checkpoint'"):
        bcjax.load_policy(out)
