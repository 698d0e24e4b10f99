"""The dataset and its expert: targets and joint labels (dataset), built by batched IK (builder), audited (audit).

Names load on first use (bcjax._util.lazy): importing the package starts no JAX.
"""

from bcjax._util.lazy import attach as _attach

#: Public name -> the module that defines it.
_LAZY = {
    "DataConfig": "bcjax.data.config",
    "build": "bcjax.data.builder",
    "continuity": "bcjax.data.builder",
    "label": "bcjax.data.builder",
    "InspectConfig": "bcjax.data.cli",
    "inspect_main": "bcjax.data.cli",
    "main": "bcjax.data.cli",
    "parse_args": "bcjax.data.cli",
    "Dataset": "bcjax.data.dataset",
    "DatasetWarning": "bcjax.data.dataset",
    "Q_KEY": "bcjax.data.dataset",
    "SUFFIXES": "bcjax.data.dataset",
    "X_KEY": "bcjax.data.dataset",
    "limit_warnings": "bcjax.data.dataset",
    "load_dataset": "bcjax.data.dataset",
    "save": "bcjax.data.dataset",
    "to_records": "bcjax.data.dataset",
}
__getattr__, __dir__ = _attach(__name__, _LAZY)

__all__ = [
    "InspectConfig",
    "inspect_main",
    "main",
    "parse_args",
    "Q_KEY",
    "SUFFIXES",
    "X_KEY",
    "DataConfig",
    "Dataset",
    "DatasetWarning",
    "build",
    "continuity",
    "label",
    "limit_warnings",
    "load_dataset",
    "save",
    "to_records",
]
