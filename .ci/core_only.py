"""Core-only check of an installed bcjax wheel (make smoke, before the extras are installed).

    python core_only.py

``pip install bcjax`` without extras installs jax, jaxlib, mujoco, mujoco-mjx, flax, optax,
numpy, scipy, tqdm and jaxtyping. ``import bcjax`` and the core API (fk, ik, the policy, the
rollouts, checkpoints) must work with those alone, and must not import an optional dependency even
where one happens to be installed (bcjax's own Pillow import is in bcjax.eval.render_worker, a
subprocess of its own).
"""

import sys
from pathlib import Path

import bcjax

# Pillow is not among them: trimesh (a dependency of mujoco-mjx) imports it where it is installed.
OPTIONAL = ("matplotlib", "viser", "torch", "pytorch_kinematics", "selenium")

here = Path(bcjax.__file__).resolve().parent
assert "site-packages" in str(here), f"bcjax imported from {here}, not from an installed wheel"

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

robot = bcjax.load_panda()
x = bcjax.fk(robot, jnp.asarray(bcjax.Q_READY, jnp.float32))
np.testing.assert_allclose(np.asarray(x), [0.30689, 0.0, 0.59028], atol=1e-5)
res = bcjax.ik(robot, jnp.array([[0.4, 0.1, 0.5]]))
assert bool(res.converged.all()), res.err
from bcjax.model import init_params  # noqa: E402

for name in (
    "policy",
    "load_policy",
    "Policy",
    "rollout",
    "simulate",
    "sde_loss",
    "SDEConfig",
    "Dataset",
    "load_dataset",
    "fk_mjx",
    "ik_jit",
    "refine",
):
    getattr(bcjax, name)
params = init_params(jax.random.PRNGKey(0), hidden=(8,), q_min=robot.q_min, q_max=robot.q_max)
q = bcjax.policy(params, jnp.array([[0.4, 0.1, 0.5]]))
assert q.shape == (1, 7), q.shape
roll = bcjax.rollout(robot, q[0], jax.random.PRNGKey(1), horizon=5)
assert roll.qpos.shape == (5, 7), roll.qpos.shape

loaded = sorted({m.split(".")[0] for m in sys.modules} & set(OPTIONAL))
assert not loaded, f"import bcjax and its core API imported optional packages: {loaded}"
print(f"core ok: bcjax {bcjax.__version__} from {here} without {', '.join(OPTIONAL)}")
