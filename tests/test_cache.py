"""The persistent compilation cache: bcjax._util.cache, its command-line flags and bcjax.enable_compilation_cache."""

import dataclasses
import json
import logging
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import pytest

import bcjax
from bcjax._util import cache, cli

#: JAX's options that bcjax sets, and their environment variables (written out here, not read from bcjax).
OPTIONS = {
    "jax_compilation_cache_dir": "JAX_COMPILATION_CACHE_DIR",
    "jax_persistent_cache_min_compile_time_secs": "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS",
    "jax_persistent_cache_min_entry_size_bytes": "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES",
    "jax_enable_compilation_cache": "JAX_ENABLE_COMPILATION_CACHE",
}
#: JAX's defaults of those options (jax/_src/config.py).
JAX_DEFAULTS = {
    "jax_compilation_cache_dir": None,
    "jax_persistent_cache_min_compile_time_secs": 1.0,
    "jax_persistent_cache_min_entry_size_bytes": 0,
    "jax_enable_compilation_cache": True,
}
BCJAX_VARS = ("BCJAX_CACHE_DIR", "BCJAX_COMPILE_CACHE", "XDG_CACHE_HOME")


@dataclasses.dataclass(frozen=True)
class Tiny:
    """A command of one option.

    Attributes:
        n: A count.
    """

    n: int = 1


@pytest.fixture
def clean(monkeypatch):
    """JAX's cache options and the cache's environment variables as this process had them, restored after the
    test; inside it, none of the variables is set and JAX's options are at JAX's defaults (as in a process
    where the user set nothing: the suite's own cache settings are put aside)."""
    saved = {name: getattr(jax.config, name) for name in OPTIONS}
    for var in (*OPTIONS.values(), *BCJAX_VARS):
        monkeypatch.delenv(var, raising=False)
    for name, value in JAX_DEFAULTS.items():
        jax.config.update(name, value)
    yield monkeypatch
    for name, value in saved.items():
        jax.config.update(name, value)


def test_default_dir_follows_the_environment(clean, tmp_path):
    """default_dir: $BCJAX_CACHE_DIR/jax, else $XDG_CACHE_HOME/bcjax/jax, else ~/.cache/bcjax/jax."""
    clean.setenv("HOME", str(tmp_path / "home"))
    assert cache.default_dir() == tmp_path / "home" / ".cache" / "bcjax" / "jax"
    clean.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache.default_dir() == tmp_path / "xdg" / "bcjax" / "jax"
    clean.setenv("BCJAX_CACHE_DIR", str(tmp_path / "mine"))
    assert cache.default_dir() == tmp_path / "mine" / "jax"
    clean.setenv("BCJAX_CACHE_DIR", "")  # empty counts as unset
    assert cache.default_dir() == tmp_path / "xdg" / "bcjax" / "jax"


def test_enable_compilation_cache_sets_jax_config(clean, tmp_path):
    """bcjax.enable_compilation_cache(path) creates the folder (private), points jax's config at it and sets the
    thresholds (0.1 s, no size minimum); a threshold set in the environment is left to JAX."""
    assert bcjax.enable_compilation_cache is cache.enable_compilation_cache
    assert "enable_compilation_cache" in bcjax.__all__
    folder = tmp_path / "a" / "b"
    assert bcjax.enable_compilation_cache(folder) == folder
    assert folder.is_dir() and folder.stat().st_mode & 0o077 == 0  # its owner's only: JAX runs what it reads
    assert jax.config.jax_compilation_cache_dir == str(folder)
    assert jax.config.jax_persistent_cache_min_compile_time_secs == 0.1
    assert jax.config.jax_persistent_cache_min_entry_size_bytes == 0
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 3.0)
    clean.setenv("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "3")
    bcjax.enable_compilation_cache(tmp_path / "c")
    assert jax.config.jax_persistent_cache_min_compile_time_secs == 3.0


def test_enable_without_a_path(clean, tmp_path):
    """With no path: the user's $JAX_COMPILATION_CACHE_DIR where set, else bcjax's default folder."""
    clean.setenv("BCJAX_CACHE_DIR", str(tmp_path / "ours"))
    assert bcjax.enable_compilation_cache() == tmp_path / "ours" / "jax"
    assert jax.config.jax_compilation_cache_dir == str(tmp_path / "ours" / "jax")
    clean.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "users"))
    assert bcjax.enable_compilation_cache() == tmp_path / "users"
    assert jax.config.jax_compilation_cache_dir == str(tmp_path / "users")


