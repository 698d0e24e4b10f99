"""GPU probe: the paper's training chunk (10k full-batch epochs, 9k samples) at the network's matmul precision
"highest" (float32) and "high" (TF32), and 256 seeds at once (bcjax.sweep, 1000 epochs, the rate over the
second 500), under XLA flag variants (one subprocess each: default, and while-loop command buffers).

    python bench/probes/train_flags_gpu.py OUT.json      (train_flags_h200.json: one H200, jax 0.11.2)
"""
import json, os, subprocess, sys
VARIANTS = {
    "default": "",
    "cmdbuf_while": "--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,WHILE,CONDITIONAL",
}
CHILD = r'''
import sys, time, json, dataclasses, os
E = int(os.environ.get('TF_EPOCHS', 10000)); NS = int(os.environ.get('TF_SEEDS', 256))
import jax, jax.numpy as jnp, numpy as np
import bcjax
from bcjax.bench import train as bt
from bcjax.robot import default_robot, sample_q, fk
r = default_robot()
q = sample_q(r, jax.random.PRNGKey(0), (9000,)); x = fk(r, q)
res = {}
for prec in ("highest", "high"):
    orig = bt._paper_train_config
    bt._paper_train_config = lambda chunk, p=prec: dataclasses.replace(orig(chunk), net_precision=p)
    run, state, comp = bt.compiled_chunk(r, x, q, E, 0)
    bt._paper_train_config = orig
    ts = []
    for i in range(3):
        st = jax.tree_util.tree_map(jnp.copy, state)
        t0 = time.perf_counter(); out = run(st, jax.random.PRNGKey(1)); jax.block_until_ready(out); ts.append(time.perf_counter() - t0)
    res[prec] = dict(s=sorted(ts)[1], compile_s=comp)
    print("RESULT", json.dumps(res), flush=True)
if len(sys.argv) > 1 and sys.argv[1] == "seeds":
    from bcjax.sweep import train_seeds
    from bcjax.data import Dataset
    ds = Dataset(np.asarray(x), np.asarray(q))
    for prec in ("highest", "high"):
        for n in (NS,):
            cfg = dataclasses.replace(bt._paper_train_config(max(E // 20, 1)), net_precision=prec, epochs=2 * max(E // 20, 1), log_every=max(E // 20, 1), val_frac=0.1)
            try:
                r_ = train_seeds(cfg, seeds=range(n), ds=ds)
                res[f"seeds{n}_{prec}"] = dict(model_epochs_per_s=r_.model_epochs_per_s, train_s=r_.train_s)
            except Exception as e:
                res[f"seeds{n}_{prec}"] = repr(e)[:300]
            print("RESULT", json.dumps(res), flush=True)
print("RESULT", json.dumps(res))
'''
out = {}
for name, flags in VARIANTS.items():
    env = dict(os.environ, XLA_FLAGS=flags)
    try:
        p = subprocess.run([sys.executable, "-c", CHILD] + (["seeds"] if name == "default" else []), env=env, capture_output=True, text=True, timeout=100)
        stdout, tail = p.stdout, p.stderr[-800:]
    except subprocess.TimeoutExpired as e:
        stdout, tail = (e.stdout or b"").decode() if isinstance(e.stdout, bytes) else (e.stdout or ""), "timeout"
    line = [l for l in stdout.splitlines() if l.startswith("RESULT")]
    out[name] = json.loads(line[-1][7:]) if line else {"err": tail}
    print(name, out[name], flush=True)
json.dump(out, open(sys.argv[1], "w"), indent=1)
