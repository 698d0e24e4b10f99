"""Batched noisy rollouts: jax.vmap over seeds, and the spread of the final hand positions.

One command (the policy's for a target, or bcjax.ik's without --checkpoint) is held for --horizon
simulation steps (2 ms each) of the MJX Panda under SDE noise sigma on the joint velocities; a
jax.vmap over --seeds PRNG keys runs the rollouts at once, and fk of their final postures gives
the spread of where the hand ends up, for each sigma:

    python examples/batched_rollouts.py --seeds 256 --sigmas 0,0.25,0.5,1
    python examples/batched_rollouts.py --checkpoint runs/default --target 0.4,0.1,0.5
"""

import bcjax  # noqa: I001  (first: sets the XLA CPU flags before JAX starts)

import argparse
import json

import jax
import jax.numpy as jnp


def floats(s):
    return [float(v) for v in s.split(",")]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", default="", help="trained checkpoint; bcjax.ik's command if empty")
    p.add_argument("--target", type=floats, default=[0.4, 0.0, 0.5], help="hand target X,Y,Z [m]")
    p.add_argument("--seeds", type=int, default=128, help="rollouts (PRNG keys) per sigma")
    p.add_argument("--sigmas", type=floats, default=[0.0, 0.25, 0.5, 1.0], help="noise levels [rad/s/sqrt(s)]")
    p.add_argument("--horizon", type=int, default=250, help="simulation steps per rollout")
    p.add_argument("--json", action="store_true", help="end with one JSON line of the results")
    a = p.parse_args(argv)
    robot = bcjax.load_panda()
    x = jnp.asarray(a.target, jnp.float32)
    q = bcjax.load_policy(a.checkpoint)(x) if a.checkpoint else bcjax.ik(robot, x).q
    print(
        f"command for target {a.target}: {[round(v, 3) for v in q.tolist()]} rad "
        f"(fk error {float(jnp.linalg.norm(bcjax.fk(robot, q) - x)) * 1e3:.2f} mm)"
    )

    @jax.jit
    def final_hands(keys, sigma):  # (S, 2) keys -> (S, 3) final hand positions [m]
        def one(k):  # one seed's final posture (7,) [rad]
            return bcjax.rollout(robot, q, k, sigma=sigma, horizon=a.horizon).qpos[-1]

        return bcjax.fk(robot, jax.vmap(one)(keys))

    keys = jax.random.split(jax.random.PRNGKey(0), a.seeds)
    rows = []
    print(f"{'sigma':>6} {'std x,y,z [mm]':>24} {'rms spread [mm]':>16} {'mean |x - target| [mm]':>23}")
    for sigma in a.sigmas:
        xs = final_hands(keys, jnp.float32(sigma))  # sigma is traced: one compile serves every value
        std = jnp.std(xs, 0) * 1e3
        spread = float(jnp.sqrt(jnp.mean(jnp.sum((xs - xs.mean(0)) ** 2, -1)))) * 1e3
        miss = float(jnp.mean(jnp.linalg.norm(xs - x, axis=-1))) * 1e3
        rows.append({"sigma": sigma, "std_mm": std.tolist(), "spread_mm": spread, "miss_mm": miss})
        print(f"{sigma:6.3g} {', '.join(f'{v:6.2f}' for v in std.tolist()):>24} {spread:16.3f} {miss:23.3f}")
    if a.json:
        print(json.dumps(rows))


if __name__ == "__main__":
    main()
