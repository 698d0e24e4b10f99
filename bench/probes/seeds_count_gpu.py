"""GPU probe: model-epochs/s of N paper loops at once (bcjax.sweep.train_seeds, the fused kernel), for N from
1 to 64, with bcjax.mlp_kernel.steps_for's tiles a program against fixed ones (does its rule, the grid no
smaller than one model's, hold between its end points?).

    PROBE_COUNTS=1,2,4,8,64 PROBE_STEPS=rule,1,8 PROBE_PRECISION=tf32x3 python bench/probes/seeds_count_gpu.py OUT.json

Per count and schedule (``rule`` is steps_for, a number fixes the tiles a program): model-epochs/s of
train_seeds's chunks after the first (PROBE_EPOCHS, default 3,000, in chunks of PROBE_CHUNK, 1,000; 9k samples).

seeds_count_h100.json: one H100, jax 0.11.2, at 645babf (PROBE_COUNTS=2,4 PROBE_STEPS=rule,1,8).
"""
import dataclasses
import json
import os
import sys

import jax
import numpy as np

import bcjax.train
from bcjax import mlp_kernel as mk
from bcjax.bench import train as bt
from bcjax.data import Dataset
from bcjax.robot import default_robot, fk, sample_q
from bcjax.sweep import train_seeds

out_path = sys.argv[1]
counts = [int(c) for c in os.environ.get("PROBE_COUNTS", "1,2,4,8,64").split(",")]
schedules = os.environ.get("PROBE_STEPS", "rule,1,8").split(",")
prec = os.environ.get("PROBE_PRECISION", "tf32x3")
epochs = int(os.environ.get("PROBE_EPOCHS", 3000))
chunk = int(os.environ.get("PROBE_CHUNK", 1000))
robot = default_robot()
q = sample_q(robot, jax.random.PRNGKey(0), (10000,))
ds = Dataset(np.asarray(fk(robot, q)), np.asarray(q))
STEPS_FOR = mk.steps_for
res = {"device": jax.devices()[0].device_kind, "jax": jax.__version__, "precision": prec, "epochs": epochs,
       "rows": {}}
cfg = dataclasses.replace(bt._paper_train_config(chunk), net_kernel="pallas", net_precision=prec, epochs=epochs,
                          val_frac=0.1, prepare=False)
for n in counts:
    for sched in schedules:
        mk.steps_for = STEPS_FOR if sched == "rule" else (lambda precision, models=1, k=int(sched): k)
        bcjax.train._make_chunk.cache_clear()
        r = train_seeds(cfg, seeds=range(n), ds=ds)
        name = f"n{n}_{sched}"
        res["rows"][name] = {"models": n, "steps": STEPS_FOR(prec, n) if sched == "rule" else int(sched),
                             "model_epochs_per_s": r.model_epochs_per_s}
        print(name, res["rows"][name], flush=True)
        json.dump(res, open(out_path, "w"), indent=1)
