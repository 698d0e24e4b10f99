"""CPU FK: bcjax.fk (new) vs old einsum chain (main) vs pytorch-kinematics, batch 100k, one run."""
# Before/after: OLD_ROBOT names the robot.py before the fused chain, e.g. `git show 85181e5:bcjax/robot.py > OLD` where OLD sits one folder below a checkout root (it finds ../assets/panda).
# Run: PYTHONPATH=$PWD XLA_FLAGS=--xla_cpu_use_fusion_emitters=false python bench/probes/fk_cpu.py [batch]
import os, sys, time, importlib.util, json
import numpy as np, jax, jax.numpy as jnp
import bcjax
from bcjax.robot import default_robot, sample_q
B = int(sys.argv[1]) if len(sys.argv) > 1 else 100_000
robot = default_robot()
q = jax.block_until_ready(sample_q(robot, jax.random.PRNGKey(0), (B,)))
def med(f, n=15):
    f(); ts = []
    for _ in range(n):
        t = time.perf_counter(); f(); ts.append(time.perf_counter() - t)
    return float(np.median(ts))
res = {}
new = jax.jit(bcjax.fk)
hlo = new.lower(robot, q).compile().as_text()
res["new_fusions"] = hlo.count(" fusion(") + hlo.count("fusion.")
res["new_dots"] = hlo.count(" dot(")
res["fk_per_s"] = B / med(lambda: new(robot, q).block_until_ready())
spec = importlib.util.spec_from_file_location("oldrobot", os.environ.get("OLD_ROBOT", "/work/main/.perf/old_robot.py"))
old = importlib.util.module_from_spec(spec); sys.modules["oldrobot"] = old; spec.loader.exec_module(old)
oldfk = jax.jit(old.fk)
res["old_fk_per_s"] = B / med(lambda: oldfk(robot, q).block_until_ready())
res["max_diff_old_new_m"] = float(jnp.max(jnp.abs(oldfk(robot, q) - new(robot, q))))
jf = jax.jit(bcjax.fk_jac)
res["fk_jac_per_s"] = B / med(lambda: jax.block_until_ready(jf(robot, q)))
ojf = jax.jit(old.fk_jac)
res["old_fk_jac_per_s"] = B / med(lambda: jax.block_until_ready(ojf(robot, q)))
import torch
from bcjax.bench.peers import pk_chain
chain = pk_chain(torch.float32)
qt = torch.from_numpy(np.array(q, np.float32))
for t in (1, 2):
    torch.set_num_threads(t)
    def pkf():
        with torch.no_grad():
            return chain.forward_kinematics(qt).get_matrix()[:, :3, 3]
    res[f"pk_per_s_t{t}"] = B / med(pkf, 7)
pk = max(res["pk_per_s_t1"], res["pk_per_s_t2"])
res["speedup_vs_pk"] = res["fk_per_s"] / pk
res["old_speedup_vs_pk"] = res["old_fk_per_s"] / pk
print(json.dumps(res, indent=1))
