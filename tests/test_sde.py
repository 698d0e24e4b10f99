"""The diffusion-SDE term (bcjax.sim.sde): MJX rollouts against CPU MuJoCo, the loss and its gradients.

Training with the term is tests/test_sde_train.py (a file of its own so that pytest-xdist's
--dist loadfile can run the two halves of this module's cost on the two workers).

Compiles are the cost here (on 2 CPU cores: ~6 s per rollout shape, ~30 s for the
reverse-mode gradient of sde_loss), so there are a few compiled functions, each called with
one shape:

* ``roll_held``: 2 commands held 200 steps (sigma traced),
* ``roll_seq``: 2 command sequences of 200 steps,
* ``loss_and_grad``: sde_loss and its gradient for 8 commands, horizon 30, 1 sample
  (sigma traced),
* ``loss_only``, ``loss_servo``, ``loss_command``: sde_loss alone for the same 8 commands.
"""

import copy
import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from conftest import cpu_impedance, mj_site_pos

import bcjax
from bcjax.robot.chain import Q_READY, sample_q
from bcjax.sim import sde

T_HOLD = 200  # steps of 2 ms: 0.4 s
#: Two commands near the ready pose [rad].
Q_CMD = (Q_READY + np.array([[0.1, 0.2, -0.1, 0.3, 0.05, -0.2, 0.1], [-0.3, 0.0, 0.2, -0.2, 0.1, 0.3, -0.2]])).astype(
    np.float32
)
#: The loss of the gradient tests: 8 commands, 30 steps, one noise sample, the last half averaged.
B, HORIZON = 8, 30
#: MJX (float32) vs MuJoCo (float64) joint velocities [rad/s].
QVEL_TOL = 1e-3


def _cfg(sigma, controller="servo"):
    return sde.SDEConfig(sigma=sigma, horizon=HORIZON, samples=1, controller=controller)


# These tests check the position servo against CPU MuJoCo's own actuators (tests/test_sim.py
# checks the default impedance controller against the same law written in Python).
roll_held = jax.jit(
    lambda robot, q, key, sigma: sde.rollout(robot, q, key, sigma=sigma, horizon=T_HOLD, controller="servo")
)
roll_seq = jax.jit(lambda robot, q, key, sigma: sde.rollout(robot, q, key, sigma=sigma, controller="servo"))


#: The gradient tests' loss: the default controller (impedance), rollouts from rest at the ready pose,
#: so that the dynamics matter at sigma 0 too (a held command at rest under gravity compensation
#: does not move). The suite's one compile of a gradient through the impedance rollouts.
def _grad_cfg(sigma):
    return sde.SDEConfig(sigma=sigma, horizon=HORIZON, samples=1, start="ready")


loss_and_grad = jax.jit(
    lambda robot, q, x, key, sigma: jax.value_and_grad(lambda q: sde.sde_loss(robot, q, x, key, _grad_cfg(sigma)))(q)
)
#: The same loss without its gradient (a fifth of the compile: the fast test of mutation runs).
loss_only = jax.jit(lambda robot, q, x, key, sigma: sde.sde_loss(robot, q, x, key, _grad_cfg(sigma)))
#: The loss under the servo, from rest at the command (the other start and controller).
loss_servo = jax.jit(lambda robot, q, x, key: sde.sde_loss(robot, q, x, key, _cfg(0.0)))
#: The loss under the default controller (impedance), from rest at the command: the same program as
#: tests/test_sde_train.py's held-out loss, so the run's compilation cache serves the second of the two.
loss_command = jax.jit(
    lambda robot, q, x, key: sde.sde_loss(
        robot, q, x, key, sde.SDEConfig(sigma=0.0, horizon=HORIZON, samples=1, start="command", controller="impedance")
    )
)


@pytest.fixture(scope="module")
def mj_free(robot):
    """A copy of robot.mj_model with constraints disabled, as bcjax.sim.sde simulates it."""
    m = copy.deepcopy(robot.mj_model)
    m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    return m