def _child_env(tmp_path: Path, **extra) -> dict:
    """This process's environment without any cache setting, HOME in tmp_path."""
    drop = {*OPTIONS.values(), *BCJAX_VARS}
    env = {k: v for k, v in os.environ.items() if k not in drop}
    env.update(HOME=str(tmp_path / "home"), **extra)
    return env


def test_import_bcjax_sets_no_cache(tmp_path):
    """`import bcjax` from user code (and its public names) leaves JAX without a cache and writes nothing."""
    code = (
        "import os, bcjax, jax; bcjax.fk, bcjax.load_policy, bcjax.rollout, bcjax.enable_compilation_cache; "
        "import json; print(json.dumps([jax.config.jax_compilation_cache_dir, "
        "[k for k in os.environ if 'COMPILATION_CACHE' in k or 'PERSISTENT_CACHE' in k]]))"
    )
    r = subprocess.run(
        [sys.executable, "-c", code], env=_child_env(tmp_path), capture_output=True, text=True, check=False, timeout=300
    )
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout) == [None, []]
    assert not (tmp_path / "home" / ".cache").exists()


def test_cli_turns_the_cache_on(clean, tmp_path):
    """A command line's parse turns the cache on in bcjax's folder: JAX's variables and (JAX imported) its config."""
    clean.setenv("BCJAX_CACHE_DIR", str(tmp_path / "ours"))
    cli.parse(Tiny, [], prog="python -m bcjax.tiny")
    want = tmp_path / "ours" / "jax"
    assert want.is_dir()
    assert os.environ["JAX_COMPILATION_CACHE_DIR"] == str(want) == jax.config.jax_compilation_cache_dir
    assert float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]) == 0.1
    assert jax.config.jax_persistent_cache_min_compile_time_secs == 0.1
    assert jax.config.jax_enable_compilation_cache


@pytest.mark.parametrize("how", ["flag", "env"])
def test_cli_cache_off(clean, tmp_path, how):
    """--no-compile-cache or BCJAX_COMPILE_CACHE=0 turns the cache off (even a user's JAX_COMPILATION_CACHE_DIR)
    and creates no folder."""
    clean.setenv("BCJAX_CACHE_DIR", str(tmp_path / "ours"))
    clean.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "users"))
    if how == "env":
        clean.setenv("BCJAX_COMPILE_CACHE", "0")
    cli.parse(Tiny, ["--no-compile-cache"] if how == "flag" else [], prog="python -m bcjax.tiny")
    assert os.environ["JAX_ENABLE_COMPILATION_CACHE"] == "false"
    assert not jax.config.jax_enable_compilation_cache
    assert not (tmp_path / "ours").exists() and not (tmp_path / "users").exists()
    assert cache.cli_cache(False) is None


def test_users_jax_cache_dir_wins(clean, tmp_path):
    """A user's JAX_COMPILATION_CACHE_DIR and threshold are kept; bcjax's folder is not made; --compile-cache-dir
    beats both."""
    clean.setenv("BCJAX_CACHE_DIR", str(tmp_path / "ours"))
    clean.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "users"))
    clean.setenv("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "2.5")
    assert cache.cli_cache(True) == tmp_path / "users"
    assert os.environ["JAX_COMPILATION_CACHE_DIR"] == str(tmp_path / "users")
    assert os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] == "2.5"
    assert os.environ["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"] == "0"  # the one left unset is filled in
    assert not (tmp_path / "ours").exists()
    cli.parse(Tiny, ["--compile-cache-dir", str(tmp_path / "flag")], prog="python -m bcjax.tiny")
    assert os.environ["JAX_COMPILATION_CACHE_DIR"] == str(tmp_path / "flag") == jax.config.jax_compilation_cache_dir


