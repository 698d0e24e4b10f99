"""GPU probe: does TF32 (the network's matmuls at "high") change the held-out accuracy of the paper's recipe?

N seeds of the paper's loop (10k full-batch Adam epochs, lr 1e-3, MSE on joints, on the expert dataset DATA
(`make data`'s data/default.npz, 10k samples), 10% held out), trained at once by bcjax.sweep, once at "highest" (float32) and once at "high" (TF32). Per precision:
model-epochs/s and the held-out task error across seeds; and the per-seed difference (same seeds, same data).

    python bench/probes/seeds_precision_gpu.py N DATA OUT.json

PROBE_VARIANTS="KERNEL:PRECISION,..." picks the trainings (default "xla:highest,xla:high"; e.g. "pallas:tf32x3:4",
bcjax.mlp_kernel's float32-grade products with 4 tiles a program; "pallas:tf32x3:4:output", the tiles summed
in the output block, bcjax.mlp_kernel.ACCUMULATE; "pallas:tf32x3:-:output", "-" keeps the table's tiles); the
paired differences are against the first.

seeds_precision_h200.json: N 64, DATA from `make data` (on the project's CPU), one H200, jax 0.11.2.
seeds_packed_h100.json and seeds_many_h100.json: the same on one H100, the kernel's variants against XLA at
float32; seeds_many_h100.json (645babf) with tf32x3's many-models schedule (8 tiles a program, sums in the
output block) and a since removed variant, ``pallas_tf32x3_triton`` (Triton's own tf32x3 dot, slower).
"""
import dataclasses
import functools
import json
import os
import sys

import jax
import numpy as np

import bcjax.train
from bcjax import mlp_kernel as mk
from bcjax.bench import train as bt
from bcjax.data import load_dataset
from bcjax.robot import default_robot
from bcjax.sweep import train_seeds

n, data_path, out_path = int(sys.argv[1]), sys.argv[2], sys.argv[3]
epochs = int(os.environ.get("PROBE_EPOCHS", 10000))  # smaller for a smoke test
robot = default_robot()
ds = load_dataset(data_path, warn=False)
res = {"device": jax.devices()[0].device_kind, "jax": jax.__version__, "seeds": n, "epochs": epochs, "data": data_path, "samples": len(ds.x),
       "val_frac": 0.1}
per = {}
# "KERNEL:PRECISION,...": the variants, the first the reference of the paired differences
LOSS_AND_GRAD, STEPS_FOR = mk.loss_and_grad, mk.steps_for
VARIANTS = [tuple(v.split(":")) for v in os.environ.get("PROBE_VARIANTS", "xla:highest,xla:high").split(",")]
for kern, prec, *steps in VARIANTS:
    name = prec if kern == "xla" else f"{kern}_{prec}" + "".join(
        f"_{'s' * (i == 0)}{a}" for i, a in enumerate(steps) if a != "-")
    if kern == "pallas":  # the kernel's tiles per program and accumulation (bcjax.mlp_kernel's tables by default)
        mk.steps_for = (lambda precision, models=1, k=int(steps[0]): k) if steps and steps[0] != "-" else STEPS_FOR
        acc = {"accumulate": steps[1]} if len(steps) > 1 and steps[1] != "-" else {}
        mk.loss_and_grad = functools.partial(LOSS_AND_GRAD, **acc)
        bcjax.train._make_chunk.cache_clear()  # the chunk is cached per configuration, not per steps
    cfg = dataclasses.replace(bt._paper_train_config(epochs // 10), net_precision=prec, net_kernel=kern, epochs=epochs,
                              val_frac=0.1, prepare=False)
    r = train_seeds(cfg, seeds=range(n), ds=ds)
    med = np.array([m["val_task_err_median_mm"] for m in r.metrics])
    mean = np.array([m["val_task_err_mean_mm"] for m in r.metrics])
    mse = np.array([m["val_joint_mse"] for m in r.metrics])
    per[name] = (med, mean)
    res[name] = dict(model_epochs_per_s=r.model_epochs_per_s, train_s=r.train_s, first_chunk_s=r.first_chunk_s,
                     task_median_mm=dict(mean=float(med.mean()), p10=float(np.percentile(med, 10)),
                                         p50=float(np.median(med)), p90=float(np.percentile(med, 90))),
                     task_mean_mm=dict(mean=float(mean.mean()), p50=float(np.median(mean))),
                     joint_mse=dict(mean=float(mse.mean()), p50=float(np.median(mse))))
    print(name, json.dumps(res[name]), flush=True)
    json.dump(res, open(out_path, "w"), indent=1)
names = list(per)
for name in names[1:]:
    d = per[name][0] - per[names[0]][0]
    res[f"paired_median_mm_{name}_minus_{names[0]}"] = dict(mean=float(d.mean()), std=float(d.std(ddof=1)),
                                                           sem=float(d.std(ddof=1) / np.sqrt(n)),
                                                           frac_better=float((d < 0).mean()))
    print(name, json.dumps(res[f"paired_median_mm_{name}_minus_{names[0]}"]), flush=True)
json.dump(res, open(out_path, "w"), indent=1)
