"""Shared fixtures: the Panda, jitted kinematics and independent references.

``import bcjax`` must come before jax so that bcjax's XLA CPU flag
(``--xla_cpu_use_fusion_emitters=false``) is in XLA_FLAGS when JAX starts its
backend; without it MJX code compiles and runs far slower on CPU.

One JAX compilation cache serves the whole run: the test processes (pytest-xdist
workers) and the command lines the CLI tests start all compile the same programs
(the shared dataset's IK, the training chunk, eval's rollouts), and each compiles
them once. It lives in a fresh temporary folder of this run (made by the first
process, inherited by the others through the environment, removed at the end),
so nothing compiled by another checkout or version is ever read.

XLA's backend compiles at -O0 here (below), for compile time.
"""

import collections
import os
import shutil
import tempfile

if "BCJAX_TEST_JAX_CACHE" not in os.environ:  # the first process of the run (pytest-xdist's controller)
    os.environ["BCJAX_TEST_JAX_CACHE"] = tempfile.mkdtemp(prefix="bcjax-test-jax-cache-")
    os.environ["BCJAX_TEST_JAX_CACHE_OWNER"] = str(os.getpid())
os.environ["JAX_COMPILATION_CACHE_DIR"] = os.environ["BCJAX_TEST_JAX_CACHE"]
os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0.5"
os.environ["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"] = "0"
# The suite checks numbers, not speed: XLA's LLVM backend at -O0 compiles the MJX programs ~30%
# faster (IEEE semantics are the same; no fast-math at any level). The benchmarks run at the default.
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0").strip()

import bcjax  # noqa: E402, I001  (first: sets XLA_FLAGS before jax starts)

import jax  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from bcjax.robot.chain import PANDA_XML  # noqa: E402


def pytest_unconfigure(config):
    """The process that made the run's compilation cache removes it."""
    if os.environ.get("BCJAX_TEST_JAX_CACHE_OWNER") == str(os.getpid()):
        shutil.rmtree(os.environ["BCJAX_TEST_JAX_CACHE"], ignore_errors=True)


# --- The order of the files: the costly ones first -----------------------------------------
#
# make test hands whole files to its two pytest-xdist workers (--dist loadfile), the next one in
# the queue to whichever worker is nearly done. xdist's own queue puts the files with most tests
# first, so a long file of few tests (tests/test_sde_train.py: 5 tests, 2.5 min) would start near
# the end and the run would wait for it on one worker while the other idles. Longest first, the
# short files fill in at the end and the two workers finish together.

#: The files that cost most on one worker [s]: pytest --durations=0, one file at a time, cold
#: compilation cache, on the 2-core CI machine. They are handed out in this order (costliest
#: first), then the others by test count, most first (xdist's order). Approximate figures: only
#: their order matters.
SLOW_FILES = {
    "test_sde_train.py": 154,
    "test_examples.py": 150,
    "test_sde.py": 100,
    "test_bench.py": 73,
    "test_ik.py": 70,
    "test_sim.py": 64,
    "test_fuse.py": 40,
    "test_eval.py": 33,
}


def pytest_configure(config):
    """Let pytest-xdist hand out the files in collection order (set below), not by test count."""
    if getattr(config.option, "loadscopereorder", None) is not None:
        config.option.loadscopereorder = False


def pytest_collection_modifyitems(config, items):
    """Collection order: SLOW_FILES costliest first, then the other files by test count (most first);
    the tests of each file stay together and in their written order (the sort is stable)."""
    count = collections.Counter(item.path.name for item in items)
    items.sort(key=lambda item: (-SLOW_FILES.get(item.path.name, 0), -count[item.path.name]))


#: Joint limits of PANDA.md [rad], typed in from the table (not read from bcjax).
PANDA_MD_Q_MIN = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
PANDA_MD_Q_MAX = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])

#: Modified (Craig) DH rows of PANDA.md: (a, d, alpha); theta = q_i. Last row is the flange.
PANDA_MD_DH = np.array(
    [
        [0.0, 0.333, 0.0],
        [0.0, 0.0, -np.pi / 2],
        [0.0, 0.316, np.pi / 2],
        [0.0825, 0.0, np.pi / 2],
        [-0.0825, 0.384, -np.pi / 2],
        [0.0, 0.0, np.pi / 2],
        [0.088, 0.0, np.pi / 2],
    ]
)
PANDA_MD_FLANGE = (0.0, 0.107, 0.0)  # a, d, alpha; theta = 0


