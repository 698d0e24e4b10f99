"""Training with the diffusion-SDE term (bcjax.train with lam > 0): it lowers the held-out SDE loss,
its schedule, lambda and sigma as arguments of one compiled chunk, refine inside the term.

The rollouts, the loss and its gradients are tests/test_sde.py. Compiles are the cost here
(on 2 CPU cores, over a minute for a training chunk with lam > 0), so every run but the refine
one shares one compiled chunk (``SDE_TRAIN``).
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import bcjax
from bcjax.model.network import policy
from bcjax.sim import sde
from bcjax.train.chunk import make_chunk, split
from bcjax.train.config import TrainConfig
from bcjax.train.loop import train

#: The SDE term's batch and horizon (8 targets, 30 steps: tests/test_sde.py's loss).
B, HORIZON = 8, 30
#: The held-out loss, under the controller the training's SDE term uses (the default), from rest at the command.
loss_default = jax.jit(
    lambda robot, q, x, key: sde.sde_loss(
        robot, q, x, key, sde.SDEConfig(sigma=0.0, horizon=HORIZON, samples=1, controller=sde.SDEConfig().controller)
    )
)


#: Fine-tuning from the shared 300-epoch checkpoint. lr 1e-3 (the paper's) from a fresh Adam
#: state kicks the converged net away: L rose from 7.5e-5 to 1.2e-4 m^2 in 40 epochs in a
#: replica of this loop; 1e-4 lowers it.
#: The SDE fine-tuning runs: one compiled program (lambda and sigma are its arguments) serves every
#: run below, the schedule's too (the SDE term from epoch 2, every 2nd epoch).
SDE_TRAIN = dict(
    epochs=60,
    log_every=60,
    lam=100.0,
    sde=sde.SDEConfig(sigma=0.5, samples=1, horizon=HORIZON),
    sde_batch=B,
    lr=1e-4,
    lr_schedule="constant",
    sde_every=2,
    sde_start=2,
    loss="mse",
)
N_TRAIN = 360  # the training split of the shared 400-sample dataset


@pytest.fixture(scope="module")
def sde_runs(robot, trained, tmp_path_factory):
    """Held-out L (sigma 0, fixed key, 8 targets) before, after lam = 100 and after lam = 0 fine-tuning."""
    ds = trained["ds"]
    _, va = split(ds, 0.1, 0)
    xv = jnp.asarray(va.x[:B])
    key = jax.random.PRNGKey(11)

    def held_out_loss(params):
        return float(loss_default(robot, policy(params, xv), xv, key))

    out = {"before": held_out_loss(trained["params"])}
    for lam in (SDE_TRAIN["lam"], 0.0):
        cfg = TrainConfig(
            out=str(tmp_path_factory.mktemp("sde") / "run"), init_from=str(trained["out"]), **{**SDE_TRAIN, "lam": lam}
        )
        log = []
        params, metrics = train(cfg, ds, robot, progress_fn=log.append, save=False)
        out[lam] = {"L": held_out_loss(params), "params": params, "log": log, "metrics": metrics}
    return out


def test_sde_training_lowers_held_out_loss(sde_runs):
    """60 epochs with lam = 100 lower the held-out SDE loss by > 10%, more than the same run with lam = 0."""
    before, after, plain = sde_runs["before"], sde_runs[SDE_TRAIN["lam"]]["L"], sde_runs[0.0]["L"]
    # Measured: before 7.49e-5, lam = 100 6.42e-5 (-14%), lam = 0 6.88e-5 (-8%) [m^2].
    assert after < 0.9 * before, (before, after, plain)
    assert after < plain, (before, after, plain)


def test_sde_schedule_every_and_start(sde_runs):
    """sde_start=2, sde_every=2: the SDE term is evaluated at epochs 2, 4, ... and is exactly 0 at the others."""
    terms = sde_runs[SDE_TRAIN["lam"]]["log"][0]["sde_terms"]
    on = (np.arange(SDE_TRAIN["epochs"]) >= 2) & (np.arange(SDE_TRAIN["epochs"]) % 2 == 0)
    assert terms.shape == (SDE_TRAIN["epochs"],)
    assert np.all(terms[~on] == 0.0) and np.all(terms[on] > 0.0), terms


def test_lambda_sigma_and_seed_share_one_compiled_chunk(robot, trained, sde_runs):
    """lambda, sigma and the seed are arguments of the compiled chunk, not constants (issue 15): runs that
    differ only in them reuse sde_runs' compile, and each run's loss is imit + its own lambda x SDE term."""
    base = TrainConfig(out="unused", init_from=str(trained["out"]), **SDE_TRAIN)
    prog = make_chunk(base, N_TRAIN)
    lam_b = SDE_TRAIN["lam"]
    runs = {(lam_b, 0.5, 0): sde_runs[lam_b]["log"][0]}  # sde_runs' lam = 100 run is base itself
    assert (base.sde.sigma, base.seed) == (0.5, 0)
    for lam, sigma, seed in ((1.0, 0.5, 0), (1.0, 50.0, 0), (1.0, 0.5, 1)):
        cfg = dataclasses.replace(base, lam=lam, seed=seed, sde=dataclasses.replace(base.sde, sigma=sigma))
        assert make_chunk(cfg, N_TRAIN) is prog
        log = []
        train(cfg, trained["ds"], robot, progress_fn=log.append, save=False)
        runs[lam, sigma, seed] = log[0]
    assert prog._cache_size() == 1  # one trace and compile for sde_runs and the three runs here
    a, b, c = runs[1.0, 0.5, 0], runs[lam_b, 0.5, 0], runs[1.0, 50.0, 0]
    # Epochs 0 and 1 have no SDE term, so at epoch 2 the parameters, the imitation loss and the term
    # are the same in a and b: their losses differ by (100 - 1) x the term.
    np.testing.assert_array_equal(a["losses"][:2], b["losses"][:2])
    assert a["sde_terms"][2] == pytest.approx(b["sde_terms"][2], rel=1e-6) and a["sde_terms"][2] > 0
    assert b["losses"][2] - a["losses"][2] == pytest.approx((lam_b - 1.0) * a["sde_terms"][2], rel=1e-3)
    # sigma reaches the rollouts: 50 rad/s/sqrt(s) of noise moves the hand far more than 0.5.
    assert c["sde_terms"][2] > 2 * a["sde_terms"][2]
    # The seed reaches the SDE term's noise and targets.
    assert runs[1.0, 0.5, 1]["sde_terms"][2] != a["sde_terms"][2]


def test_sde_training_logs_its_term(robot, sde_runs):
    """With lam > 0 the logged SDE term is finite and positive; the limits stay the robot's."""
    run = sde_runs[SDE_TRAIN["lam"]]
    info = run["log"][-1]
    assert info["epoch"] == SDE_TRAIN["epochs"]
    terms = info["sde_terms"]
    assert np.isfinite(terms).all() and terms[-2] > 0  # epoch 58 has the term, the last (59) has none
    assert info["sde"] == terms[-1] == 0.0 and info["loss"] == pytest.approx(info["imit"], rel=1e-6)
    assert sde_runs[0.0]["log"][-1]["sde"] == 0.0
    np.testing.assert_array_equal(run["params"]["limits"]["q_min"], robot.q_min)
    np.testing.assert_array_equal(run["params"]["limits"]["q_max"], robot.q_max)


