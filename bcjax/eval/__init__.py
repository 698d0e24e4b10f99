"""Evaluation: reference paths (traj), open- and closed-loop runs (evaluation), their plots, GIF and CLI.

Names load on first use (bcjax._util.lazy): importing the package starts no JAX.
"""

from bcjax._util.lazy import attach as _attach

#: Public name -> the module that defines it.
_LAZY = {
    "PATH_BUCKET": "bcjax.eval.buckets",
    "main": "bcjax.eval.cli",
    "summary": "bcjax.eval.cli",
    "DEFAULT_POINTS": "bcjax.eval.config",
    "EvalConfig": "bcjax.eval.config",
    "UnreachableError": "bcjax.eval.config",
    "parse_args": "bcjax.eval.config",
    "NonFiniteError": "bcjax.eval.evaluation",
    "build_trajectory": "bcjax.eval.evaluation",
    "compute_metrics": "bcjax.eval.evaluation",
    "evaluate": "bcjax.eval.evaluation",
    "ground_truth": "bcjax.eval.evaluation",
    "run": "bcjax.eval.evaluation",
    "write_outputs": "bcjax.eval.evaluation",
    "workspace_of": "bcjax.eval.evaluation",
    "tool_axis_of": "bcjax.eval.evaluation",
}
__getattr__, __dir__ = _attach(__name__, _LAZY)

__all__ = [
    "main",
    "summary",
    "DEFAULT_POINTS",
    "PATH_BUCKET",
    "EvalConfig",
    "NonFiniteError",
    "UnreachableError",
    "build_trajectory",
    "compute_metrics",
    "evaluate",
    "ground_truth",
    "parse_args",
    "run",
    "tool_axis_of",
    "workspace_of",
    "write_outputs",
]
