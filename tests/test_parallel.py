"""Data parallelism: sharded dataset generation and training equal one device."""

import json
import os
import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent(
    """
    import json
    import bcjax, jax, numpy as np
    from bcjax._util import parallel
    from bcjax.data import DataConfig, build
    from bcjax.train import TrainConfig, train
    assert len(jax.devices()) == 4, jax.devices()
    one, four = parallel.batch_mesh(jax.devices()[:1]), parallel.batch_mesh()
    cfg = DataConfig(n=202, chunk=101, continuity_pairs=8)
    (d1, _), (d4, _) = build(cfg, progress=False, mesh=one), build(cfg, progress=False, mesh=four)
    tcfg = TrainConfig(epochs=100, hidden=(32, 32), log_every=50)
    ds = d1._replace(x=d1.x[:182], q=d1.q[:182])  # 164 train samples: divisible by 4
    p1, m1 = train(tcfg, ds=ds, save=False, mesh=one)
    p4, m4 = train(tcfg, ds=ds, save=False, mesh=four)
    leaves = zip(jax.tree_util.tree_leaves(p1), jax.tree_util.tree_leaves(p4))
    print(json.dumps({
        "ik_q_maxdiff": float(np.abs(d1.q - d4.q).max()),
        "same_n": bool(len(d1.x) == len(d4.x)),
        "param_maxdiff": max(float(np.abs(np.asarray(a) - np.asarray(b)).max()) for a, b in leaves),
        "val_mse": [m1["val_joint_mse"], m4["val_joint_mse"]],
        "sharded": str(four.devices.shape),
    }))
    """
)


def test_four_device_mesh_equals_one_device():
    """On a fake 4-device CPU mesh, IK labels and trained parameters equal the 1-device results."""
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4").strip()
    out = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["same_n"]
    assert r["ik_q_maxdiff"] <= 1e-5  # rad: same elementwise solve, reductions may reorder
    assert r["param_maxdiff"] <= 1e-4  # all-reduced gradients sum in another order
    assert abs(r["val_mse"][0] - r["val_mse"][1]) <= 1e-3 * max(r["val_mse"])
