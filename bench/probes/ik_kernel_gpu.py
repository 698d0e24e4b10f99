"""GPU probe: ik_jit through the fused kernel (bcjax.ik_fused) against its XLA path in the same run, and the agreement.

    IK_VARIANTS=min python bench/probes/ik_kernel_gpu.py OUT.json   (bench/probes/ik_kernel_h100.json: one H100)

Times (median of 3, after a warm-up) the kernel's first phase alone, and ik_jit with default options on fk(random q)
targets through each path; success is our own check (|fk(q) - x| <= 0.1 mm); qdiff compares the two paths' q.
restarts0 is ik_jit with restarts=0 (the first phase and the bookkeeping around it).
"""
import importlib, json, os, sys, time
import jax, jax.numpy as jnp, numpy as np
import bcjax
from bcjax import ik_fused as F
from bcjax.robot import default_robot, sample_q, fk
from bcjax.workspace import DEFAULT
ikm = importlib.import_module("bcjax.ik")
r = default_robot(); o = ikm.IKOptions(); c = F.constants(r, r.q_rest)
out = {"device": jax.devices()[0].device_kind, "jax": jax.__version__, "mode": ikm._kernel_mode(o)}
def med(f, n=5):
    jax.block_until_ready(f()); ts = []
    for _ in range(n):
        t0 = time.perf_counter(); jax.block_until_ready(f()); ts.append(time.perf_counter() - t0)
    return float(np.median(ts))
def log(k, v):
    out[k] = v; print(k, v, flush=True)
kw = dict(consts=c, iters=o.iters, k_null=o.k_null, lam_min=o.lam_min, max_step=o.max_step)
try:
    n = 1_000_000
    x = fk(r, sample_q(r, jax.random.PRNGKey(0), (n,))); q0 = jnp.broadcast_to(r.q_rest, (n, 7))
    for block, warps in {'short': ((128, 4), (64, 2)), 'min': ((128, 4),)}.get(os.environ.get('IK_VARIANTS'), ((128, 4), (64, 2), (256, 4))):
            try:
                s = med(lambda: F.phase(x, q0, block=block, num_warps=warps, **kw))
                log(f"phase_1M_b{block}_w{warps}_s", s)
            except Exception as e:
                log(f"phase_1M_b{block}_w{warps}_err", repr(e)[:1500])
except Exception as e:
    log("phase_err", repr(e)[:2000])
def run_ik(x, mode):
    ikm._kernel_mode = (lambda o: mode if o.tool_axis is None else None)
    return ikm.ik_jit(r, x)
CASES = (("rand", 100_000), ("rand", 1_000_000), ("ws", 1_000_000), ("rand", 10_000_000))
if os.environ.get("IK_VARIANTS") == "min":
    CASES = (("rand", 1_000_000), ("rand", 100_000), ("rand", 10_000_000))
for name, n in CASES:
    x = fk(r, sample_q(r, jax.random.PRNGKey(1), (n,))) if name == "rand" else DEFAULT.sample(jax.random.PRNGKey(2), n)
    for mode in ("kernel", None):
        if mode is None and n > 1_000_000: continue
        try:
            s = med(lambda: run_ik(x, mode), n=3)
            res = run_ik(x, mode)
            err = np.linalg.norm(np.asarray(fk(r, res.q)) - np.asarray(x), axis=-1)
            log(f"ik_{name}_{n}_{mode}", dict(s=s, per_s=n / s, success=float((err <= 1e-4).mean()),
                conv=float(np.asarray(res.converged).mean()), err_max=float(err.max())))
            if mode == "kernel": qk = np.asarray(res.q); ck = np.asarray(res.converged)
            else:
                d = np.abs(qk - np.asarray(res.q)).max(-1)
                log(f"ik_{name}_{n}_qdiff", dict(max=float(d.max()), p999=float(np.quantile(d, 0.999)),
                    median=float(np.median(d)), frac_over_1e4=float((d > 1e-4).mean())))
        except Exception as e:
            log(f"ik_{name}_{n}_{mode}_err", repr(e)[:2000])
    x0 = x
    ikm._kernel_mode = (lambda o: "kernel" if o.tool_axis is None else None)
    log(f"ik_{name}_{n}_restarts0_s", med(lambda: ikm.ik_jit(r, x0, restarts=0), n=3))
json.dump(out, open(sys.argv[1], "w"), indent=1)
