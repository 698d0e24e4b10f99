"""Fine-tune a base policy with the diffusion-SDE regulariser and compare both in closed loop.

The fine-tune minimises the task-space imitation loss plus lambda times the SDE term, the error
of noisy (sigma) MJX rollouts of the policy's commands (bcjax.sde_loss), with the recipe of the
Makefile's train-sde target (refine steps inside the term, posture smoothing). Base and fine-tune
then track a square in the noisy simulation (bcjax.eval, closed loop at sigma), both with the same
refine steps. Without --base a base policy is trained first; without --data the targets are
labelled by IK here (bcjax.data.build). On CPU the first SDE training chunk compiles for minutes:

    python examples/sde_finetune.py --base runs/default --data data/default.npz --epochs 100
    python examples/sde_finetune.py --n 2000 --base-epochs 2000 --epochs 100   # everything here
"""

import argparse
import json
import os
import tempfile

import bcjax  # first: sets the XLA CPU flags before JAX starts
from bcjax.data import DataConfig, build
from bcjax.eval import EvalConfig, run
from bcjax.train import TrainConfig, train


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--base", default="", help="base checkpoint; trained here if empty")
    p.add_argument("--data", default="", help="training data (JSON or NPZ); IK-labelled here if empty")
    p.add_argument("--out", default=os.path.join(tempfile.gettempdir(), "bcjax-examples", "sde"))
    p.add_argument("--n", type=int, default=2000, help="targets labelled here (without --data)")
    p.add_argument("--base-epochs", type=int, default=2000)
    p.add_argument("--epochs", type=int, default=100, help="fine-tuning epochs")
    p.add_argument("--lam", type=float, default=3000.0, help="weight lambda of the SDE term")
    p.add_argument("--sigma", type=float, default=0.5, help="noise of the rollouts [rad/s/sqrt(s)]")
    p.add_argument("--horizon", type=int, default=50, help="rollout steps of the SDE term")
    p.add_argument("--sde-batch", type=int, default=256, help="targets per SDE-term evaluation")
    p.add_argument("--sde-samples", type=int, default=4, help="noise samples per target")
    p.add_argument("--refine", type=int, default=2, help="Gauss-Newton steps after the network (train and eval)")
    p.add_argument("--points", type=int, default=50, help="points per side of the evaluated square")
    p.add_argument("--json", action="store_true", help="end with one JSON line of the results")
    a = p.parse_args(argv)
    robot = bcjax.load_panda()
    if a.data:
        ds = bcjax.load_dataset(a.data)
    else:
        ds, _ = build(DataConfig(n=a.n, chunk=a.n, continuity_pairs=min(a.n, 1000)), robot, progress=False)
    base = a.base or os.path.join(a.out, "base")
    if not a.base:
        train(TrainConfig(data=a.data or "built", out=base, epochs=a.base_epochs), ds, robot)
    tuned = os.path.join(a.out, "finetune")
    sde = bcjax.SDEConfig(sigma=a.sigma, horizon=a.horizon, samples=a.sde_samples)
    recipe = dict(sde_batch=a.sde_batch, refine=a.refine, sde_smooth=3e-4, loss="position", lr=1e-3)  # train-sde's
    run_opts = dict(init_from=base, epochs=a.epochs, log_every=a.epochs, lam=a.lam, sde=sde, batch_size=0)
    cfg = TrainConfig(data=a.data or "built", out=tuned, lr_schedule="constant", **run_opts, **recipe)
    _, m = train(cfg, ds, robot)
    print(
        f"fine-tuned {a.epochs} epochs (lambda {a.lam:g}, sigma {a.sigma:g}, refine {a.refine}): "
        f"held-out open-loop median {m['val_task_err_median_mm']:.2f} mm -> {tuned}"
    )
    errors = {}
    for name, ckpt in (("base", base), ("finetune", tuned)):
        opts = dict(closed_loop=True, sigma=a.sigma, refine=a.refine, plots=False, overwrite=True)
        ev = EvalConfig(traj="square", points=a.points, checkpoint=ckpt, out=os.path.join(a.out, "eval", name), **opts)
        metrics, _, _ = run(ev, robot)
        errors[name] = {k: metrics[k] for k in ("task_err_mean_mm", "sim_err_mean_mm", "sim_err_max_mm")}
        print(
            f"{name:>8}: closed loop (sigma {a.sigma:g}) mean {metrics['sim_err_mean_mm']:.3f} mm, "
            f"max {metrics['sim_err_max_mm']:.3f} mm; open loop mean {metrics['task_err_mean_mm']:.3f} mm"
        )
    change = errors["finetune"]["sim_err_mean_mm"] / errors["base"]["sim_err_mean_mm"] - 1
    print(f"closed-loop mean error, fine-tune against base: {100 * change:+.1f}%")
    if a.json:
        print(json.dumps(errors))


if __name__ == "__main__":
    main()
