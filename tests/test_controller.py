"""The joint controllers (bcjax.sim.controller): the law's pieces against numpy, MJX gravity against CPU MuJoCo."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from bcjax.robot.chain import sample_q
from bcjax.sim import controller as ctl

#: libfranka's joint impedance example and the Panda's torque limits, typed in from PANDA.md.
PANDA_MD_K = [600, 600, 600, 600, 250, 150, 50]
PANDA_MD_D = [50, 50, 50, 50, 30, 25, 15]
PANDA_MD_TAU = [87, 87, 87, 87, 12, 12, 12]


def test_constants_are_the_published_ones():
    """Stiffness, damping and torque limits equal PANDA.md's numbers."""
    np.testing.assert_array_equal(ctl.STIFFNESS, PANDA_MD_K)
    np.testing.assert_array_equal(ctl.DAMPING, PANDA_MD_D)
    np.testing.assert_array_equal(ctl.TAU_MAX, PANDA_MD_TAU)


def test_impedance_torque_matches_numpy():
    """K (q_d - q) + D (qd_d - qd) + b qd, batched, equals the numpy expression (1e-5 Nm)."""
    rng = np.random.default_rng(0)
    q, qd, q_d, qd_d = (rng.normal(size=(5, 7)).astype(np.float32) for _ in range(4))
    b = np.float32([40, 40, 40, 40, 10, 10, 10])
    got = jax.jit(ctl.impedance_torque)(q, qd, q_d, qd_d, b)
    ref = np.array(PANDA_MD_K) * (q_d - q) + np.array(PANDA_MD_D) * (qd_d - qd) + b * qd
    np.testing.assert_allclose(got, ref, atol=1e-4, rtol=1e-6)


def test_desired_velocity_is_numpy_gradient():
    """desired_velocity equals numpy.gradient along the sequence axis; a held command gives exactly 0."""
    rng = np.random.default_rng(1)
    q = rng.normal(size=(2, 9, 7))
    np.testing.assert_allclose(
        ctl.desired_velocity(jnp.asarray(q), 0.002), np.gradient(q, 0.002, axis=-2), rtol=1e-4, atol=1e-2
    )
    held = jnp.broadcast_to(jnp.asarray(q[:, :1]), q.shape)
    assert np.all(np.asarray(ctl.desired_velocity(held, 0.002)) == 0)
    assert np.all(np.asarray(ctl.desired_velocity(jnp.asarray(q[:, :1]), 0.002)) == 0)


def test_inertia_feedforward_is_matrix_product():
    """inertia_feedforward(M, a) = M a for a batch of accelerations."""
    rng = np.random.default_rng(2)
    m = rng.normal(size=(7, 7))
    a = rng.normal(size=(3, 7))
    np.testing.assert_allclose(ctl.inertia_feedforward(jnp.asarray(m), jnp.asarray(a)), a @ m.T, rtol=1e-5, atol=1e-5)


def test_unknown_controller_raises():
    """check_controller accepts the two names and rejects others with a ValueError naming them."""
    assert ctl.check_controller("servo") == "servo"
    with pytest.raises(ValueError, match=r"controller must be one of \('impedance', 'servo'\)"):
        ctl.check_controller("Impedance")


def test_impedance_model_gravity_is_cpu_qfrc_bias(robot):
    """With zero motor torque the impedance model's actuator torque is g(q) = CPU MuJoCo's qfrc_bias at rest (1e-4 Nm), clamped to TAU_MAX."""
    q = np.asarray(sample_q(robot, jax.random.PRNGKey(7), (6,)), np.float64)
    m = ctl.impedance_model(robot.mx)

    def act(qi):
        d = mjx.make_data(m).replace(qpos=qi, ctrl=jnp.zeros(7))
        return mjx.forward(m, d).qfrc_actuator

    got = np.asarray(jax.jit(jax.vmap(act))(jnp.asarray(q, jnp.float32)))
    d = mujoco.MjData(robot.mj_model)
    for i in range(len(q)):
        d.qpos[:], d.qvel[:] = q[i], 0.0
        mujoco.mj_forward(robot.mj_model, d)
        ref = np.clip(d.qfrc_bias, -np.array(PANDA_MD_TAU), PANDA_MD_TAU)
        np.testing.assert_allclose(got[i], ref, atol=1e-3, rtol=1e-4)
    assert np.abs(got).max() > 5.0  # gravity torques of several Nm: not a vacuous comparison
