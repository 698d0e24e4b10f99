"""Smoke test of an installed bcjax (run from outside the repository, in a fresh venv).

    python smoke_installed.py WORKDIR

Checks what a user's own project does after ``pip install bcjax``: the Panda
MJCF is found inside the installed package, fk matches the check value of
PANDA.md, ik solves, a small checkpoint is trained, saved, loaded, and its
jitted policy is called inside the user's own ``jax.jit`` function.
"""

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import bcjax  # first: the XLA CPU flag

work = Path(sys.argv[1])
here = Path(bcjax.__file__).resolve().parent
assert "site-packages" in str(here), f"bcjax imported from {here}, not from an installed wheel"
import importlib  # noqa: E402
import pkgutil  # noqa: E402

for mod in pkgutil.walk_packages(bcjax.__path__, "bcjax."):  # every module of the package is in the wheel
    if not mod.name.endswith("__main__") and mod.name != "bcjax.eval.render_worker":
        importlib.import_module(mod.name)
for sub in ("robot", "ik_solver", "model", "sim", "eval", "data", "train", "bench", "view", "_util"):
    assert (here / sub / "__init__.py").is_file(), f"the wheel lacks bcjax/{sub}/"
robot = bcjax.load_panda()
assert Path(bcjax.robot.PANDA_XML).resolve().is_relative_to(here), bcjax.robot.PANDA_XML

x_ready = bcjax.fk(robot, jnp.asarray(bcjax.Q_READY, jnp.float32))
np.testing.assert_allclose(np.asarray(x_ready), [0.30689, 0.0, 0.59028], atol=1e-5)

target = jnp.array([[0.4, 0.1, 0.5], [0.35, -0.1, 0.45]])
res = bcjax.ik(robot, target)
assert bool(res.converged.all()) and float(res.err.max()) < 1e-4, res.err

from bcjax.data.builder import DataConfig, build  # noqa: E402
from bcjax.train.config import TrainConfig
from bcjax.train.loop import train  # noqa: E402

ds, _ = build(DataConfig(n=128, continuity_pairs=8), robot, progress=False)
out = work / "run"
train(TrainConfig(out=str(out), epochs=50, log_every=50, hidden=(16, 16)), ds=ds, robot=robot)
pi = bcjax.load_policy(out)


@jax.jit
def user_code(params, x):
    """A user's own jitted function calling the pure policy and fk."""
    q = bcjax.policy(params, x)
    return bcjax.fk(robot, q), q


x_hand, q = user_code(pi.params, target)
assert q.shape == (2, 7) and x_hand.shape == (2, 3)
assert bool(((q >= robot.q_min) & (q <= robot.q_max)).all())
np.testing.assert_allclose(np.asarray(pi(target)), np.asarray(q), atol=1e-6)
print(
    f"smoke ok: bcjax from {here}; MJCF {bcjax.robot.PANDA_XML}; policy error "
    f"{float(jnp.linalg.norm(x_hand - target, axis=-1).max()) * 1e3:.1f} mm (tiny net, 50 epochs)"
)
