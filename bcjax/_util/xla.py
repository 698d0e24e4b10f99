"""Fast XLA defaults for MJX code on CPU, applied before JAX starts its backend.

With jax 0.10.2, XLA's CPU fusion emitters make MJX kinematics and dynamics
many times slower and compile for minutes (DESIGN.md; compare
``BCJAX_KEEP_XLA_FLAGS=1 python -m bcjax.bench fk``). ``import bcjax`` therefore adds ``--xla_cpu_use_fusion_emitters=false``
to ``XLA_FLAGS`` unless

* the user's ``XLA_FLAGS`` already mentions ``xla_cpu_use_fusion_emitters``
  (their value wins), or
* ``BCJAX_KEEP_XLA_FLAGS=1`` is set (opt out: XLA_FLAGS is left untouched).

The flag only affects the CPU backend. jaxlib 0.11 removed it (XLA then
refuses to start on an unknown flag), so it is only added for jaxlib < 0.11.
"""

import importlib.metadata
import os
import re
import sys
import warnings

FLAG = "--xla_cpu_use_fusion_emitters=false"


def apply_fast_cpu_flags() -> bool:
    """Append FLAG to XLA_FLAGS where the user has not decided; True if added."""
    if os.environ.get("BCJAX_KEEP_XLA_FLAGS", "") not in ("", "0"):
        return False
    current = os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_use_fusion_emitters" in current or not _jaxlib_knows_flag():
        return False
    if _backend_started():
        warnings.warn(
            "bcjax: JAX's backend was initialised before `import bcjax`, so "
            f"XLA_FLAGS={FLAG} could not take effect; MJX code may run much "
            "slower on CPU. Import bcjax first or set XLA_FLAGS yourself.",
            stacklevel=3,
        )
        return False
    os.environ["XLA_FLAGS"] = (current + " " + FLAG).strip()
    return True


#: The jaxlib releases whose XLA knows FLAG: it appeared in 0.5.3 and is gone from 0.11 (an unknown flag
#: makes XLA's CPU client abort at start, so it is added only in between).
FLAG_RELEASES = ((0, 5, 3), (0, 11, 0))


def _jaxlib_knows_flag() -> bool:
    try:
        m = re.match(r"(\d+)\.(\d+)(?:\.(\d+))?", importlib.metadata.version("jaxlib"))
    except importlib.metadata.PackageNotFoundError:
        return False
    if m is None:
        return False
    release = tuple(int(g or 0) for g in m.groups())
    return FLAG_RELEASES[0] <= release < FLAG_RELEASES[1]


def _backend_started() -> bool:
    xb = sys.modules.get("jax._src.xla_bridge")
    return bool(xb is not None and getattr(xb, "_backends", None))
