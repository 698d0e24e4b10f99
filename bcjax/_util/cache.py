"""JAX's persistent compilation cache: on by default for the command lines, one call for library users.

MJX programs (a closed-loop rollout, a batch of IK, a training chunk) take seconds to compile on
every run of a command; JAX can keep the compiled programs on disk and read them back in the next
process instead. Tracing and lowering still run each time (the cache key is the lowered program),
so a cached run saves the XLA compilation, not the whole start-up.

Where the cache lives (:func:`default_dir`): ``$BCJAX_CACHE_DIR/jax``, else
``$XDG_CACHE_HOME/bcjax/jax``, else ``~/.cache/bcjax/jax``. ``BCJAX_CACHE_DIR`` is bcjax's cache
folder; the compiled programs go into its ``jax/`` subfolder.

The command lines (every ``python -m bcjax.*`` that parses through :mod:`bcjax._util.cli`) turn the
cache on after parsing their arguments (:func:`cli_cache`), unless

* ``--no-compile-cache`` is given, or
* ``BCJAX_COMPILE_CACHE=0`` (also ``false``, ``no``, ``off``) is set;

``--compile-cache-dir DIR`` puts it elsewhere for one run. A cache the user set up through JAX's own
environment variables (``JAX_COMPILATION_CACHE_DIR`` and the two thresholds) wins over bcjax's
default: bcjax only fills in what is unset (the test suite relies on this: its processes and the
command lines it starts share one temporary cache).

``import bcjax`` from user code never turns the cache on (a library does not write into a user's
home unasked): :func:`enable_compilation_cache` is the one call that does, exported as
``bcjax.enable_compilation_cache``.

A folder that cannot be created or written is one warning and a run without the cache: the cache
never makes a run fail.

Why the command lines set JAX's environment variables rather than ``jax.config``: parsing then stays
free of JAX (``--help``, a usage error and the commands that never compile start no JAX), the user's
own variables win by the same rule that JAX applies (the environment is read once, when JAX is
imported), and any process a command starts inherits the same cache. Where JAX is already imported
(a command's ``main()`` called from Python), the values also go to ``jax.config``, which is what
JAX reads from then on.
"""

from __future__ import annotations

import logging
import os
import sys
import tempfile
from pathlib import Path

logger = logging.getLogger(__name__)

#: bcjax's cache folder (the compiled programs go into its ``jax/`` subfolder).
ENV_DIR = "BCJAX_CACHE_DIR"
#: ``0`` (or false, no, off) turns the command lines' cache off.
ENV_SWITCH = "BCJAX_COMPILE_CACHE"
#: Values of ENV_SWITCH that turn the cache off.
OFF = ("0", "false", "no", "off")

#: Programs that compile faster than this are not written [s]. bcjax's MJX programs (rollouts, IK,
#: training chunks) take seconds to compile and are always kept; this leaves out only the eager
#: one-operation programs (a dtype conversion, a broadcast), which compile in milliseconds.
MIN_COMPILE_TIME_S = 0.1

#: JAX's option -> the environment variable JAX reads it from when it is imported.
JAX_ENV = {
    "jax_compilation_cache_dir": "JAX_COMPILATION_CACHE_DIR",
    "jax_persistent_cache_min_compile_time_secs": "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS",
    "jax_persistent_cache_min_entry_size_bytes": "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES",
    "jax_enable_compilation_cache": "JAX_ENABLE_COMPILATION_CACHE",
}


def default_dir() -> Path:
    """The folder of bcjax's compilation cache: ``$BCJAX_CACHE_DIR/jax``, else
    ``$XDG_CACHE_HOME/bcjax/jax``, else ``~/.cache/bcjax/jax`` (an empty variable counts as unset)."""
    if os.environ.get(ENV_DIR):
        root = Path(os.environ[ENV_DIR]).expanduser()
    elif os.environ.get("XDG_CACHE_HOME"):
        root = Path(os.environ["XDG_CACHE_HOME"]).expanduser() / "bcjax"
    else:
        root = Path.home() / ".cache" / "bcjax"
    return root / "jax"


def _unusable(path: Path) -> str | None:
    """Why ``path`` cannot hold the cache (created where missing, readable by its owner only: JAX runs what
    it reads from there), or None when it can."""
    try:
        path.mkdir(mode=0o700, parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".bcjax-write-check-"):
            pass
    except OSError as e:
        return e.strerror or str(e)
    return None