def _rot_x(alpha):
    c, s = np.cos(alpha), np.sin(alpha)
    t = np.zeros(np.shape(alpha) + (4, 4))
    t[..., 0, 0] = 1.0
    t[..., 1, 1], t[..., 1, 2] = c, -s
    t[..., 2, 1], t[..., 2, 2] = s, c
    t[..., 3, 3] = 1.0
    return t


def _rot_z(theta):
    c, s = np.cos(theta), np.sin(theta)
    t = np.zeros(np.shape(theta) + (4, 4))
    t[..., 0, 0], t[..., 0, 1] = c, -s
    t[..., 1, 0], t[..., 1, 1] = s, c
    t[..., 2, 2] = 1.0
    t[..., 3, 3] = 1.0
    return t


def _trans(x, y, z):
    t = np.eye(4)
    t[:3, 3] = (x, y, z)
    return t


def dh_fk(q) -> np.ndarray:
    """Flange origin (..., 3) [m] from the PANDA.md modified-DH table, numpy float64.

    T_i = RotX(alpha) TransX(a) RotZ(theta) TransZ(d), composed base to flange.
    """
    q = np.asarray(q, np.float64)
    t = np.broadcast_to(np.eye(4), q.shape[:-1] + (4, 4))
    for i, (a, d, alpha) in enumerate(PANDA_MD_DH):
        link = _rot_x(alpha) @ _trans(a, 0, 0) @ _rot_z(q[..., i]) @ _trans(0, 0, d)
        t = t @ link
    a, d, alpha = PANDA_MD_FLANGE
    t = t @ _rot_x(alpha) @ _trans(a, 0, 0) @ _rot_z(0.0) @ _trans(0, 0, d)
    return t[..., :3, 3]


@pytest.fixture(scope="session")
def robot():
    """The Panda of assets/panda/ (bcjax.load_panda())."""
    return bcjax.load_panda()


@pytest.fixture(scope="session")
def fk_jit():
    """bcjax.fk under jax.jit (robot passed as a pytree argument)."""
    return jax.jit(bcjax.fk)


@pytest.fixture(scope="session")
def mj_model():
    """A CPU MuJoCo model loaded here from the same XML (independent of bcjax's copy)."""
    return mujoco.MjModel.from_xml_path(str(PANDA_XML))


@pytest.fixture(scope="session")
def q_samples(mj_model):
    """300 uniform in-limit q (float32 values) drawn with numpy from the MJCF ranges,
    plus q = 0 clipped into limits and the ready pose; shape (302, 7)."""
    rng = np.random.default_rng(12345)
    lo, hi = mj_model.jnt_range[:7, 0], mj_model.jnt_range[:7, 1]
    q = rng.uniform(lo, hi, size=(300, 7))
    q = np.concatenate([q, np.clip(np.zeros((1, 7)), lo, hi), bcjax.Q_READY[None]])
    # Round to float32 once so that jax (float32) and the float64 references see the same angles.
    return q.astype(np.float32)


def mj_site_pos(m: mujoco.MjModel, q: np.ndarray, site: str = "ee") -> np.ndarray:
    """site_xpos of ``site`` after mj_kinematics for each row of q, float64 (N, 3)."""
    d = mujoco.MjData(m)
    sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, site)
    out = np.empty((len(q), 3))
    for i, qi in enumerate(np.asarray(q, np.float64)):
        d.qpos[:] = qi
        mujoco.mj_kinematics(m, d)
        out[i] = d.site_xpos[sid]
    return out


def mj_site_jacp(m: mujoco.MjModel, q: np.ndarray, site: str = "ee") -> np.ndarray:
    """Positional Jacobian (N, 3, 7) of ``site`` from mj_jacSite, float64."""
    d = mujoco.MjData(m)
    sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, site)
    out = np.empty((len(q), 3, 7))
    jacp = np.zeros((3, m.nv))
    for i, qi in enumerate(np.asarray(q, np.float64)):
        d.qpos[:] = qi
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_jacSite(m, d, jacp, None, sid)
        out[i] = jacp[:, :7]
    return out


@pytest.fixture(scope="session")
def mj_torque(robot):
    """CPU MuJoCo copy of the Panda with constraints off and the actuators producing no force (for cpu_impedance)."""
    import copy

    m = copy.deepcopy(robot.mj_model)
    m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    m.actuator_gainprm[:] = 0.0
    m.actuator_biasprm[:] = 0.0
    return m


