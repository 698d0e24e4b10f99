"""bcjax's version number, and the check that mujoco and mujoco-mjx are one release.

The version has one home, pyproject.toml's ``[project] version``; ``__version__`` is read from
the installed distribution's metadata (an editable install of a checkout has it too).

mujoco-mjx is released in lock-step with mujoco (4.2.0 goes with 4.2.0), but its wheel only
declares ``mujoco>=<its release>.dev0``, so pip keeps a newer mujoco beside an older mjx (or an
older mujoco beside ``pip install -U mujoco-mjx``'s newer one). :func:`check_mujoco_pair` refuses
such a pair at ``import bcjax`` with one line naming both versions and the command that fixes it.
``BCJAX_ALLOW_MUJOCO_MISMATCH=1`` turns the error into a warning (for trying a pre-release).
"""

from __future__ import annotations

import os
import re
import warnings
from importlib import metadata

from bcjax._util.errors import BcjaxError

__all__ = ["MujocoVersionError", "__version__", "check_mujoco_pair", "installed_mujoco", "release"]

try:
    __version__: str = metadata.version("bcjax")
except metadata.PackageNotFoundError:  # a checkout on PYTHONPATH that was never pip-installed
    __version__ = "0+unknown"

ALLOW_ENV = "BCJAX_ALLOW_MUJOCO_MISMATCH"


class MujocoVersionError(BcjaxError, ImportError):
    """mujoco and mujoco-mjx are installed at different releases."""


def release(version: str) -> tuple[int, ...]:
    """The numeric release of a version string: '4.2.0' -> (4, 2, 0); '3.17.0.dev0', '3.17.0+abc' -> (3, 17, 0)."""
    m = re.match(r"\d+(?:\.\d+)*", version.strip())
    if m is None:
        raise ValueError(f"not a version number: {version!r}")
    parts = [int(p) for p in m.group(0).split(".")]
    while len(parts) > 1 and parts[-1] == 0:  # 4.2 == 4.2.0
        parts.pop()
    return tuple(parts)


def _installed(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def installed_mujoco() -> str | None:
    """The installed MuJoCo release, read from metadata without importing mujoco; None if none is.

    From 4.1 on, the ``mujoco`` module is the distribution mujoco-core (``mujoco`` is a meta
    package of mujoco-core and mujoco-studio, pinned to the same release); before, ``mujoco``.
    """
    return _installed("mujoco-core") or _installed("mujoco")


def check_mujoco_pair(mujoco_version: str | None = None, mjx_version: str | None = None) -> None:
    """Raise MujocoVersionError unless mujoco and mujoco-mjx are the same release.

    The versions default to the installed ones, both read from metadata (no import: neither
    mujoco nor JAX starts): :func:`installed_mujoco` and the mujoco-mjx distribution. Nothing is
    checked where either is missing (an import error names it later) or mjx is built into mujoco.
    """
    if mujoco_version is None:
        mujoco_version = installed_mujoco()
    if mjx_version is None:
        mjx_version = _installed("mujoco-mjx")
    if not mujoco_version or not mjx_version:
        return
    if release(mujoco_version) == release(mjx_version):
        return
    msg = (
        f"bcjax needs mujoco and mujoco-mjx of one release, but mujoco is {mujoco_version} and mujoco-mjx "
        f"is {mjx_version}: run  pip install 'mujoco=={mjx_version}' 'mujoco-mjx=={mjx_version}'  "
        f"(or set {ALLOW_ENV}=1 to go on anyway)"
    )
    if os.environ.get(ALLOW_ENV, "") not in ("", "0"):
        warnings.warn(msg, RuntimeWarning, stacklevel=2)
        return
    raise MujocoVersionError(msg)
