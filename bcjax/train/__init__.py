"""Training: the run's configuration, one compiled chunk of epochs, the loop, many seeds at once (sweep).

Names load on first use (bcjax._util.lazy): importing the package starts no JAX.
"""

from bcjax._util.lazy import attach as _attach

#: Public name -> the module that defines it.
_LAZY = {
    "TrainState": "bcjax.train.chunk",
    "evaluate": "bcjax.train.chunk",
    "hyper": "bcjax.train.chunk",
    "make_chunk": "bcjax.train.chunk",
    "make_optimizer": "bcjax.train.chunk",
    "split": "bcjax.train.chunk",
    "steps_per_epoch": "bcjax.train.chunk",
    "PaperLog": "bcjax.train.cli",
    "main": "bcjax.train.cli",
    "parse_args": "bcjax.train.cli",
    "Diverged": "bcjax.train.config",
    "Interrupted": "bcjax.train.config",
    "NET_KERNELS": "bcjax.train.config",
    "TrainConfig": "bcjax.train.config",
    "TrainingError": "bcjax.train.config",
    "config_dict": "bcjax.train.config",
    "data_warnings": "bcjax.train.loop",
    "train": "bcjax.train.loop",
    "train_many": "bcjax.train.loop",
}
__getattr__, __dir__ = _attach(__name__, _LAZY)

__all__ = [
    "NET_KERNELS",
    "PaperLog",
    "main",
    "parse_args",
    "Diverged",
    "Interrupted",
    "TrainConfig",
    "TrainState",
    "TrainingError",
    "config_dict",
    "data_warnings",
    "evaluate",
    "hyper",
    "make_chunk",
    "make_optimizer",
    "split",
    "steps_per_epoch",
    "train",
    "train_many",
]
