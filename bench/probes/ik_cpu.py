"""CPU IK: bcjax.ik_jit default options on fk(random q) targets; prints per_s and success within 0.1 mm."""
import sys, time, json
import numpy as np, jax
import bcjax
from bcjax.robot import default_robot, sample_q, fk
B = int(sys.argv[1]) if len(sys.argv) > 1 else 10_000
robot = default_robot()
x = jax.block_until_ready(fk(robot, sample_q(robot, jax.random.PRNGKey(0), (B,))))
r = bcjax.ik_jit(robot, x); jax.block_until_ready(r.q)
ts = []
for _ in range(5):
    t = time.perf_counter(); r = bcjax.ik_jit(robot, x); jax.block_until_ready(r.q); ts.append(time.perf_counter() - t)
err = np.linalg.norm(np.asarray(fk(robot, r.q)) - np.asarray(x), axis=-1)
print(json.dumps({"src": bcjax.__file__, "batch": B, "ik_per_s": B / float(np.median(ts)), "success_0.1mm": float((err <= 1e-4).mean())}))
