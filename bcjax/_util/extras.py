"""Optional parts of bcjax and the extras that install them: a missing one is named in one line.

The core (``pip install bcjax``) is fk, ik, refine, policy, load_policy, rollout and sde_loss. The
plots, the browser view, the GIF and the peer benchmarks need packages that only the extras bring.
"""

from __future__ import annotations

import importlib
from types import ModuleType

from bcjax._util.errors import BcjaxError

#: The extra that brings each optional module (the top-level import name).
EXTRA_OF = {
    "matplotlib": "plot",
    "PIL": "plot",
    "viser": "view",
    "torch": "test",
    "pytorch_kinematics": "test",
    "selenium": "test",
}


class MissingExtraError(BcjaxError, ImportError):
    """An optional part of bcjax was asked for, but the extra that installs it is not installed."""


def require(module: str, what: str) -> ModuleType:
    """Import ``module`` (e.g. "matplotlib.pyplot") or raise MissingExtraError naming the extra for ``what``.

    Args:
        module: The dotted module to import; its top-level package decides the extra (EXTRA_OF).
        what: What needs it, for the message (e.g. "the evaluation's plots").
    """
    try:
        return importlib.import_module(module)
    except ImportError as e:
        top = module.split(".")[0]
        if e.name is not None and e.name.split(".")[0] != top:
            raise  # the package is there, something inside it is broken: its own error says more
        extra = EXTRA_OF.get(top, "all")
        raise MissingExtraError(f"{what} needs {top}, which is not installed: pip install 'bcjax[{extra}]'") from None
