"""GPU probe: the paper's training (10k full-batch epochs, 9k samples) through bcjax.mlp_kernel's fused
Pallas kernel against the XLA path, at float32 ("highest") and TF32 ("high"), over tile sizes and warps;
and N seeds at once through the kernel (bcjax.sweep).

    python bench/probes/train_pallas_gpu.py OUT.json

train_pallas_h200.json: the first version (tiles 64 and 128 at float32; its TF32 rows ran out of time),
one H200. train_pallas_h100.json: PROBE_TILES runs of tiles 16 and 32 with 1, 2, 4 and 8 warps at both
precisions, three calls on one H100, each with its own XLA rows. jax 0.11.2. A "tf32x3" row (three TF32
products per product, bcjax.mlp_kernel.PRODUCTS) is compared with the XLA float32 row:
train_tf32x3_h100.json, PROBE_TILES="tf32x3:16x4;high:16x4", one H100, jax 0.11.2. A third number in a
variant (16x4x4) is the kernel's steps: tiles per program, their gradient shares summed on chip.
PROBE_PROFILE=1 adds each variant's device kernels (jax.profiler, bench/probes/_profile.py).
"""
import dataclasses
import json
import os
import sys
import time
import traceback

import jax
import jax.numpy as jnp
import numpy as np
import optax

from bcjax import mlp_kernel as mk

sys.path.insert(0, os.path.dirname(__file__))  # bench/probes/_profile.py
from bcjax.bench import train as bt
from bcjax.robot import default_robot, fk, sample_q

E = int(os.environ.get("PROBE_EPOCHS", 10000))  # smaller for a smoke test on a CPU
N = int(os.environ.get("PROBE_N", 9000))
NS = int(os.environ.get("PROBE_SEEDS", 256))
r = default_robot()
q = sample_q(r, jax.random.PRNGKey(0), (N,))
x = fk(r, q)
out = {"device": jax.devices()[0].device_kind, "jax": jax.__version__, "epochs": E, "samples": N}


def timed(run, state):
    ts, res = [], None
    for _ in range(3):
        st = jax.tree_util.tree_map(jnp.copy, state)
        t0 = time.perf_counter()
        res = run(st)
        jax.block_until_ready(res)
        ts.append(time.perf_counter() - t0)
    return sorted(ts)[1], res


def save():
    json.dump(out, open(sys.argv[1], "w"), indent=1)


ref = {}
for prec in ("highest", "high"):
    try:
        orig = bt._paper_train_config
        bt._paper_train_config = lambda chunk, p=prec: dataclasses.replace(orig(chunk), net_precision=p)
        run, state, comp = bt.compiled_chunk(r, x, q, E, 0)
        bt._paper_train_config = orig
        s, (st, (loss, _, _)) = timed(lambda st: run(st, jax.random.PRNGKey(1)), state)
        ref[prec] = st.params["net"]
        out[f"xla_{prec}"] = dict(s=s, compile_s=comp, final_loss=float(loss[-1]))
    except Exception:
        out[f"xla_{prec}"] = traceback.format_exc()[-600:]
    print(f"xla_{prec}", out[f"xla_{prec}"], flush=True)
    save()

cfg = bt._paper_train_config(E)
opt = optax.adam(1e-3, b1=0.9, b2=0.999, eps=1e-8)
state0 = bt._paper_state(r, cfg, opt, 0)


def fused_run(prec, tile, warps, steps=1):
    @jax.jit
    def run(st):
        xn, t, w = mk.prepare(st.params["norm"], x, q, block=tile * steps)
        dims = mk.net_dims(st.params["net"])

        def one(carry, _):
            net, o = carry
            loss, g = mk.loss_and_grad(net, xn, t, w, dims=dims, n=N, precision=prec, tile=tile, steps=steps,
                                       num_warps=warps)
            upd, o = opt.update(g, o, net)
            return (optax.apply_updates(net, upd), o), loss

        (net, o), loss = jax.lax.scan(one, (mk.pack(st.params["net"]), mk.pack_tree(st.opt_state)), None, length=E)
        return mk.unpack(net, st.params["net"]), loss
    return run


