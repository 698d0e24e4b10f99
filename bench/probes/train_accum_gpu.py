"""GPU probe: where bcjax.mlp_kernel sums a program's tiles (``accumulate``: loop carries in registers, or the
program's output block), over precisions, tiles per program and warps; one model and 64 models at once.

    PROBE_TILES="tf32x3:16x4x1xr,tf32x3:16x4x4xo,..." python bench/probes/train_accum_gpu.py OUT.json

A variant is PRECISION:TILExWARPSxSTEPSxACC (ACC r = registers, o = output). Per variant:
- ``grad_rel_err``: its loss and gradient against jax.grad of the XLA network at float32, at the paper's
  initialisation (max |difference| over the largest |gradient| entry);
- ``repeat_equal``: a second call gives the same bits (an output block read back before its own store
  lands would not);
- ``s``: the paper's 10k full-batch epochs (9k samples, optax Adam), median of 3;
- ``seeds_model_epochs_per_s``: 64 models vmapped, 1,000 epochs, the second call timed.

train_accum_h100.json: two calls on one H100, jax 0.11.2 (``calls``). Its ``*_split`` rows are of a variant
since removed: tf32x3 with the weights split into their TF32 parts once per call, outside the kernel, and
loaded as two arrays. It was slower everywhere (one model at 1 tile 0.46 s against 0.39 s; 64 models
27.5k against 32.6k model-epochs/s): the second load costs more than the split it saves. Its third call's
``*_t`` rows (645babf) are of another removed variant: tf32x3 as Triton's own tf32x3 dot
(jax.lax.DotAlgorithmPreset.TF32_TF32_F32_X3), slower too (one model 0.45 s against 0.39 s; 64 models at
8 tiles 34.8k against 36.3k).
"""
import json
import os
import sys
import time
import traceback

import jax
import jax.numpy as jnp
import numpy as np
import optax

from bcjax import loss as bc_loss
from bcjax import mlp_kernel as mk
from bcjax.bench import train as bt
from bcjax.robot import default_robot, fk, sample_q

E = int(os.environ.get("PROBE_EPOCHS", 10000))
ES = int(os.environ.get("PROBE_SEED_EPOCHS", 1000))
N = int(os.environ.get("PROBE_N", 9000))
NS = int(os.environ.get("PROBE_SEEDS", 64))
r = default_robot()
q = sample_q(r, jax.random.PRNGKey(0), (N,))
x = fk(r, q)
out = {"device": jax.devices()[0].device_kind, "jax": jax.__version__, "epochs": E, "seed_epochs": ES, "samples": N,
       "seeds": NS}
cfg = bt._paper_train_config(E)
opt = optax.adam(1e-3, b1=0.9, b2=0.999, eps=1e-8)
states = [bt._paper_state(r, cfg, opt, s) for s in range(NS)]
norm, net0 = states[0].params["norm"], states[0].params["net"]
dims = mk.net_dims(net0)
loss_ref, g_ref = jax.jit(jax.value_and_grad(
    lambda net: bc_loss.imitation_loss("mse", r, {**states[0].params, "net": net}, x, q, task_weight=0.0)))(net0)


def save():
    json.dump(out, open(sys.argv[1], "w"), indent=1)


def variant(prec, tile, warps, steps, acc):
    xn, t, w = mk.prepare(norm, x, q, block=tile * steps)
    lg = jax.jit(lambda net: mk.loss_and_grad(net, xn, t, w, dims=dims, n=N, precision=prec, tile=tile, steps=steps,
                                              accumulate=acc, num_warps=warps))

    def epochs(length):
        def run(net, o):
            def one(carry, _):
                net, o = carry
                loss, g = lg(net)
                upd, o = opt.update(g, o, net)
                return (optax.apply_updates(net, upd), o), loss
            return jax.lax.scan(one, (net, o), None, length=length)
        return run

    res = {}
    p0 = mk.pack(net0)
    loss, g = lg(p0)
    g2 = lg(p0)[1]
    res["repeat_equal"] = bool(jnp.all(g == g2))
    scale = max(float(jnp.max(jnp.abs(leaf))) for leaf in jax.tree_util.tree_leaves(g_ref))
    got = mk.unpack(g, net0)
    res["grad_rel_err"] = max(float(jnp.max(jnp.abs(a - b))) for a, b in
                              zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(g_ref))) / scale
    res["loss_rel_err"] = abs(float(loss) - float(loss_ref)) / float(loss_ref)
    one = jax.jit(epochs(E))
    o0 = mk.pack_tree(states[0].opt_state)
    t0 = time.perf_counter()
    comp = one.lower(p0, o0).compile()
    res["compile_s"] = time.perf_counter() - t0
    ts = []
    for _ in range(3):
        t0 = time.perf_counter()
        (_, _), losses = comp(p0, o0)
        jax.block_until_ready(losses)
        ts.append(time.perf_counter() - t0)
    res["s"], res["final_loss"] = sorted(ts)[1], float(losses[-1])
    many = jax.jit(jax.vmap(epochs(ES)))
    pn = jnp.stack([mk.pack(s.params["net"]) for s in states])
    on = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *[mk.pack_tree(s.opt_state) for s in states])
    (pn1, on1), _ = many(pn, on)
    jax.block_until_ready(pn1)
    t0 = time.perf_counter()
    (pn2, _), losses = many(pn1, on1)
    jax.block_until_ready(losses)
    res["seeds_model_epochs_per_s"] = NS * ES / (time.perf_counter() - t0)
    return res


for v in os.environ.get("PROBE_TILES", "tf32x3:16x4x1xr,tf32x3:16x4x2xo").split(","):
    prec, rest = v.split(":")
    tile, warps, steps, acc = rest.split("x")
    name = f"{prec}_t{tile}_w{warps}_s{steps}_{acc}"
    try:
        out[name] = variant(prec, int(tile), int(warps), int(steps), {"r": "registers", "o": "output"}[acc])
    except Exception:
        out[name] = traceback.format_exc()[-800:]
    print(name, out[name], flush=True)
    save()
