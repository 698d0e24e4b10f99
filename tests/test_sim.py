"""Simulation (bcjax.sim): the impedance controller against CPU MuJoCo running the same law in Python.

The reference (conftest's ``cpu_impedance``) is written from the law of bcjax.sim.controller's
docstring, independently of its MJX realisation: the actuators are switched off, gravity
g(q) comes from mj_forward's qfrc_bias at zero velocity, and the clipped torque goes in
through qfrc_applied. The gradient through the impedance rollouts is checked against finite
differences in tests/test_sde.py (one compile of that gradient for the suite).

Compiled functions (each one shape, ~20-40 s of compile on 2 CPU cores):
``roll_held`` (4 commands, 1000 steps), ``simulate`` of the default square.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import cpu_impedance

import bcjax
from bcjax.eval import traj
from bcjax.eval.evaluation import ground_truth
from bcjax.robot.chain import Q_READY, sample_q
from bcjax.sim import dynamics as sim

T_HOLD = 1000  # steps of 2 ms: 2 s, several times the slowest settling time (joint 6: D / K ~ 0.17 s)
#: Four random in-limit commands and a start 0.05 rad away from them.
Q_CMD = np.asarray(sample_q(bcjax.load_panda(), jax.random.PRNGKey(1), (4,)), np.float64)
Q_START = Q_CMD + 0.05 * np.array([1, -1, 1, 1, -1, 1, -1])

roll_held = jax.jit(
    lambda robot, q, q0, key, sigma, controller: sim.rollout(
        robot, q, key, sigma=sigma, horizon=T_HOLD, q0=q0, controller=controller
    ),
    static_argnames="controller",
)


@pytest.fixture(scope="module")
def held(robot):
    """sigma 0 impedance and servo rollouts of Q_CMD held T_HOLD steps, from rest at Q_CMD and at Q_START."""
    q = jnp.asarray(Q_CMD, jnp.float32)
    key = jax.random.PRNGKey(0)
    return {
        (c, s): roll_held(robot, q, jnp.asarray(q0, jnp.float32), key, 0.0, c)
        for c in ("impedance", "servo")
        for s, q0 in (("cmd", Q_CMD), ("off", Q_START))
    }


def test_held_command_settles_on_fk(robot, held):
    """sigma 0: a held command settles on fk(q_cmd) within 0.05 mm, from rest there or 0.05 rad away."""
    x_cmd = np.asarray(bcjax.fk(robot, jnp.asarray(Q_CMD, jnp.float32)))
    for start in ("cmd", "off"):
        x_end = np.asarray(bcjax.fk(robot, held["impedance", start].qpos[:, -1]))
        err = np.linalg.norm(x_end - x_cmd, axis=-1)
        assert err.max() < 5e-5, (start, err)  # 0 / ~1e-6 m measured


def test_impedance_matches_cpu_mujoco(robot, held, mj_torque):
    """The MJX impedance rollout equals the Python-loop law on CPU MuJoCo within 1e-5 rad over 1000 steps."""
    for b in range(len(Q_CMD)):
        ref = cpu_impedance(mj_torque, np.repeat(Q_CMD[b][None], T_HOLD, 0), np.zeros((T_HOLD, 7)), Q_START[b])
        got = np.asarray(held["impedance", "off"].qpos[b])
        np.testing.assert_allclose(got, ref, atol=1e-5, rtol=0)  # ~1.5e-6 rad measured (float32 vs float64)
        assert np.abs(ref[-1] - ref[0]).max() > 0.02  # it did move


def test_servo_still_sags(robot, held):
    """controller='servo' (today's position servos) settles 0.5-20 mm from fk(q_cmd), lower in z, 10x the impedance's error."""
    x_cmd = np.asarray(bcjax.fk(robot, jnp.asarray(Q_CMD, jnp.float32)))
    x_end = np.asarray(bcjax.fk(robot, held["servo", "cmd"].qpos[:, -1]))
    sag = x_end - x_cmd
    norm = np.linalg.norm(sag, axis=-1)  # 0.7-7.6 mm measured
    assert np.all(norm > 5e-4) and np.all(norm < 2e-2) and norm.max() > 2e-3, norm
    assert np.all(sag[:, 2] < 0), sag
    x_imp = np.asarray(bcjax.fk(robot, held["impedance", "cmd"].qpos[:, -1]))
    assert np.all(norm > 10 * np.linalg.norm(x_imp - x_cmd, axis=-1))


@pytest.fixture(scope="module")
def square_run(robot):
    """The default square (bcjax.eval.traj.square: 0.15 m, rounded corners, 0.1 m/s) with exact IK commands, sigma 0.

    simulate's defaults: impedance with inertial feedforward, starting at the path's own speed.
    """
    path = traj.square()
    q_ref, err = ground_truth(robot, path.x)
    assert err.max() < 1e-4
    q_sim, info = sim.simulate(robot, path.t, q_ref, jax.random.PRNGKey(0), 0.0)
    x_sim = np.asarray(bcjax.fk(robot, jnp.asarray(q_sim, jnp.float32)), np.float64)
    return {"path": path, "q_ref": q_ref, "q_sim": q_sim, "info": info, "err": np.linalg.norm(x_sim - path.x, axis=-1)}


def test_square_tracking_with_exact_commands(square_run):
    """The default square tracked with exact IK commands: mean <= 0.3 mm, max <= 1 mm."""
    err = square_run["err"]
    assert err.mean() <= 3e-4 and err.max() <= 1e-3, (err.mean(), err.max())  # 0.051 / 0.093 mm measured


def test_square_tracking_matches_cpu_mujoco(robot, square_run, mj_torque):
    """The simulated square equals the CPU-MuJoCo law fed the same commands, finite-difference velocities
    and accelerations (numpy.gradient), starting at the first velocity: within 1e-4 rad."""
    info, path, q_ref = square_run["info"], square_run["path"], square_run["q_ref"]
    dt = float(robot.mj_model.opt.timestep)
    t_sim, q_cmd = sim.command_sequence(path.t, q_ref, dt, 0.2)
    q_cmd = np.asarray(np.float32(np.clip(q_cmd, np.asarray(robot.q_min), np.asarray(robot.q_max))), np.float64)
    qd = np.gradient(q_cmd, dt, axis=0)
    ref = cpu_impedance(mj_torque, q_cmd, qd, np.float32(q_ref[0]), np.gradient(qd, dt, axis=0), qd[0])
    np.testing.assert_allclose(info["qpos_sim"][1:], ref, atol=1e-4, rtol=0)


def test_unknown_controller_raises(robot):
    """An unknown controller name raises ValueError naming the choices."""
    with pytest.raises(ValueError, match="controller must be one of"):
        sim.rollout(robot, jnp.asarray(Q_READY, jnp.float32), jax.random.PRNGKey(0), horizon=3, controller="pid")
    with pytest.raises(ValueError, match="controller must be one of"):
        sim.simulate(robot, np.array([0.0, 0.1]), np.stack([Q_READY] * 2), jax.random.PRNGKey(0), controller="PID")


# -- task-space feedback through the policy -----------------------------------------------------

#: A 0.1 m square turned 20 degrees, and a held point with the same grid length (one compile).
FB_PATH = traj.square(side=0.1, yaw=np.radians(20.0))


@pytest.fixture(scope="module")
def fb_runs(robot, trained):
    """The conftest policy on FB_PATH: open loop, simulate without feedback, feedback, and the IK floor."""
    params, path = trained["params"], FB_PATH
    q_ref, _ = ground_truth(robot, path.x)
    q_pred = np.asarray(bcjax.policy(params, jnp.asarray(path.x, jnp.float32)), np.float64)
    out = {"open": sim.hand_error_mm(robot, q_pred, path.x)}
    for s in (0.0, 0.5):
        key = jax.random.PRNGKey(4)
        q_nofb, _ = sim.simulate(robot, path.t, q_pred, key, s)
        q_fb, info = sim.simulate_feedback(robot, params, path.t, path.x, key, s)
        q_g0, _ = sim.simulate_feedback(robot, params, path.t, path.x, key, s, gain=0.0, start_iters=0)
        out[s] = {
            "nofb": q_nofb,
            "fb": sim.hand_error_mm(robot, q_fb, path.x),
            "g0": q_g0,
            "info": info,
            "floor": sim.sim_floor_mean_mm(robot, path.t, path.x, q_ref, key, s),
        }
    return out


@pytest.mark.parametrize("sigma", [0.0, 0.5])
def test_feedback_with_zero_gain_is_simulate(fb_runs, sigma):
    """gain 0 without start correction is simulate(pi(x_ref)) with the same noise: within 3e-4 rad.

    (qd_d is the policy's jvp along the reference there, finite differences of the interpolated
    commands in simulate: they differ at the path's knots; 1.5e-4 rad max measured at sigma 0.)
    """
    np.testing.assert_allclose(fb_runs[sigma]["g0"], fb_runs[sigma]["nofb"], atol=3e-4, rtol=0)


def test_feedback_removes_policy_error(robot, fb_runs):
    """sigma 0: feedback brings the policy to mean <= 0.3 mm, max <= 1 mm, from an open loop of > 1 mm."""
    e = fb_runs[0.0]["fb"]
    assert fb_runs["open"].mean() > 1.0
    assert e.mean() <= 0.3 and e.max() <= 1.0, (e.mean(), e.max(), fb_runs["open"].mean())


def test_feedback_under_noise_within_floor(fb_runs):
    """sigma 0.5: the feedback run's mean error is at most 1.1x the noise floor (exact IK commands, same noise)."""
    e, floor = fb_runs[0.5]["fb"], fb_runs[0.5]["floor"]
    assert floor > 1.0  # the noise matters
    assert e.mean() <= 1.1 * floor, (e.mean(), floor)


def test_feedback_step_settles_without_overshoot(robot, trained):
    """Holding a point from c = 0 with the default lead, the error converges to < 0.05 mm without overshoot (its
    component along the initial error never goes below -3% of it) and its peaks shrink in every 0.1 s window down to
    2 um; the
    plain integrator (lead 0) overshoots by more than 15%: what the velocity term removes."""
    n = len(FB_PATH.t)
    x = np.repeat(np.array([[0.45, 0.1, 0.45]]), n, 0)
    over = {}
    for lead in (sim.FEEDBACK_LEAD, 0.0):
        q_fb, info = sim.simulate_feedback(
            robot, trained["params"], FB_PATH.t, x, jax.random.PRNGKey(0), 0.0, start_iters=0, lead=lead
        )
        d = np.asarray(bcjax.fk(robot, jnp.asarray(info["qpos_sim"], jnp.float32)), np.float64) - x[0]
        err = np.linalg.norm(d, axis=-1)
        along = d @ (d[0] / err[0])
        over[lead] = -along.min() / err[0]
        if lead:
            assert err[0] > 1e-3  # the policy's own error at the start: something to correct
            assert err[-1] < 5e-5
            peaks = err[: 50 * 12].reshape(12, 50).max(axis=1)  # 0.1 s windows over the first 1.2 s
            above = peaks[:-1] > 2e-6  # (below 2 um the error sits at the simulation's float32 floor)
            assert above.sum() >= 4 and np.all(np.diff(peaks)[above] < 0), peaks * 1e3
    assert over[sim.FEEDBACK_LEAD] < 0.03 and over[0.0] > 0.15, over


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"gain": -1.0}, "gain must be finite"),
        ({"gain": np.nan}, "gain must be finite"),
        ({"lead": -0.01}, "lead must be finite"),
        ({"lead": np.inf}, "lead must be finite"),
        ({"sigma": -0.1}, "sigma must be finite"),
        ({"controller": "pd"}, "controller must be"),
    ],
)
def test_feedback_rejects_bad_input(robot, trained, kw, match):
    """Negative or non-finite gain or lead, negative sigma and an unknown controller raise ValueError."""
    args = {"sigma": 0.0, **kw}
    sigma = args.pop("sigma")
    with pytest.raises(ValueError, match=match):
        sim.simulate_feedback(robot, trained["params"], FB_PATH.t, FB_PATH.x, jax.random.PRNGKey(0), sigma, **args)
