"""Evaluation: reference paths (traj), open- and closed-loop runs (evaluation), their plots, GIF and CLI."""

from bcjax.eval.buckets import PATH_BUCKET
from bcjax.eval.cli import main, summary
from bcjax.eval.config import DEFAULT_POINTS, EvalConfig, UnreachableError, parse_args
from bcjax.eval.evaluation import (NonFiniteError, build_trajectory, compute_metrics, evaluate, ground_truth, run,
                                   write_outputs)

__all__ = ["main", "summary", "DEFAULT_POINTS", "PATH_BUCKET", "EvalConfig", "NonFiniteError", "UnreachableError", "build_trajectory",
           "compute_metrics", "evaluate", "ground_truth", "parse_args", "run", "write_outputs"]
