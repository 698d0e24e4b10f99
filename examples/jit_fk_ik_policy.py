"""fk, ik and the policy inside your own jitted code, with jax.grad through policy and fk.

The task-space loss L(params) = mean ||fk(policy(params, x)) - x||^2 is differentiated with
respect to the network weights and a few plain gradient steps lower it; bcjax.ik labels the
same targets for comparison. Weights come from a trained checkpoint or are fresh:

    python examples/jit_fk_ik_policy.py                      # fresh weights
    python examples/jit_fk_ik_policy.py --checkpoint runs/default --n 256 --steps 50
"""

import bcjax  # noqa: I001  (first: sets the XLA CPU flags before JAX starts)

import argparse
import json

import jax
import jax.numpy as jnp
from bcjax.model import init_params


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", default="", help="trained checkpoint directory; fresh weights if empty")
    p.add_argument("--n", type=int, default=64, help="targets in the batch")
    p.add_argument("--steps", type=int, default=20, help="gradient steps on the task-space loss")
    p.add_argument("--lr", type=float, default=1e-2, help="step size of the gradient steps")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="end with one JSON line of the results")
    a = p.parse_args(argv)

    robot = bcjax.load_panda()
    k_params, k_x = jax.random.split(jax.random.PRNGKey(a.seed))
    if a.checkpoint:
        params = bcjax.load_policy(a.checkpoint).params
    else:
        params = init_params(k_params, q_min=robot.q_min, q_max=robot.q_max)
    lo, hi = jnp.array([0.3, -0.2, 0.4]), jnp.array([0.5, 0.2, 0.6])  # targets [m]
    x = jax.random.uniform(k_x, (a.n, 3), minval=lo, maxval=hi)

    def task_loss(params, x):  # [m^2]: policy -> forward kinematics -> distance to the target
        return jnp.mean(jnp.sum((bcjax.fk(robot, bcjax.policy(params, x)) - x) ** 2, -1))

    loss_and_grad = jax.jit(jax.value_and_grad(task_loss))

    @jax.jit
    def sgd_step(params, x):  # plain gradient descent on the network only
        g = jax.grad(task_loss)(params, x)["net"]
        return {**params, "net": jax.tree.map(lambda w, d: w - a.lr * d, params["net"], g)}

    loss0, grads = loss_and_grad(params, x)
    gnorm = float(jnp.sqrt(sum(jnp.sum(g**2) for g in jax.tree.leaves(grads["net"]))))
    print(f"task loss {float(loss0):.4e} m^2, |dL/dweights| = {gnorm:.4e}")
    for _ in range(a.steps):
        params = sgd_step(params, x)
    loss1 = float(task_loss(params, x))
    print(f"after {a.steps} gradient steps: task loss {loss1:.4e} m^2")

    sol = jax.jit(lambda x: bcjax.ik(robot, x))(x)  # the IK labels of the same targets
    ik_err = jnp.linalg.norm(jax.jit(bcjax.fk)(robot, sol.q) - x, axis=-1)
    print(f"bcjax.ik: {int(sol.converged.sum())}/{a.n} converged, max error {float(ik_err.max()) * 1e3:.4f} mm")
    if a.json:
        print(
            json.dumps(
                {
                    "loss0": float(loss0),
                    "loss1": loss1,
                    "grad_norm": gnorm,
                    "ik_err_max_mm": float(ik_err.max()) * 1e3,
                    "ik_converged": int(sol.converged.sum()),
                }
            )
        )


if __name__ == "__main__":
    main()
