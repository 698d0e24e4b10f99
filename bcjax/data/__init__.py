"""The dataset and its expert: targets and joint labels (dataset), built by batched IK (builder), audited (audit)."""

from bcjax.data.builder import DataConfig, build, continuity, label
from bcjax.data.cli import InspectConfig, inspect_main, main, parse_args
from bcjax.data.dataset import (Q_KEY, SUFFIXES, X_KEY, Dataset, DatasetWarning, limit_warnings, load_dataset, save,
                                to_records)

__all__ = ["InspectConfig", "inspect_main", "main", "parse_args", "Q_KEY", "SUFFIXES", "X_KEY", "DataConfig", "Dataset", "DatasetWarning", "build", "continuity", "label",
           "limit_warnings", "load_dataset", "save", "to_records"]
