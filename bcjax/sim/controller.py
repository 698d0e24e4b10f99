"""The Panda's joint controllers in MJX: gravity-compensated joint impedance, and the plain position servo.

``impedance`` (the default of ``bcjax.sim.rollout``) is the control law of a real Franka
driven through libfranka's joint impedance example:

    tau = clip(K (q_d - q) + D (qd_d - qd) + g(q) + b qd,  -tau_max, tau_max)        [Nm]

- K = 600, 600, 600, 600, 250, 150, 50 Nm/rad and D = 50, 50, 50, 50, 30, 25, 15 Nms/rad:
  the stiffness and damping of libfranka's ``joint_impedance_control`` example (Franka's
  public robot documentation; /work/shared/PANDA.md, "The controller of the real robot").
- tau_max = 87 Nm (joints 1-4) and 12 Nm (joints 5-7): the Panda's joint torque limits
  (Franka's "Control parameters" page; PANDA.md, "Limits"), applied to the *total* joint
  torque, gravity compensation included.
- g(q): the gravity torque of the model's own masses (Gaz et al. 2019, assets/panda/README.md),
  computed by MJX inside ``mjx.step`` with MuJoCo's body ``gravcomp`` routed through the
  actuators (``jnt_actgravcomp``), so it is evaluated at the current q of every step, is
  clamped together with the rest of the torque (``jnt_actfrcrange``) and is differentiable.
  A real Franka compensates gravity internally in the same way.
- b qd, friction compensation: b is the model's joint damping (``dof_damping``: 40 Nms/rad on
  joints 1-4, 10 on 5-7, a simulation choice of assets/panda/README.md), cancelled as a real
  Franka's controller cancels its joint friction.
- qd_d, the desired joint velocity: finite differences of the command sequence (zero for a
  held command), ``desired_velocity``.

On top of the law, by default (``rollout(..., inertia_ff=True)``), an inertial feedforward
M(q) qdd_d (``inertia_feedforward``): the mass matrix of the model (MJX's, from the previous
step's state, 2 ms old) times the desired acceleration (finite differences of qd_d; zero for
a held command, so the SDE term's held rollouts are the plain law). A libfranka user can send
it (franka::Model::mass) with the torque command. Why: with the law alone, K = 600 lags the
1 m/s^2 of the default square's 1 cm corners at 0.1 m/s even with exact IK commands, the error
peaking at the corners (and at a start from rest); the feedforward, with the path joined at its
own speed (``simulate(start="moving")``), removes most of that lag (tests/test_sim.py bounds the
default square's error with exact commands).

The model's position actuators become unit-gain torque motors (ctrl = the torque above without
g(q)); libfranka's example also feeds Coriolis forward, which this law (the issue's) leaves out
(at 0.1 m/s it is ~1e-3 Nm). ``servo`` is the MJCF as written: position servos (kp 4500 / 2000
Nm/rad) without gravity compensation, which sag a few millimetres below their command.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float
from mujoco import mjx

from bcjax._util.errors import InvalidArgumentError

# The controllers' names (CONTROLLERS, the first the default) live where the options are, importable without JAX.
from bcjax.sim.options import CONTROLLERS, check_controller  # noqa: F401  (re-exported)

#: Joint stiffness K of libfranka's joint impedance example [Nm/rad].
STIFFNESS = np.array([600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0])
#: Joint damping D of libfranka's joint impedance example [Nms/rad].
DAMPING = np.array([50.0, 50.0, 50.0, 50.0, 30.0, 25.0, 15.0])
#: Joint torque limits of the Panda (PANDA.md) [Nm].
TAU_MAX = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])


def impedance_model(m: mjx.Model) -> mjx.Model:
    """The MJX model for the impedance law: gravcomp through the actuators, torque motors, torque clamp.

    Args:
        m: The Panda's MJX model (7 hinge joints, 7 joint actuators), e.g. ``robot.mx`` with
            constraints disabled.

    Returns:
        The same model where every body has gravcomp 1 added as actuator force, the actuators
        are torque motors without control or force limits (ctrl [Nm] -> joint torque), and the
        total actuator torque of each joint (motor + gravity compensation) is clamped to TAU_MAX.
    """
    nu, njnt = m.nu, m.njnt
    if nu != 7 or njnt != 7:
        raise InvalidArgumentError(f"the impedance model needs 7 joints and 7 actuators, got {njnt} and {nu}")
    gain = jnp.zeros_like(m.actuator_gainprm).at[:, 0].set(1.0)
    return m.replace(
        body_gravcomp=jnp.ones_like(m.body_gravcomp),
        ngravcomp=int(m.nbody),
        flg_gravcomp=True,
        jnt_actgravcomp=np.ones(njnt, dtype=np.asarray(m.jnt_actgravcomp).dtype),
        jnt_actfrclimited=np.ones(njnt, dtype=np.asarray(m.jnt_actfrclimited).dtype),
        jnt_actfrcrange=jnp.asarray(np.stack([-TAU_MAX, TAU_MAX], -1), m.jnt_actfrcrange.dtype),
        actuator_gainprm=gain,
        actuator_biasprm=jnp.zeros_like(m.actuator_biasprm),
        actuator_ctrllimited=np.zeros(nu, dtype=np.asarray(m.actuator_ctrllimited).dtype),
        actuator_forcelimited=np.zeros(nu, dtype=np.asarray(m.actuator_forcelimited).dtype),
    )


def impedance_torque(
    q: Float[Array, "*batch 7"],
    qd: Float[Array, "*batch 7"],
    q_d: Float[Array, "*batch 7"],
    qd_d: Float[Array, "*batch 7"],
    friction: Float[Array, 7],
) -> Float[Array, "*batch 7"]:
    """The impedance law without gravity: K (q_d - q) + D (qd_d - qd) + b qd [Nm].

    Args:
        q, qd: Measured joint angles [rad] and velocities [rad/s].
        q_d, qd_d: Desired joint angles [rad] and velocities [rad/s].
        friction: The joint damping b cancelled by friction compensation [Nms/rad].

    Returns:
        The torque sent to the motors; MJX adds g(q) and clamps the sum to TAU_MAX.
    """
    k = jnp.asarray(STIFFNESS, q.dtype)
    d = jnp.asarray(DAMPING, q.dtype)
    return k * (q_d - q) + d * (qd_d - qd) + friction * qd


def inertia_feedforward(mass: Float[Array, "7 7"], qdd_d: Float[Array, "*batch 7"]) -> Float[Array, "*batch 7"]:
    """The inertial feedforward M(q) qdd_d [Nm]: mass matrix [kg m^2] times desired accelerations [rad/s^2]."""
    return qdd_d @ mass.T


def desired_velocity(q_cmd: Float[Array, "*batch T 7"], dt: float) -> Float[Array, "*batch T 7"]:
    """Desired joint velocities [rad/s] of a command sequence, one command per step of ``dt`` [s].

    Central differences inside, one-sided at the ends (numpy.gradient's rule); a held
    command gives exactly zero.
    """
    if q_cmd.shape[-2] < 2:
        return jnp.zeros_like(q_cmd)
    fwd = (q_cmd[..., 1:, :] - q_cmd[..., :-1, :]) / dt
    inner = 0.5 * (fwd[..., 1:, :] + fwd[..., :-1, :])
    return jnp.concatenate([fwd[..., :1, :], inner, fwd[..., -1:, :]], axis=-2)
