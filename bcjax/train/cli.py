"""``python -m bcjax.train``: the command line over bcjax.train.loop, with the paper's log lines.

Only the options (bcjax.train.config) are imported before the arguments are parsed, so ``--help`` and a
usage error answer without starting JAX.
"""

from __future__ import annotations

import json
import logging
import signal
import sys
from pathlib import Path

from bcjax._util import cli
from bcjax._util.errors import BcjaxError
from bcjax.train.config import Interrupted, TrainConfig, TrainingError

logger = logging.getLogger("bcjax.train")


class PaperLog:
    """Progress callback: the paper's ``Epoch N, Loss: L`` lines, and on a terminal a bar with an ETA.

    Off a terminal (a log file, a pipe) there is no bar: the log gets the Epoch lines alone, one per
    100 epochs (with --verbose also one debug line per chunk with the validation figures).
    """

    def __init__(self, cfg: TrainConfig, stream=None, bar: bool | None = None):
        self.cfg, self.stream = cfg, stream if stream is not None else sys.stdout
        self.want_bar = cli.progress_bar_wanted(sys.stderr) if bar is None else bar
        self.bar = None  # made at the first report, after anything training says before it starts

    def __call__(self, info: dict) -> None:
        post = {"loss": f"{info['loss']:.3g}", "val_median_mm": f"{info['val_task_err_median_mm']:.2f}"}
        if self.cfg.lam > 0:
            post["sde"] = f"{info['sde']:.3g}"
        if self.want_bar:
            if self.bar is None:
                from tqdm import tqdm

                self.bar = tqdm(
                    total=self.cfg.epochs,
                    initial=info["epoch0"],
                    desc="train",
                    unit="ep",
                    file=sys.stderr,
                    dynamic_ncols=True,
                )
            self.bar.n = info["epoch"]
            self.bar.set_postfix(post)
            self.bar.refresh()
        else:
            logger.debug(
                "epoch %d/%d: %s, %.1f s",
                info["epoch"],
                self.cfg.epochs,
                ", ".join(f"{k} {v}" for k, v in post.items()),
                info["elapsed_s"],
            )
        # The paper's loop prints the loss of every 100th epoch (before that epoch's update) in full precision.
        for i, loss in enumerate(info["losses"]):
            e = info["epoch0"] + i
            if e % 100 == 0:
                self._write(f"Epoch {e}, Loss: {float(loss)!r}")

    def _write(self, line: str) -> None:
        if self.bar is not None:
            self.bar.write(line, file=self.stream)  # above the bar
        else:
            print(line, file=self.stream, flush=True)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def parse_args(argv=None) -> TrainConfig:
    """TrainConfig from command-line arguments: one flag per field, help from its documentation."""
    return cli.parse(TrainConfig, argv, prog="python -m bcjax.train")


def _report_seeds(outs: list[Path]) -> None:
    """The lines of a ``--seeds`` run, from the meta.json each checkpoint holds."""
    sweep = {}
    for out in outs:
        meta = json.loads((Path(out) / "meta.json").read_text())
        seed = json.loads((Path(out) / "config.json").read_text())["seed"]
        print(f"seed {seed}: val task err median {meta['metrics']['val_task_err_median_mm']:.3f} mm -> {out}")
        sweep = meta.get("sweep", {})
    rate = sweep.get("model_epochs_per_s")
    rate = f"{rate:.0f}" if rate else "n/a"
    print(
        f"Total training time: {sweep.get('train_s', float('nan')):.2f} seconds ({len(outs)} models, "
        f"{rate} model-epochs/s)"
    )


def main(argv=None) -> None:
    from bcjax._util.lock import exit_on_signal, output_lock

    cfg = parse_args(argv)
    with exit_on_signal():  # SIGTERM/SIGHUP before or after the loop: the lock file and temporaries cleaned up
        try:
            with output_lock(cfg.out, "checkpoint"):  # before JAX starts: a second writer is refused at once
                _main(cfg)
        except BcjaxError as e:  # another process writes --out
            sys.exit(f"error: {e}")
        except KeyboardInterrupt as e:  # a second signal in the loop, or one before it started
            name = getattr(e, "signum", None)
            name = signal.Signals(name).name if name else "SIGINT"
            print(
                f"bcjax.train: stopped by {name} before a checkpoint of this run's progress was written; "
                f"{cfg.out} holds its last periodic checkpoint, if any",
                file=sys.stderr,
            )
            sys.exit(128 + (getattr(e, "signum", None) or signal.SIGINT))


def _main(cfg: TrainConfig) -> None:
    # JAX starts here, after the arguments are known.
    from bcjax.train.loop import train, train_many

    if cfg.seeds > 1:
        try:
            outs = train_many(cfg)
        except (BcjaxError, FileNotFoundError, ValueError) as e:
            sys.exit(f"error: {e}")
        _report_seeds(outs)
        print("Model training complete and saved.")
        return
    log = PaperLog(cfg)
    try:
        _, metrics = train(cfg, progress_fn=log)
    except Interrupted as e:
        log.close()
        print(f"bcjax.train: {e}", file=sys.stderr)
        sys.exit(128 + getattr(e, "signum", signal.SIGINT))
    except (BcjaxError, FileNotFoundError, ValueError, TrainingError) as e:
        log.close()
        sys.exit(f"error: {e}")
    log.close()
    print(f"Total training time: {metrics['train_s']:.2f} seconds")
    print(json.dumps({k: round(v, 6) if isinstance(v, float) else v for k, v in metrics.items()}))
    print("Model training complete and saved.")