def mj_rollout(m, ctrl, q0):
    """CPU MuJoCo (float64) from rest at q0 (7,): qpos, qvel (T, 7) after each step and the hand (T, 3).

    ctrl: commands (T, 7) [rad], one per step.
    """
    d = mujoco.MjData(m)
    sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "ee")
    d.qpos[:] = q0
    qpos, qvel, hand = [], [], []
    for u in np.asarray(ctrl, np.float64):
        d.ctrl[:] = u
        mujoco.mj_step(m, d)
        qpos.append(d.qpos.copy())
        qvel.append(d.qvel.copy())
        mujoco.mj_kinematics(m, d)
        hand.append(d.site_xpos[sid].copy())
    return np.array(qpos), np.array(qvel), np.array(hand)


@pytest.fixture(scope="module")
def held(robot):
    """sigma = 0 rollouts of Q_CMD held T_HOLD steps, for two keys (and key 0 again)."""
    q = jnp.asarray(Q_CMD)
    return {k: roll_held(robot, q, jax.random.PRNGKey(k), 0.0) for k in (0, 1)} | {
        "again": roll_held(robot, q, jax.random.PRNGKey(0), 0.0)
    }


@pytest.fixture(scope="module")
def mj_held(mj_free):
    """CPU MuJoCo rollouts of Q_CMD held T_HOLD steps from rest at the command: [(qpos, qvel, hand)]."""
    return [mj_rollout(mj_free, np.repeat(q[None], T_HOLD, 0), q) for q in Q_CMD]


# -- rollouts -----------------------------------------------------------------------------


def test_sigma_zero_is_deterministic(held):
    """sigma = 0: the rollout is identical for the same key and for different keys."""
    for k in ("again", 1):
        np.testing.assert_array_equal(held[k].qpos, held[0].qpos)
        np.testing.assert_array_equal(held[k].qvel, held[0].qvel)


def test_rollout_matches_cpu_mujoco(robot, held, mj_held):
    """sigma = 0 matches mj_step without constraints: qpos within 1e-4 rad over 200 steps, hand within 0.1 mm."""
    for b, (qpos, qvel, hand) in enumerate(mj_held):
        # float32 MJX vs float64 MuJoCo: 5e-7 rad and 1e-7 m measured.
        np.testing.assert_allclose(held[0].qpos[b], qpos, atol=1e-4, rtol=0)
        np.testing.assert_allclose(held[0].qvel[b], qvel, atol=QVEL_TOL, rtol=0)
        x_final = np.asarray(bcjax.fk(robot, held[0].qpos[b, -1]))
        assert np.linalg.norm(x_final - hand[-1]) < 1e-4


def test_arm_sags_under_gravity(robot, held, mj_held):
    """The held arm settles more than 1 mm from fk(command), lower in z (~3 mm measured, both in MuJoCo)."""
    x_cmd = np.asarray(bcjax.fk(robot, jnp.asarray(Q_CMD)))
    for b, (_, _, hand) in enumerate(mj_held):
        x_sim = np.asarray(bcjax.fk(robot, held[0].qpos[b, -1]))
        sag = x_sim - x_cmd[b]
        assert np.linalg.norm(sag) > 1e-3
        assert sag[2] < -1e-3
        assert np.linalg.norm(hand[-1] - x_cmd[b]) > 1e-3  # the reference sags as much
        assert np.linalg.norm(sag) < 2e-2  # but the stiff servos hold it within 2 cm


def test_sigma_positive_is_random(robot, held):
    """sigma > 0: the same key reproduces its rollout, another key gives another one."""
    q = jnp.asarray(Q_CMD)
    a = roll_held(robot, q, jax.random.PRNGKey(0), 0.5)
    b = roll_held(robot, q, jax.random.PRNGKey(0), 0.5)
    c = roll_held(robot, q, jax.random.PRNGKey(1), 0.5)
    np.testing.assert_array_equal(a.qpos, b.qpos)
    assert np.abs(np.asarray(a.qpos - c.qpos)).max() > 1e-4
    assert np.abs(np.asarray(a.qpos - held[0].qpos)).max() > 1e-4
    # The noise perturbs, it does not throw the arm off its command (servo stiffness).
    assert np.abs(np.asarray(a.qpos[:, -1] - q)).max() < 0.1


def test_held_rollout_shape(held):
    """A held command (B, 7) with horizon T gives qpos and qvel of shape (B, T, 7)."""
    assert held[0].qpos.shape == (2, T_HOLD, 7) and held[0].qvel.shape == (2, T_HOLD, 7)


