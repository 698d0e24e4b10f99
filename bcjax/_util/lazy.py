"""Lazy package namespaces (PEP 562): a package re-exports its public names without importing them.

A command line's ``--help`` imports its package (``python -m bcjax.train`` runs ``bcjax/train/__init__.py``
first); with the names loaded on first use it answers without starting JAX.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from collections.abc import Callable


def attach(package: str, names: dict[str, str]) -> tuple[Callable[[str], object], Callable[[], list[str]]]:
    """``__getattr__`` and ``__dir__`` for ``package``: ``names`` maps a public name to the module defining it.

    A name not in ``names`` that is a submodule of the package is imported as that submodule (as an eager
    ``__init__`` that imported it would have made it an attribute).
    """

    def __getattr__(name: str):
        mod = names.get(name)
        if mod is None:
            if not name.startswith("_") and importlib.util.find_spec(f"{package}.{name}") is not None:
                return importlib.import_module(f"{package}.{name}")
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(mod), name)
        setattr(sys.modules[package], name, value)  # once: later lookups skip this function
        return value

    def __dir__() -> list[str]:
        return sorted(set(vars(sys.modules[package])) | set(names))

    return __getattr__, __dir__