def test_refine_in_the_sde_term_is_saved_and_applied(robot, trained, tmp_path):
    """train with refine 2 and the continuity term: finite losses; the checkpoint records refine 2 and
    load_policy applies it by default (its output is bcjax.refine of the network's), refine=0 overrides;
    eval's default takes the checkpoint's steps."""
    from bcjax.eval.config import EvalConfig
    from bcjax.eval.evaluation import evaluate

    cfg = TrainConfig(
        out=str(tmp_path / "run"),
        init_from=str(trained["out"]),
        **{
            **SDE_TRAIN,
            "epochs": 4,
            "log_every": 4,
            "sde_every": 1,
            "sde_start": 0,
            "sde": sde.SDEConfig(sigma=0.5, samples=1, horizon=5),
            "refine": 2,
            "sde_smooth": 1e-4,
            "save_every_s": 0.0,
        },
    )
    log = []
    train(cfg, trained["ds"], robot, progress_fn=log.append)
    assert np.isfinite(log[-1]["losses"]).all() and (log[-1]["sde_terms"] > 0).all()
    pol = bcjax.load_policy(tmp_path / "run")
    assert pol.refine == 2 and bcjax.load_policy(tmp_path / "run", refine=0).refine == 0
    x = jnp.asarray(trained["ds"].x[:4])
    np.testing.assert_allclose(
        np.asarray(pol(x)), np.asarray(bcjax.refine(robot, x, policy(pol.params, x), steps=2)), atol=1e-6
    )
    m, _ = evaluate(EvalConfig(checkpoint=str(tmp_path / "run"), points=16, plots=False), robot, pol)
    assert m["refine_steps"] == 2 and m["task_err_max_mm"] < 0.01, m
    # Task-space feedback runs the same refined policy in its loop (eval's policy_fn for simulate_feedback).
    from bcjax.eval.evaluation import _refined_policy

    np.testing.assert_allclose(
        np.asarray(_refined_policy(2, None)((pol.params, robot), x)), np.asarray(pol(x)), atol=1e-6
    )
