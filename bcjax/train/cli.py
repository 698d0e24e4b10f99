"""``python -m bcjax.train``: the command line over bcjax.train.loop, with the paper's log lines.
"""

from __future__ import annotations

import json
import sys

from tqdm import tqdm

from bcjax._util import cli
from bcjax.train.config import Interrupted, TrainConfig, TrainingError
from bcjax.train.loop import train, train_many


class PaperLog:
    """Progress callback: the paper's ``Epoch N, Loss: L`` lines, a bar and an ETA."""

    def __init__(self, cfg: TrainConfig, stream=None):
        self.cfg, self.stream = cfg, stream if stream is not None else sys.stdout
        self.bar = None  # made at the first report, after anything training says before it starts

    def __call__(self, info: dict) -> None:
        if self.bar is None:
            self.bar = tqdm(total=self.cfg.epochs, initial=info["epoch0"], desc="train", unit="ep", file=sys.stderr,
                            dynamic_ncols=True)
        self.bar.n = info["epoch"]
        post = dict(loss=f"{info['loss']:.3g}", val_median_mm=f"{info['val_task_err_median_mm']:.2f}")
        if self.cfg.lam > 0:
            post["sde"] = f"{info['sde']:.3g}"
        self.bar.set_postfix(post)
        self.bar.refresh()
        # The paper's loop prints the loss of every 100th epoch (before that epoch's update) in full precision.
        for i, loss in enumerate(info["losses"]):
            e = info["epoch0"] + i
            if e % 100 == 0:
                tqdm.write(f"Epoch {e}, Loss: {float(loss)!r}", file=self.stream)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def parse_args(argv=None) -> TrainConfig:
    """TrainConfig from command-line arguments: one flag per field, help from its documentation."""
    return cli.parse(TrainConfig, argv, prog="python -m bcjax.train")


def main(argv=None) -> None:
    cfg = parse_args(argv)
    if cfg.seeds > 1:
        try:
            train_many(cfg)
        except (FileNotFoundError, ValueError) as e:
            sys.exit(f"error: {e}")
        print("Model training complete and saved.")
        return
    log = PaperLog(cfg)
    try:
        _, metrics = train(cfg, progress_fn=log)
    except Interrupted as e:
        log.close()
        print(f"bcjax.train: {e}", file=sys.stderr)
        sys.exit(130)
    except (FileNotFoundError, ValueError, TrainingError) as e:
        log.close()
        sys.exit(f"error: {e}")
    log.close()
    print(f"Total training time: {metrics['train_s']:.2f} seconds")
    print(json.dumps({k: round(v, 6) if isinstance(v, float) else v for k, v in metrics.items()}))
    print("Model training complete and saved.")