def test_unwritable_folder_warns_once(clean, tmp_path, caplog):
    """A cache folder that cannot be made is one warning naming it, and no cache (the helper and the CLI)."""
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    clean.setenv("BCJAX_CACHE_DIR", str(blocker))
    with caplog.at_level(logging.WARNING, logger="bcjax"):
        assert cache.cli_cache(True) is None
    warnings = [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert len(warnings) == 1 and str(blocker / "jax") in warnings[0].getMessage()
    assert not jax.config.jax_enable_compilation_cache
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="bcjax"):
        assert bcjax.enable_compilation_cache(blocker / "x") is None
    assert len(caplog.records) == 1


#: A command line in miniature: bcjax's parse, then a jitted function; prints its result and the cache hits.
CHILD = textwrap.dedent("""
    import dataclasses, json, sys
    import bcjax
    from bcjax._util import cli

    @dataclasses.dataclass(frozen=True)
    class Tiny:
        '''A command.

        Attributes:
            n: A count.
        '''
        n: int = 1

    cli.parse(Tiny, sys.argv[1:], prog="python -m bcjax.tiny")
    import jax, jax.numpy as jnp
    hits = []
    jax.monitoring.register_event_listener(
        lambda event, **kw: hits.append(event) if event == "/jax/compilation_cache/cache_hits" else None)

    @jax.jit
    def f(x):
        for _ in range(30):
            x = jnp.sin(x) @ x.T + jnp.cos(x)
        return x.sum()

    print(json.dumps({"value": float(f(jnp.eye(8))), "hits": len(hits)}))
""")


def _run_child(tmp_path: Path, args: list[str], **env) -> tuple[dict, str]:
    r = subprocess.run(
        [sys.executable, "-c", CHILD, *args],
        env=_child_env(tmp_path, **env),
        capture_output=True,
        text=True,
        check=False,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout), r.stderr


def test_second_process_hits_the_cache(tmp_path):
    """Two fresh processes of a command compile the same function: the first writes entries to the cache folder,
    the second reads one back (a hit) and computes the same value; nothing goes to ~/.cache."""
    folder = tmp_path / "cache"
    # JAX's own variable for the threshold (the user's wins): the test function compiles in milliseconds.
    first, _ = _run_child(
        tmp_path, ["--compile-cache-dir", str(folder)], JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0"
    )
    entries = [p for p in folder.iterdir() if not p.name.startswith(".")]
    assert first["hits"] == 0 and entries
    second, _ = _run_child(
        tmp_path, ["--compile-cache-dir", str(folder)], JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0"
    )
    assert second["hits"] >= 1 and second["value"] == first["value"]
    assert not (tmp_path / "home" / ".cache").exists()


def test_suite_cache_is_used_by_commands(tmp_path):
    """A command started with JAX_COMPILATION_CACHE_DIR set (as the test suite does) writes there, not to ~/.cache."""
    folder = tmp_path / "suite"
    _run_child(tmp_path, [], JAX_COMPILATION_CACHE_DIR=str(folder), JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")
    assert any(not p.name.startswith(".") for p in folder.iterdir())
    assert not (tmp_path / "home" / ".cache").exists()


def test_unwritable_folder_in_a_command_goes_on(tmp_path):
    """A command whose cache folder cannot be made says so in one warning line and computes its result."""
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    out, err = _run_child(tmp_path, [], BCJAX_CACHE_DIR=str(blocker))
    ref, _ = _run_child(tmp_path, ["--no-compile-cache"])
    assert out["value"] == ref["value"] and out["hits"] == 0
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "warning: compilation cache off: cannot write to" in lines[0], err


def test_help_lists_the_flags_and_draw_has_none():
    """Each compiling command's help offers --no-compile-cache and --compile-cache-dir; the drawer, which never
    compiles, does not."""
    p = cli.build_parser(Tiny, "python -m bcjax.tiny")
    text = p.format_help()
    assert "--no-compile-cache" in text and "--compile-cache-dir" in text and "BCJAX_COMPILE_CACHE=0" in text
    assert "--no-compile-cache" not in cli.build_parser(Tiny, "python -m bcjax.tiny", compile_cache=False).format_help()
    from bcjax.draw import parse_args

    with pytest.raises(SystemExit):
        parse_args(["--no-compile-cache"])