def _apply(values: dict[str, object], *, force: bool) -> None:
    """Set JAX's options through their environment variables (a variable already set is the user's and
    is kept unless ``force``) and, where JAX is already imported, through ``jax.config`` as well."""
    chosen = {}
    for name, value in values.items():
        var = JAX_ENV[name]
        if force or not os.environ.get(var):
            os.environ[var] = str(value).lower() if isinstance(value, bool) else str(value)
            chosen[name] = value
    if "jax" in sys.modules and chosen:  # its config read the environment at import: tell it directly
        import jax

        for name, value in chosen.items():
            jax.config.update(name, value)


def _thresholds() -> dict[str, object]:
    return {
        "jax_persistent_cache_min_compile_time_secs": MIN_COMPILE_TIME_S,
        "jax_persistent_cache_min_entry_size_bytes": 0,
    }


def enable_compilation_cache(path: str | os.PathLike | None = None) -> Path | None:
    """Keep JAX's compiled programs on disk, so that the next process reads them instead of compiling.

    The one call a library user makes (``import bcjax`` alone leaves JAX's cache as it is); call it
    before the first compilation. The command lines turn the cache on themselves.

    Sets JAX's ``jax_compilation_cache_dir`` and, unless their environment variables are set, the
    thresholds that decide what is written: programs that compile in under a tenth of a second (eager
    one-operation programs) are skipped, and there is no size minimum. Tracing still runs in every
    process; what the cache saves is XLA's compilation.

    Args:
        path: The cache folder (created where missing). None: ``$JAX_COMPILATION_CACHE_DIR`` where it is
            set, else bcjax's folder: ``$BCJAX_CACHE_DIR/jax``, else ``$XDG_CACHE_HOME/bcjax/jax``, else
            ``~/.cache/bcjax/jax``.

    Returns:
        The cache folder, or None where it cannot be created or written (one warning is logged and
        JAX runs without the cache).
    """
    import jax

    target = Path(path).expanduser() if path is not None else _configured_dir() or default_dir()
    problem = _unusable(target)
    if problem is not None:
        logger.warning("compilation cache off: cannot write to %s (%s)", target, problem)
        return None
    jax.config.update("jax_compilation_cache_dir", str(target))
    for name, value in _thresholds().items():
        if not os.environ.get(JAX_ENV[name]):
            jax.config.update(name, value)
    return target


def _configured_dir() -> Path | None:
    """A cache folder the user chose for JAX itself: ``JAX_COMPILATION_CACHE_DIR``, or (JAX imported) its config."""
    if os.environ.get(JAX_ENV["jax_compilation_cache_dir"]):
        return Path(os.environ[JAX_ENV["jax_compilation_cache_dir"]]).expanduser()
    if "jax" in sys.modules:
        import jax

        configured = jax.config.jax_compilation_cache_dir
        if configured:
            return Path(configured).expanduser()
    return None


def cli_cache(enabled: bool = True, path: str | None = None) -> Path | None:
    """Set up the compilation cache of a command line, after its arguments are parsed and before JAX runs.

    Args:
        enabled: False for ``--no-compile-cache``.
        path: ``--compile-cache-dir`` (wins over every other setting); None: the user's
            ``JAX_COMPILATION_CACHE_DIR`` where set, else :func:`default_dir`.

    Returns:
        The cache folder in use, or None when the cache is off: turned off by the flag or by
        ``BCJAX_COMPILE_CACHE=0`` (or ``JAX_ENABLE_COMPILATION_CACHE=false``), or a folder that cannot
        be written (one warning is logged; the command runs on without the cache).
    """
    switch = os.environ.get(ENV_SWITCH, "").strip().lower()
    if not enabled or switch in OFF:
        _apply({"jax_enable_compilation_cache": False}, force=True)
        return None
    if os.environ.get(JAX_ENV["jax_enable_compilation_cache"], "").strip().lower() in (*OFF, "n", "f"):
        return None  # the user turned JAX's cache off themselves
    given = Path(path).expanduser() if path else None
    target = given or _configured_dir() or default_dir()
    problem = _unusable(target)
    if problem is not None:
        logger.warning("compilation cache off: cannot write to %s (%s)", target, problem)
        _apply({"jax_enable_compilation_cache": False}, force=True)
        return None
    _apply({"jax_compilation_cache_dir": str(target)}, force=given is not None)
    _apply(_thresholds(), force=False)
    logger.debug("compilation cache: %s", target)
    return target


def active_dir() -> str | None:
    """The compilation cache folder JAX uses now (from its config), or None when it has none or it is off."""
    import jax

    if not jax.config.jax_enable_compilation_cache:
        return None
    return jax.config.jax_compilation_cache_dir or None
