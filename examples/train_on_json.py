"""Train the policy on your own JSON demonstrations and report its held-out error.

The file is the paper's schema, a list of entries
{"desired_end_effector_position": [x, y, z], "joint_angles": [7 floats]} in m and rad.
--make-demo N first writes such a file of N targets labelled by bcjax.ik:

    python examples/train_on_json.py --make-demo 2000 --data demos.json --out runs/examples/json
    python examples/train_on_json.py --data my_demos.json --epochs 2000
"""

import bcjax  # noqa: I001  (first: sets the XLA CPU flags before JAX starts)

import argparse
import json
import os
import tempfile

import jax
import jax.numpy as jnp
from bcjax.train import TrainConfig, train

TMP = os.path.join(tempfile.gettempdir(), "bcjax-examples")


def make_demo(path, n, seed=0):
    """n targets in a box in front of the Panda, labelled by IK; the converged ones are written."""
    robot = bcjax.load_panda()
    lo, hi = jnp.array([0.3, -0.2, 0.4]), jnp.array([0.5, 0.2, 0.6])  # [m]
    x = jax.random.uniform(jax.random.PRNGKey(seed), (n, 3), minval=lo, maxval=hi)
    sol = jax.jit(lambda x: bcjax.ik(robot, x))(x)
    keys = ("desired_end_effector_position", "joint_angles")
    demos = [dict(zip(keys, (xi.tolist(), qi.tolist()))) for xi, qi, ok in zip(x, sol.q, sol.converged) if ok]
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w") as f:
        json.dump(demos, f)
    print(f"wrote {len(demos)} demonstrations (of {n} targets) to {path}")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default=os.path.join(TMP, "demos.json"), help="JSON demonstrations")
    p.add_argument("--make-demo", type=int, default=0, metavar="N", help="first write N IK-labelled demos to --data")
    p.add_argument("--out", default=os.path.join(TMP, "json_run"), help="checkpoint directory to write")
    p.add_argument("--epochs", type=int, default=2000)
    p.add_argument("--batch-size", type=int, default=256, help="0: full batch")
    p.add_argument("--reports", type=int, default=4, help="held-out error reports during training")
    p.add_argument("--json", action="store_true", help="end with one JSON line of the results")
    a = p.parse_args(argv)
    if a.make_demo:
        make_demo(a.data, a.make_demo)
    elif not os.path.isfile(a.data):
        p.error(f"{a.data} not found: pass --data FILE, or --make-demo N to write one there")
    ds = bcjax.load_dataset(a.data)  # float32 x (N, 3) [m], q (N, 7) [rad]
    print(f"{a.data}: {len(ds.x)} demonstrations")
    log_every = max(1, a.epochs // a.reports)
    cfg = TrainConfig(data=a.data, out=a.out, epochs=a.epochs, batch_size=a.batch_size, log_every=log_every)
    curve = []

    def report(info):  # after every compiled chunk of log_every epochs
        curve.append(info["val_task_err_median_mm"])
        print(f"epoch {info['epoch']}: loss {info['loss']:.3e}, held-out median {curve[-1]:.2f} mm")

    _, m = train(cfg, ds, progress_fn=report)
    med, mean = m["val_task_err_median_mm"], m["val_task_err_mean_mm"]
    print(f"held-out task-space error: median {med:.2f} mm, mean {mean:.2f} mm ({m['n_val']} held out; {a.out})")
    x = jnp.asarray(ds.x[:1])
    q = bcjax.load_policy(a.out)(x)  # the saved policy, as a user loads it
    print(f"pi({x[0].tolist()}) = {[round(v, 3) for v in q[0].tolist()]} rad")
    if a.json:
        res = dict(n=len(ds.x), curve_mm=curve, val_median_mm=m["val_task_err_median_mm"], checkpoint=a.out)
        print(json.dumps({**res, "val_mean_mm": m["val_task_err_mean_mm"]}))


if __name__ == "__main__":
    main()
