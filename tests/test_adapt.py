"""Online adaptation (bcjax.sim.adapt): labels around a path and a time-boxed fine-tune that lowers its error."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import bcjax
from bcjax.eval import traj
from bcjax.eval.evaluation import ground_truth
from bcjax.sim import adapt

#: A short random path (200 points) inside the default workspace.
PATH = traj.random_path(1, points=200)


@pytest.fixture(scope="module")
def path_ref(robot):
    """PATH and its IK ground truth (T, 7)."""
    q_ref, err = ground_truth(robot, PATH.x)
    assert err.max() < 1e-4
    return PATH.x, q_ref


def test_labels_are_ik_solutions_near_the_path(robot, path_ref):
    """path_labels: every label reaches its target (0.1 mm), nearby ones lie ~radius off and on the path's branch."""
    x_path, q_path = path_ref
    x, q = adapt.path_labels(robot, x_path, q_path, jax.random.PRNGKey(0), n_near=2, radius=0.003)
    assert len(x) > 2.8 * len(x_path) and len(x) == len(q)
    err = np.linalg.norm(np.asarray(bcjax.fk(robot, jnp.asarray(q, jnp.float32))) - x, axis=-1)
    assert err.max() < 1e-4
    n = len(x_path)
    np.testing.assert_array_equal(x[:n], x_path)
    off = np.linalg.norm(x[n:] - np.repeat(x_path, 2, 0)[: len(x) - n], axis=-1)
    assert 0.002 < off.mean() < 0.008
    # Warm-started from their path point: a few mm away gives a small joint change (same branch).
    assert np.abs(q[n:] - np.repeat(q_path, 2, 0)[: len(x) - n]).max() < 0.2


@pytest.fixture(scope="module")
def adapted(robot, trained, path_ref):
    """The conftest policy adapted 3 s on PATH."""
    x_path, q_path = path_ref
    before = jax.tree_util.tree_map(np.array, trained["params"])
    res = adapt.adapt(robot, trained["params"], x_path, q_path, seconds=3.0)
    return res, before


def test_adaptation_lowers_path_error(robot, adapted, path_ref):
    """3 s of adaptation cut the path's open-loop mean error at least 3x; the returned params give the reported best."""
    res, _ = adapted
    c = res.curve
    assert c[0]["s"] == 0.0 and all(b["s"] > a["s"] for a, b in zip(c, c[1:]))
    assert res.info["best_task_err_mean_mm"] <= c[0]["task_err_mean_mm"] / 3, c
    x_path = jnp.asarray(path_ref[0], jnp.float32)
    e = np.linalg.norm(np.asarray(bcjax.fk(robot, bcjax.policy(res.params, x_path))) - path_ref[0], axis=-1) * 1e3
    assert e.mean() == pytest.approx(res.info["best_task_err_mean_mm"], rel=1e-3)
    assert c[-1]["s"] <= 3.0 + 1.0  # the budget holds (within a chunk's time measured at the end)


def test_adaptation_leaves_input_params(adapted, trained):
    """The input parameters are not modified."""
    _, before = adapted
    jax.tree_util.tree_map(np.testing.assert_array_equal, before, jax.tree_util.tree_map(np.array, trained["params"]))


@pytest.mark.parametrize(
    "kw, match",
    [({"seconds": 0.0}, "seconds must be"), ({"seconds": np.inf}, "seconds must be"), ({"chunk": 0}, "chunk must be")],
)
def test_adapt_rejects_bad_input(robot, trained, path_ref, kw, match):
    """A non-positive or infinite budget and a zero chunk raise ValueError."""
    args = {"seconds": 1.0, **kw}
    with pytest.raises(ValueError, match=match):
        adapt.adapt(robot, trained["params"], path_ref[0], path_ref[1], **args)


def test_labels_reject_mismatched_lengths(robot, path_ref):
    """x_path and q_path of different lengths raise ValueError."""
    with pytest.raises(ValueError, match="same length"):
        adapt.path_labels(robot, path_ref[0], path_ref[1][:-1], jax.random.PRNGKey(0))