QUICK = os.environ.get("PROBE_QUICK") == "1"  # the fewest variants, for a short call
VARIANTS = {"high": ((16, 4),) + (() if QUICK else ((16, 8), (32, 4))), "highest": ((16, 4),) + (() if QUICK else ((32, 4), (64, 4)))}
if os.environ.get("PROBE_TILES"):  # "PREC:TILExWARPS[xSTEPS],...;PREC:...", e.g. "high:16x4;tf32x3:16x4x4": these only, then stop
    VARIANTS = {k: tuple(tuple(int(a) for a in t.split("x")) for t in v.split(","))
                for k, v in (b.split(":") for b in os.environ["PROBE_TILES"].split(";"))}
for prec, variants in VARIANTS.items():
    for tile, warps, *more in variants:
        steps = more[0] if more else 1
        name = f"pallas_{prec}_t{tile}_w{warps}" + (f"_s{steps}" if steps > 1 else "")
        try:
            run = fused_run(prec, tile, warps, steps)
            t0 = time.perf_counter()
            comp = run.lower(state0).compile()
            c = time.perf_counter() - t0
            s, (net, loss) = timed(comp, state0)
            d = max(float(jnp.max(jnp.abs(a - b))) for a, b in
                    zip(jax.tree_util.tree_leaves(net), jax.tree_util.tree_leaves(ref.get({"tf32x3": "highest"}.get(prec, prec), net))))
            out[name] = dict(s=s, compile_s=c, final_loss=float(loss[-1]), max_param_diff_vs_xla=d)
            if os.environ.get("PROBE_PROFILE") == "1":  # where an epoch's time goes: the kernel, the sums, Adam
                from _profile import device_kernels
                prof = device_kernels(lambda: comp(state0))
                out[name]["profile"] = {**prof, "us_per_epoch_busy": prof["device_busy_us"] / E,
                                        "launches_per_epoch": prof["kernel_launches"] / E}
        except Exception:
            out[name] = traceback.format_exc()[-600:]
        print(name, out[name], flush=True)
        save()

if os.environ.get("PROBE_TILES"):
    sys.exit(0)

# the library path (bcjax.train's chunk with net_kernel='pallas') and the seed sweep through it
try:
    from bcjax.train import hyper, make_chunk
    for prec in () if QUICK else ("highest", "high"):
        c = dataclasses.replace(cfg, net_kernel="pallas", net_precision=prec)
        fn = make_chunk(c, N)
        hp = hyper(c)
        comp = fn.lower(state0, jax.random.PRNGKey(1), x, q, r, hp).compile()
        s, (st, (loss, _, _)) = timed(lambda st: comp(st, jax.random.PRNGKey(1), x, q, r, hp), state0)
        out[f"make_chunk_pallas_{prec}"] = dict(s=s, final_loss=float(loss[-1]))
        print(f"make_chunk_pallas_{prec}", out[f"make_chunk_pallas_{prec}"], flush=True)
        save()
except Exception:
    out["make_chunk_pallas"] = traceback.format_exc()[-600:]
    print(out["make_chunk_pallas"], flush=True)

from bcjax.data import Dataset
from bcjax.sweep import train_seeds
ds = Dataset(np.asarray(x), np.asarray(q))
for kern, prec in (("pallas", "highest"), ("pallas", "high")):
    name = f"seeds{NS}_{kern}_{prec}"
    try:
        c = dataclasses.replace(bt._paper_train_config(max(E // 20, 1)), net_precision=prec, net_kernel=kern, epochs=2 * max(E // 20, 1),
                                val_frac=0.1, prepare=False)
        res = train_seeds(c, seeds=range(NS), ds=ds)
        out[name] = dict(model_epochs_per_s=res.model_epochs_per_s, train_s=res.train_s)
    except Exception:
        out[name] = traceback.format_exc()[-600:]
    print(name, out[name], flush=True)
    save()
save()
