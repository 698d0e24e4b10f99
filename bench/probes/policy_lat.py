"""Batch-1 policy latency on CPU, numpy in -> numpy out: bcjax Policy (numpy route, and the jitted route) vs PyTorch."""
import time, json
from pathlib import Path
import numpy as np, jax, jax.numpy as jnp, torch
from bcjax.checkpoint import Policy
from bcjax.model import init_params
from bcjax.robot import default_robot
from bcjax.bench.peers import torch_policy
robot = default_robot()
pi = Policy(params=init_params(jax.random.PRNGKey(0), q_min=robot.q_min, q_max=robot.q_max), config={}, meta={}, path=Path("x"))
x = np.array([0.4, 0.0, 0.5], np.float32)
def lat(f, n=5000):
    for _ in range(200): f()
    ts = np.empty(n)
    for i in range(n):
        t = time.perf_counter(); f(); ts[i] = time.perf_counter() - t
    return float(np.median(ts) * 1e6)
net = torch_policy(pi.params)
res = {}
for rep in range(2):
    res[f"bcjax_numpy_us_{rep}"] = lat(lambda: pi(x))
    res[f"bcjax_jit_numpy_us_{rep}"] = lat(lambda: np.asarray(pi._fn(pi.params, x)))
    for t in (1, 2):
        torch.set_num_threads(t)
        with torch.no_grad():
            res[f"torch_numpy_us_t{t}_{rep}"] = lat(lambda: net(torch.from_numpy(x)).numpy())
torch_best = min(v for k, v in res.items() if k.startswith("torch"))
res["ratio_bcjax_over_torch"] = min(res["bcjax_numpy_us_0"], res["bcjax_numpy_us_1"]) / torch_best
with torch.no_grad():
    res["max_diff_vs_torch_rad"] = float(np.abs(pi(x) - net(torch.from_numpy(x)).numpy()).max())
print(json.dumps(res, indent=1))