def test_sequence_rollout_matches_mujoco(robot, mj_free, held):
    """A command sequence (B, T, 7) gives (B, T, 7), follows a step change like MuJoCo (1e-4 rad)."""
    q = np.repeat(Q_CMD[:, None], T_HOLD, 1)
    q[:, T_HOLD // 2 :] += np.float32([0.2, -0.1, 0.1, 0.1, -0.2, 0.1, 0.3])  # a new command at 0.2 s
    traj = roll_seq(robot, jnp.asarray(q), jax.random.PRNGKey(0), 0.0)
    assert traj.qpos.shape == (2, T_HOLD, 7) and traj.qvel.shape == (2, T_HOLD, 7)
    # Before the change it is the held rollout.
    np.testing.assert_allclose(traj.qpos[:, : T_HOLD // 2], held[0].qpos[:, : T_HOLD // 2], atol=1e-6, rtol=0)
    for b in range(2):
        qpos, _, _ = mj_rollout(mj_free, q[b], q[b, 0])
        np.testing.assert_allclose(traj.qpos[b], qpos, atol=1e-4, rtol=0)
    # And it does move toward the new command.
    assert np.abs(np.asarray(traj.qpos[:, -1] - held[0].qpos[:, -1])).max() > 0.1


def test_held_command_needs_horizon(robot):
    """A single command (7,) without a horizon raises ValueError."""
    with pytest.raises(ValueError, match="needs a horizon"):
        sde.rollout(robot, jnp.asarray(Q_READY, jnp.float32), jax.random.PRNGKey(0))


@pytest.mark.parametrize("shape", [(6,), (2, 8), (2, 5, 3)])
def test_rollout_wrong_last_dim_raises(robot, shape):
    """Commands whose last dimension is not 7 raise ValueError."""
    with pytest.raises(ValueError, match=r"q_cmd must have shape \(\.\.\., 7\)"):
        sde.rollout(robot, jnp.zeros(shape), jax.random.PRNGKey(0), horizon=5)


def test_command_outside_limits_is_clipped(robot, held):
    """Commands outside the joint limits give exactly the rollout of the clipped commands."""
    q_out = Q_CMD + np.float32([[4.0, 0, 0, 2.0, 0, 0, 0], [0, -3.0, 0, 0, 0, 5.0, -4.0]])
    q_clip = np.clip(q_out, np.asarray(robot.q_min), np.asarray(robot.q_max))
    assert np.any(q_clip != q_out)
    a = roll_held(robot, jnp.asarray(q_out), jax.random.PRNGKey(0), 0.0)
    b = roll_held(robot, jnp.asarray(q_clip), jax.random.PRNGKey(0), 0.0)
    np.testing.assert_array_equal(a.qpos, b.qpos)
    assert np.abs(np.asarray(a.qpos - held[0].qpos)).max() > 0.1  # it is not the unclipped command's
    # It started at rest at the clipped command and stays near it.
    assert np.abs(np.asarray(a.qpos[:, 0]) - q_clip).max() < 1e-2


# -- the loss and its gradient --------------------------------------------------------------


@pytest.fixture(scope="module")
def near_ready():
    """8 commands within 0.02 rad of the ready pose, and targets 0-5 mm off their fk.

    From rest at the ready pose every torque of the impedance law stays inside TAU_MAX (a clipped
    torque has a kink that finite differences straddle).
    """
    rng = np.random.default_rng(0)
    q = (Q_READY + rng.uniform(-0.02, 0.02, (B, 7))).astype(np.float32)
    off = rng.uniform(-5e-3, 5e-3, (B, 3)).astype(np.float32)
    return jnp.asarray(q), off


def test_sde_loss_matches_cpu_mujoco(robot, mj_torque, near_ready):
    """sigma = 0: sde_loss (impedance, from the ready pose) equals the tail-mean squared hand error of
    CPU MuJoCo running the law in Python (conftest.cpu_impedance), 1e-3 relative."""
    q, off = near_ready
    x = np.asarray(bcjax.fk(robot, q)) + off
    loss = loss_only(robot, q, jnp.asarray(x), jax.random.PRNGKey(0), 0.0)
    t0 = int(round(0.5 * HORIZON))  # tail = 0.5 of the horizon: steps t0..T-1
    ref = []
    for b in range(B):
        cmd = np.repeat(np.asarray(q[b], np.float64)[None], HORIZON, 0)
        qpos = cpu_impedance(mj_torque, cmd, np.zeros_like(cmd), Q_READY)
        hand = mj_site_pos(mj_torque, qpos[t0:])
        ref.append(np.mean(np.sum((hand - x[b]) ** 2, -1)))
    assert np.ptp(ref) > 0 and float(loss) == pytest.approx(np.mean(ref), rel=1e-3)
    # sigma reaches the rollouts: the same key with noise gives another, larger loss.
    assert float(loss_only(robot, q, jnp.asarray(x), jax.random.PRNGKey(0), 0.5)) > 1.01 * float(loss)


def test_sde_loss_start_and_controller_options(robot, mj_free, near_ready):
    """start='command' rolls out from rest at the command (impedance: it stays there, so the loss is |fk(q) - x|^2);
    controller='servo' is CPU MuJoCo's own position servos from the same start (1e-3 rel)."""
    q, off = near_ready
    x = jnp.asarray(np.asarray(bcjax.fk(robot, q)) + off)
    key = jax.random.PRNGKey(0)
    held = float(loss_command(robot, q, x, key))
    assert held == pytest.approx(float(np.mean(np.sum(off.astype(np.float64) ** 2, -1))), rel=1e-3)
    servo = float(loss_servo(robot, q, x, key))
    t0 = int(round(0.5 * HORIZON))
    ref = [
        np.mean(
            np.sum(
                (
                    mj_rollout(mj_free, np.repeat(np.asarray(q[b])[None], HORIZON, 0), np.asarray(q[b]))[2][t0:]
                    - np.asarray(x[b])
                )
                ** 2,
                -1,
            )
        )
        for b in range(B)
    ]
    assert servo == pytest.approx(np.mean(ref), rel=1e-3) and servo > 1.05 * held  # the servo sags


@pytest.mark.parametrize("sigma", [0.0, 0.5])
def test_sde_loss_grad_matches_finite_differences(robot, near_ready, sigma):
    """d sde_loss / d q_cmd through the impedance rollouts equals central differences (h 1e-3 rad, fixed key),
    within 1e-2 of max |g|."""
    q, off = near_ready
    x = bcjax.fk(robot, q) + off
    key = jax.random.PRNGKey(3)
    loss, g = loss_and_grad(robot, q, x, key, sigma)
    g = np.asarray(g)
    assert np.isfinite(g).all()
    h = 1e-3
    rows = (0, 5)  # the loss is a mean over the batch: rows' gradients are independent
    fd = np.zeros((len(rows), 7))
    for i, b in enumerate(rows):
        for j in range(7):
            e = np.zeros((B, 7), np.float32)
            e[b, j] = h
            fd[i, j] = (
                float(loss_and_grad(robot, q + e, x, key, sigma)[0])
                - float(loss_and_grad(robot, q - e, x, key, sigma)[0])
            ) / (2 * h)
    scale = np.abs(g[list(rows)]).max()
    assert scale > 0
    # The hand origin lies on joint 7's axis, so that column is ~0 and only an absolute test makes sense.
    assert np.abs(fd - g[list(rows)]).max() / scale < 1e-2  # 1e-4..3e-4 measured


def test_no_nan_gradients_random_commands(robot):
    """sigma = 0.5: random in-limit commands (and ones at the limits) give finite loss and gradients."""
    q = sample_q(robot, jax.random.PRNGKey(5), (B,))
    q = q.at[0].set(robot.q_min).at[1].set(robot.q_max)
    x = bcjax.fk(robot, q) + 0.01
    for k in range(3):
        loss, g = loss_and_grad(robot, q, x, jax.random.PRNGKey(k), 0.5)
        assert np.isfinite(float(loss)) and float(loss) > 0
        assert np.isfinite(np.asarray(g)).all()
        assert np.abs(np.asarray(g)[2:]).max() > 0


def test_sde_loss_rejects_bad_inputs(robot):
    """sde_loss raises ValueError for targets not (..., 3) and an unknown start option."""
    q = jnp.asarray(Q_CMD)
    with pytest.raises(ValueError, match=r"x_target must have shape \(\.\.\., 3\)"):
        sde.sde_loss(robot, q, jnp.zeros((2, 2)), jax.random.PRNGKey(0), _cfg(0.0))
    with pytest.raises(ValueError, match="start must be 'command' or 'ready'"):
        sde.sde_loss(robot, q, jnp.zeros((2, 3)), jax.random.PRNGKey(0), dataclasses.replace(_cfg(0.0), start="home"))


# -- SDEConfig ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs, pattern",
    [
        (dict(sigma=-0.1), "sigma must be a finite number >= 0"),
        (dict(sigma=float("nan")), "sigma must be a finite number >= 0"),
        (dict(sigma=float("inf")), "sigma must be a finite number >= 0"),
        (dict(horizon=0), "horizon must be a positive integer"),
        (dict(horizon=2.0), "horizon must be a positive integer"),
        (dict(horizon=True), "horizon must be a positive integer"),
        (dict(samples=0), "samples must be a positive integer"),
        (dict(samples=False), "samples must be a positive integer"),
        (dict(tail=0.0), r"tail must be in \(0, 1\]"),
        (dict(tail=1.01), r"tail must be in \(0, 1\]"),
        (dict(start="home"), "start must be 'command' or 'ready'"),
    ],
)
def test_sde_config_rejects_bad_values(kwargs, pattern):
    """SDEConfig names the bad option: sigma < 0 or non-finite, horizon/samples not positive ints, tail outside (0, 1], start."""
    with pytest.raises(ValueError, match=pattern):
        sde.SDEConfig(**kwargs)


def test_sde_config_accepts_edges_and_traced_sigma():
    """sigma 0, horizon 1, samples 1, tail 1 are valid, and a traced sigma is accepted (checked where concrete)."""
    cfg = sde.SDEConfig(sigma=0.0, horizon=1, samples=1, tail=1.0, start="ready")
    assert (cfg.sigma, cfg.horizon, cfg.samples, cfg.tail, cfg.start) == (0.0, 1, 1, 1.0, "ready")
    assert jax.jit(lambda s: sde.SDEConfig(sigma=s).sigma * 2)(0.25) == 0.5


@pytest.mark.parametrize("tail, t0", [(0.2, 8), (0.5, 5), (0.75, 2), (1.0, 0), (0.01, 9)])
def test_settle_error_averages_the_tail(robot, mj_free, tail, t0):
    """settle_error averages |fk(q_t) - x|^2 over steps t >= round((1 - tail) T) only (at least the last),
    against CPU MuJoCo's hand positions of a made-up 10-step trajectory (1e-5 rel)."""
    rng = np.random.default_rng(3)
    qpos = (Q_READY + rng.uniform(-0.5, 0.5, (2, 10, 7))).astype(np.float32)
    x = rng.uniform([0.2, -0.3, 0.2], [0.6, 0.3, 0.7], (2, 3)).astype(np.float32)
    got = np.asarray(
        sde.settle_error(robot, sde.Rollout(jnp.asarray(qpos), jnp.zeros_like(qpos)), jnp.asarray(x), tail)
    )
    d = mujoco.MjData(mj_free)
    sid = mujoco.mj_name2id(mj_free, mujoco.mjtObj.mjOBJ_SITE, "ee")
    ref = np.zeros(2)
    for b in range(2):
        err = []
        for t in range(t0, 10):
            d.qpos[:] = qpos[b, t]
            mujoco.mj_kinematics(mj_free, d)
            err.append(np.sum((d.site_xpos[sid] - x[b]) ** 2))
        ref[b] = np.mean(err)
    np.testing.assert_allclose(got, ref, rtol=1e-5)
    # Leading batch dimensions (samples, targets) are kept: (3, 2, T, 7) gives (3, 2).
    qpos3 = np.stack([qpos, qpos[::-1], qpos + 0.01]).astype(np.float32)
    got3 = np.asarray(
        sde.settle_error(robot, sde.Rollout(jnp.asarray(qpos3), jnp.zeros_like(qpos3)), jnp.asarray(x)[None], tail)
    )
    assert got3.shape == (3, 2)
    np.testing.assert_allclose(got3[0], ref, rtol=1e-5)