def cpu_impedance(m, q_d, qd_d, q0, qdd_d=None, qd0=None):
    """The impedance law in a Python loop on CPU MuJoCo (float64): qpos (T, 7) after each step.

    Written from the law of bcjax.sim.controller's docstring, independently of its MJX realisation:
    g(q) from mj_forward's qfrc_bias at zero velocity, the clipped torque through qfrc_applied
    (m: ``mj_torque``). q_d, qd_d, qdd_d: desired angles [rad], velocities [rad/s] and
    accelerations [rad/s^2] (T, 7), one per step (qdd_d None: no inertial feedforward); q0, qd0
    (7,) the start (qd0 None: at rest). The feedforward uses the mass matrix of the previous step
    (none at the first).
    """
    from bcjax.sim.controller import DAMPING, STIFFNESS, TAU_MAX

    d, dg = mujoco.MjData(m), mujoco.MjData(m)
    d.qpos[:] = q0
    if qd0 is not None:
        d.qvel[:] = qd0
    mass = np.zeros((7, 7))
    out = []
    for k, (qk, vk) in enumerate(zip(np.asarray(q_d, np.float64), np.asarray(qd_d, np.float64))):
        dg.qpos[:], dg.qvel[:] = d.qpos, 0.0
        mujoco.mj_forward(m, dg)  # qfrc_bias at zero velocity = g(q)
        tau = STIFFNESS * (qk - d.qpos) + DAMPING * (vk - d.qvel) + dg.qfrc_bias + m.dof_damping * d.qvel
        if qdd_d is not None:
            tau = tau + mass @ qdd_d[k]
        d.qfrc_applied[:] = np.clip(tau, -TAU_MAX, TAU_MAX)
        mujoco.mj_step(m, d)
        mujoco.mj_fullM(m, d, mass)  # M at the state this step started from
        out.append(d.qpos.copy())
    return np.array(out)


@pytest.fixture(scope="session")
def mj_ref(mj_model, q_samples):
    """CPU MuJoCo (float64) ee-site positions for q_samples, (302, 3) [m]."""
    return mj_site_pos(mj_model, q_samples)


# --- Shared by tests/test_data.py, tests/test_train.py and tests/test_sde_train.py ---------
#
# One IK-labelled dataset and one trained policy per session: every IK shape and every
# training configuration is a separate multi-second XLA compile on CPU, so the data, train
# and SDE tests share these instead of building their own.

#: The shared dataset: 400 targets solved in one chunk of 400, and 400 continuity pairs, so
#: that every ik_jit call of the data pipeline has the one shape (400, 3).
N_DATA = 400
#: Epochs of the shared training run (the paper's network and Adam, default cosine schedule).
TRAIN_EPOCHS = 300


@pytest.fixture(scope="session")
def data_config():
    """The DataConfig of the shared dataset (default workspace, seed 0, one IK shape)."""
    from bcjax.data.builder import DataConfig

    return DataConfig(n=N_DATA, seed=0, chunk=N_DATA, continuity_pairs=N_DATA)


@pytest.fixture(scope="session")
def ik_dataset(data_config):
    """(Dataset, summary) of bcjax.data.build(data_config) on bcjax's default robot.

    The default robot (not the ``robot`` fixture) is used because ``python -m bcjax.data``
    uses it too: jit caches key on the robot's static MuJoCo model, so the CLI test then
    reuses this compile.
    """
    from bcjax.data.builder import build
    from bcjax.robot.chain import default_robot

    return build(data_config, default_robot(), progress=False)


@pytest.fixture(scope="session")
def trained(robot, ik_dataset, tmp_path_factory):
    """The paper's network trained TRAIN_EPOCHS epochs on ik_dataset by the paper's loop (full batch, MSE,
    lr 1e-3; bcjax's cosine decay), saved as a checkpoint.

    A dict: cfg (TrainConfig), params and metrics returned by bcjax.train.train, log (the
    progress_fn records), out (the checkpoint directory) and ds (the dataset).
    """
    from bcjax.train.config import TrainConfig
    from bcjax.train.loop import train

    ds, _ = ik_dataset
    out = tmp_path_factory.mktemp("trained") / "run"
    cfg = TrainConfig(data="ik_dataset", out=str(out), epochs=TRAIN_EPOCHS, loss="mse", lr=1e-3, batch_size=0)
    log = []
    params, metrics = train(cfg, ds, robot, progress_fn=log.append)
    return {"cfg": cfg, "params": params, "metrics": metrics, "log": log, "out": out, "ds": ds}
