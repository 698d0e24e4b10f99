"""bcjax.train.sweep.train_seeds: N vmapped models against N separate bcjax.train.train runs."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bcjax.data.dataset import Dataset
from bcjax.model.network import policy
from bcjax.robot.chain import sample_q
from bcjax.robot.kinematics import fk
from bcjax.train.config import TrainConfig
from bcjax.train.loop import train
from bcjax.train.sweep import train_seeds

SEEDS = (0, 3)


@pytest.fixture(scope="module")
def small_ds(robot):
    """400 exact FK pairs (x = fk(q), q uniform in the limits): enough to fit, fast to train."""
    q = np.asarray(sample_q(robot, jax.random.PRNGKey(7), (400,)))
    return Dataset(np.asarray(fk(robot, jnp.asarray(q))), q)


@pytest.fixture(scope="module")
def cfg():
    # Short: Adam's normalised steps amplify float rounding (vmap reorders reductions)
    # chaotically; over 50 epochs the runs agree to 1e-7, over 200 only to ~4e-2.
    return TrainConfig(data="small_ds", out="unused", epochs=40, log_every=20)


@pytest.fixture(scope="module")
def swept(cfg, small_ds, robot):
    log = []
    return train_seeds(cfg, SEEDS, small_ds, robot, progress_fn=log.append), log


def _max_abs_diff(a, b) -> float:
    return max(jax.tree.leaves(jax.tree.map(lambda u, v: float(jnp.max(jnp.abs(u - v))), a, b)))


def test_each_seed_equals_its_own_train_run(cfg, small_ds, robot, swept):
    """Model i equals train(replace(cfg, seed=SEEDS[i])): parameters within 1e-6, metrics to 1e-4 relative."""
    swept, _ = swept
    x = jnp.asarray(small_ds.x[:64])
    for s, p, m in zip(SEEDS, swept.params, swept.metrics):
        ref_p, ref_m = train(dataclasses.replace(cfg, seed=s), small_ds, robot, save=False)
        assert _max_abs_diff(p, ref_p) < 1e-6
        np.testing.assert_allclose(np.asarray(policy(p, x)), np.asarray(policy(ref_p, x)), rtol=0, atol=1e-6)
        np.testing.assert_allclose(m["val_joint_mse"], ref_m["val_joint_mse"], rtol=1e-4)


def test_seeds_give_distinct_models_that_learn(swept):
    """Different seeds give different parameters, and every model's training loss falls from chunk to chunk."""
    swept, log = swept
    assert _max_abs_diff(swept.params[0]["net"], swept.params[1]["net"]) > 1e-2
    assert len(log) == 2 and log[0]["loss"].shape == (len(SEEDS),)
    assert np.all(log[1]["loss"] < log[0]["loss"])
    assert swept.model_epochs_per_s is not None and swept.model_epochs_per_s > 0


@pytest.mark.parametrize(
    "seeds, kw, pattern",
    [
        ((), {}, "at least one seed"),
        ((1, 1), {}, "distinct"),
        ((0,), {"resume": True}, "resume and init_from"),
    ],
)
def test_bad_arguments_raise(cfg, small_ds, robot, seeds, kw, pattern):
    """No seeds, repeated seeds or a resume request raise ValueError saying which."""
    with pytest.raises(ValueError, match=pattern):
        train_seeds(dataclasses.replace(cfg, **kw), seeds, small_ds, robot)
