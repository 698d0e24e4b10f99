"""Probe: where a rollout's GPU time goes, kernel by kernel (jax.profiler, no extra tools).

    python bench/probes/rollout_profile_gpu.py BATCH VARIANTS OUT.json

For each variant (``unfused``: bcjax.rollout with MJX's step as written; ``fused``: the same with the
control period through bcjax.fuse.scalarise under jax.checkpoint, as BCJAX_FUSE=1 gives) it times the forward rollout and the gradient of the mean
squared hand error (horizon 50, sigma 0.5, held commands, as bench rollout and rollout_fused_gpu.py),
then traces one call of each with jax.profiler and sums the device's kernel events by name. It records
the kernels per step, the device's busy time against the wall time, the top kernels with their share,
and the compiled program's op counts (fusions, library calls). Not yet run on a GPU (this project's CPU
has no device events; its op counts: unfused 262 fusions forward, 1.95k gradient; fused 65 and 507).
The fused figures on one H100 are bench rollout's: bench/probes/rollout_fused_h100.md.
"""
import json
import os
import re
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import bcjax.sim as bs
from bcjax.bench.rollout import START_OFFSET, ready_commands
from bcjax.robot import default_robot, fk
from bcjax.sim import rollout

sys.path.insert(0, os.path.dirname(__file__))  # bench/probes/_profile.py
from _profile import device_kernels  # noqa: E402

r = default_robot()
B = int(sys.argv[1]) if len(sys.argv) > 1 else 1024
VARIANTS = (sys.argv[2] if len(sys.argv) > 2 else "unfused,fused").split(",")
OUT = sys.argv[3] if len(sys.argv) > 3 else None
T, SIGMA, REPS, TOP = 50, 0.5, 3, 25


def programs(variant: str):
    bs.fused_step = lambda: variant == "fused"

    def fwd(q, q0, k):
        return rollout(r, q, k, sigma=SIGMA, horizon=T, q0=q0).qpos

    def loss(q, q0, k, x_ref):
        return jnp.mean(jnp.sum((fk(r, fwd(q, q0, k)) - x_ref[:, None]) ** 2, -1))


    return jax.jit(fwd), jax.jit(jax.grad(loss))


def hlo_counts(compiled) -> dict:
    text = compiled.as_text()
    return {"fusions": len(re.findall(r" fusion\(", text)),
            "custom_calls": len(re.findall(r"custom-call\(", text)),
            "custom_call_targets": sorted(set(re.findall(r'custom_call_target="([^"]+)"', text))),
            "whiles": len(re.findall(r" while\(", text)),
            "hlo_lines": text.count("\n")}


def kernels(call) -> dict:
    res = device_kernels(call, TOP)
    res["launches_per_step"] = res["kernel_launches"] / T
    return res


def timed(call) -> float:
    jax.block_until_ready(call())
    ts = []
    for _ in range(REPS):
        t0 = time.perf_counter()
        jax.block_until_ready(call())
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


q = ready_commands(r, jax.random.PRNGKey(0), B)
q0 = jnp.clip(q + jnp.asarray(START_OFFSET, jnp.float32), r.q_min, r.q_max)
x_ref = fk(r, q)
key = jax.random.PRNGKey(1)
first = {}
res = {"batch": B, "horizon": T, "sigma": SIGMA, "device": str(jax.devices()[0]), "jax": jax.__version__}
for v in VARIANTS:
    fwd, grad = programs(v)
    row = {}
    for name, prog, args in (("forward", fwd, (q, q0, key)), ("gradient", grad, (q, q0, key, x_ref))):
        t0 = time.perf_counter()
        comp = prog.lower(*args).compile()
        row[f"{name}_compile_s"] = time.perf_counter() - t0
        row[f"{name}_hlo"] = hlo_counts(comp)
        s = timed(lambda: comp(*args))
        row[f"{name}_steps_per_s"] = B * T / s
        row[f"{name}_s"] = s
        row[f"{name}_profile"] = kernels(lambda: comp(*args))
        val = np.asarray(comp(*args))
        first.setdefault(name, val)
        row[f"{name}_max_rel_diff_vs_{VARIANTS[0]}"] = float(np.abs(val - first[name]).max() / np.abs(first[name]).max())
        print(v, name, f"{B * T / s / 1e6:.2f}M steps/s", f"{s * 1e3:.1f} ms", row[f"{name}_hlo"]["fusions"], "fusions,",
              f"{row[f'{name}_profile']['launches_per_step']:.0f} launches/step,",
              f"busy {row[f'{name}_profile']['device_busy_us'] / 1e3:.1f} ms", flush=True)
        for k in row[f"{name}_profile"]["top"][:12]:
            print(f"   {k['share']:.3f} {k['us']:>10.1f} us x{k['count']:<5} {k['name'][:90]}", flush=True)
    res[v] = row
    if OUT:
        with open(OUT, "w") as f:
            json.dump(res, f, indent=1)
