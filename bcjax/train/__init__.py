"""Training: the run's configuration, one compiled chunk of epochs, the loop, many seeds at once (sweep)."""

from bcjax.train.cli import PaperLog, main, parse_args
from bcjax.train.chunk import TrainState, evaluate, hyper, make_chunk, make_optimizer, split, steps_per_epoch
from bcjax.train.config import NET_KERNELS, Diverged, Interrupted, TrainConfig, TrainingError, config_dict
from bcjax.train.loop import data_warnings, train, train_many

__all__ = ["NET_KERNELS", "PaperLog", "main", "parse_args", "Diverged", "Interrupted", "TrainConfig", "TrainState", "TrainingError", "config_dict",
           "data_warnings", "evaluate", "hyper", "make_chunk", "make_optimizer", "split", "steps_per_epoch", "train",
           "train_many"]
