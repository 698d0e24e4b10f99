"""One command-line mechanism: argparse options generated from a config dataclass.

Every entry point (data, train, eval, bench, draw, view) describes its options
as one frozen dataclass whose Google-style ``Attributes:`` docstring gives each
field's meaning and unit; ``parse(Config, argv)`` turns that into flags:

* ``field_name`` -> ``--field-name``; the help is the field's documentation
  plus its default;
* ``bool`` -> ``--name`` and ``--no-name``;
* ``Literal[...]`` -> a choice;
* ``tuple[float, ...]``, ``tuple[int, int]`` -> comma-separated numbers
  (``--center 0.4,-0.1,0.5``; a negative first number is fine);
* ``X | None`` -> an X, ``None`` by default;
* a nested dataclass -> its fields, with the prefix given by
  ``nested(prefix=..., flags=...)`` (``--sde-samples``) or the flag names
  listed there (``--sigma``);
* ``field(metadata={"unit": "deg"})`` -> the flag takes degrees, the field
  holds radians; ``{"cli": False}`` -> not a flag.

* ``field(metadata={"flag": "tol", "aliases": ("tol-m",)})`` -> the flag ``--tol``, with
  ``--tol-m`` still accepted but left out of the help (an old spelling).

The config's own ``__post_init__`` validates values; its ValueError becomes a
one-line error (exit status 1) that names the flags rather than the fields
(``--sde-start must be >= 0``), and so are argparse's own (an unknown flag or
choice, a missing argument): every bad input to a bcjax command exits 1 with one line.

Every command also takes ``--quiet`` (warnings and errors only) and
``--verbose`` (debug records too); parsing installs the one log handler of
the command (``configure_logging``): bcjax's library modules log through
``logging`` and never configure it themselves, and a record reads as one line
``bcjax.train: warning: ...`` (``bcjax.train: ...`` at INFO) on stderr.

Every command that compiles also takes ``--no-compile-cache`` and ``--compile-cache-dir DIR``: after
parsing, before any JAX work, ``config_from`` turns on JAX's persistent compilation cache
(bcjax._util.cache.cli_cache: ``~/.cache/bcjax/jax`` by default, ``BCJAX_COMPILE_CACHE=0`` turns it off).

Why our own small parser rather than tyro: bcjax's flags predate this module
(comma-separated tuples, degrees, ``--no-X``, flat names for nested fields)
and users' scripts rely on them; tyro would change each of those spellings.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import re
import sys
import types
import typing
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

from bcjax._util.errors import InvalidArgumentError, InvalidTypeError

_NEG = re.compile(r"^-\d*\.?\d+(e[-+]?\d+)?(,|$)")
#: A field's documentation that already says its default: the help adds none of its own.
_SAYS_DEFAULT = re.compile(r"\(default\b|\bdefault: ")
#: Key of a parser's field -> flag map in its dests (beside the fields' own entries).
_FLAGS = "__flags__"
#: The logger every bcjax module logs under (``logging.getLogger(__name__)``).
LOGGER = "bcjax"


class _LineFormatter(logging.Formatter):
    """One line per record: ``bcjax.train: warning: text`` (no level word at INFO), named after the command
    (every bcjax record of ``python -m bcjax.train`` reads ``bcjax.train: ...``, whichever module logged it;
    another library's reads ``its.logger: warning: ...``)."""

    def __init__(self, command: str | None = None):
        super().__init__()
        self.command = command

    def format(self, record: logging.LogRecord) -> str:
        ours = record.name == LOGGER or record.name.startswith(LOGGER + ".")
        name = (self.command or ".".join(record.name.split(".")[:2])) if ours else record.name
        level = "" if record.levelno == logging.INFO else record.levelname.lower() + ": "
        text = record.getMessage()
        if record.exc_info and record.exc_info[1] is not None:
            text += f" ({type(record.exc_info[1]).__name__}: {record.exc_info[1]})"
        return f"{name}: {level}{' '.join(text.splitlines())}"


class _StderrHandler(logging.StreamHandler):
    """Writes to the current ``sys.stderr`` (a test's capture, a redirect made after parsing), above any
    progress bar on it."""

    def __init__(self):
        super().__init__()

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, value):  # StreamHandler.__init__ sets it; the property always follows sys.stderr
        pass

    def emit(self, record):
        tqdm = sys.modules.get("tqdm")
        if tqdm is None:
            return super().emit(record)
        with tqdm.tqdm.external_write_mode(file=sys.stderr):  # a bar on the terminal is cleared and redrawn
            super().emit(record)


def configure_logging(level: int = logging.INFO, command: str | None = None) -> logging.Logger:
    """Send bcjax's log records at ``level`` and above to stderr, one line each; returns the ``bcjax`` logger.

    ``command`` (``"bcjax.train"``) names every bcjax line; None: the first two parts of the logger's name.
    The handler sits on the root logger, so other libraries' warnings come out the same way (named after
    their logger) and a dependency's root-level ``logging.info`` (mujoco.mjx has one) finds a handler there
    instead of running basicConfig, which would print every bcjax record a second time.

    A command line's entry calls this (``parse`` does); the library never does. Calling it again replaces the
    handler it installed before, so a process that parses several times logs each record once.
    """
    root = logging.getLogger()
    for h in [h for h in root.handlers if isinstance(h, _StderrHandler)]:
        root.removeHandler(h)
    handler = _StderrHandler()
    handler.setFormatter(_LineFormatter(command))
    root.addHandler(handler)
    log = logging.getLogger(LOGGER)
    log.setLevel(level)
    return log


#: How to make the default checkpoint without the checkout's Makefile (an installed bcjax).
TRAIN_INSTALLED = (
    "python -m bcjax.data --out data/default.npz && python -m bcjax.train --data data/default.npz --out runs/default"
)


def train_hint(package_dir: Path | None = None) -> str:
    """The command that trains the default checkpoint, as a message should name it: ``make train`` in a
    checkout (the Makefile beside the package), the two python -m commands for an installed bcjax (a wheel
    carries ``bcjax/_assets`` and no Makefile)."""
    pkg = Path(__file__).resolve().parent.parent if package_dir is None else Path(package_dir)
    checkout = (pkg.parent / "Makefile").is_file() and not (pkg / "_assets").exists()
    return "make train" if checkout else TRAIN_INSTALLED


def progress_bar_wanted(stream=None) -> bool:
    """Whether a command should draw a progress bar: on a terminal only (a log file gets lines, not
    carriage returns), and not under --quiet."""
    stream = sys.stderr if stream is None else stream
    isatty = getattr(stream, "isatty", None)
    return bool(isatty and isatty()) and logging.getLogger(LOGGER).getEffectiveLevel() <= logging.INFO


def nested(default, prefix: str = "", flags: dict[str, str] | None = None, **kw):
    """A dataclass field holding a nested config.

    Args:
        default: The nested config's default instance.
        prefix: Flag prefix of its fields (``"sde-"``: ``samples`` -> ``--sde-samples``).
        flags: Field name -> flag name for fields that keep a flat name (``{"sigma": "sigma"}``).
    """
    return dataclasses.field(
        default_factory=lambda: default, metadata={"nested_prefix": prefix, "nested_flags": flags or {}, **kw}
    )


def field_docs(cls) -> dict[str, str]:
    """Field name -> its text in the class docstring's ``Attributes:`` section (continuation lines joined)."""
    doc = cls.__doc__ or ""
    m = re.search(r"^\s*Attributes:\s*$(.*?)(?=^\s*\w[\w ]*:\s*$|\Z)", doc, flags=re.MULTILINE | re.DOTALL)
    if not m:
        return {}
    out, name, indent = {}, None, None
    for line in m.group(1).splitlines():
        if not line.strip():
            continue
        ind = len(line) - len(line.lstrip())
        hit = re.match(r"\s*(\w+)(?:\s*\([^)]*\))?:\s*(.*)$", line)
        if hit and (indent is None or ind <= indent):
            indent, name = ind, hit.group(1)
            out[name] = hit.group(2).strip()
        elif name is not None:
            out[name] += " " + line.strip()
    return out


def _unwrap_optional(tp) -> tuple[Any, bool]:
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1 and len(typing.get_args(tp)) == 2:
            return args[0], True
    return tp, False


def _numbers(tp, name: str):
    """argparse type for tuple[float, ...] / tuple[int, int, ...]: comma-separated numbers."""
    args = typing.get_args(tp)
    elem = args[0]
    n = None if (len(args) == 2 and args[1] is Ellipsis) else len(args)

    def parse(s: str):
        try:
            v = tuple(elem(p) for p in s.split(","))
        except ValueError:
            raise argparse.ArgumentTypeError(f"--{name} expects comma-separated {elem.__name__}s, got {s!r}") from None
        if n is not None and len(v) != n:
            raise argparse.ArgumentTypeError(f"--{name} expects {n} comma-separated numbers, got {s!r}")
        if not v:
            raise argparse.ArgumentTypeError(f"--{name} expects at least one number")
        return v

    return parse


def _scalar(elem, name: str):
    def parse(s: str):
        try:
            return elem(s)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"--{name} expects a{'n' if elem is int else ''} {elem.__name__}, got {s!r}"
            ) from None

    return parse


def _show(v) -> str:
    if v == "":
        return "''"
    if isinstance(v, tuple):
        return ",".join(f"{e:g}" if isinstance(e, float) else str(e) for e in v)
    return str(v)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, as for every other bcjax error
        self.exit(1, f"{self.prog}: error: {message} (see --help)\n")


def _field_default(f: dataclasses.Field):
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return dataclasses.MISSING


def _add_fields(p: argparse.ArgumentParser, cls, prefix: str, flat: dict[str, str], dests: dict[str, tuple]) -> None:
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    flags: dict[str, str] = {}  # field name -> its flag (no dashes); '--old' -> new for aliases
    for f in dataclasses.fields(cls):
        meta = f.metadata
        if meta.get("cli", True) is False:
            continue
        value = _field_default(f)
        required = value is dataclasses.MISSING
        tp, _ = _unwrap_optional(hints[f.name])
        if dataclasses.is_dataclass(tp):
            sub: dict[str, tuple] = {}
            _add_fields(p, tp, meta.get("nested_prefix", ""), meta.get("nested_flags", {}), sub)
            dests[f.name] = ("nested", tp, sub)
            flags.update({k: v for k, v in sub[_FLAGS].items() if k.startswith("--")})
            continue
        name = meta.get("flag") or flat.get(f.name) or (prefix + f.name).replace("_", "-")
        dest = name.replace("-", "_")
        doc = docs.get(f.name)
        if not doc:
            raise InvalidTypeError(f"{cls.__name__}.{f.name} has no entry in the class docstring's Attributes: section")
        deg = meta.get("unit") == "deg"
        shown = None if required else (math.degrees(value) if deg and value is not None else value)
        if tp is bool:
            g = p.add_mutually_exclusive_group()
            g.add_argument(
                f"--{name}",
                dest=dest,
                action="store_true",
                default=value,
                help=f"{doc} (default: {'on; --no-' + name + ' turns it off' if value else 'off'})",
            )
            g.add_argument(f"--no-{name}", dest=dest, action="store_false", help=argparse.SUPPRESS)
            for a in meta.get("aliases", ()):
                g.add_argument(
                    f"--{a}", dest=dest, action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS
                )
                g.add_argument(
                    f"--no-{a}", dest=dest, action="store_false", default=argparse.SUPPRESS, help=argparse.SUPPRESS
                )
        else:
            kw: dict[str, Any] = dict(meta.get("argparse", {}))
            if meta.get("positional_str") or meta.get("positional"):
                choices = typing.get_args(tp) if meta.get("positional") else None
                p.add_argument(dest, choices=choices, help=doc)
                dests[f.name] = ("plain", dest)
                continue
            if typing.get_origin(tp) is Literal:
                kw["choices"] = typing.get_args(tp)
            elif typing.get_origin(tp) is tuple:
                kw["type"], kw["metavar"] = _numbers(tp, name), meta.get("metavar", "A,B,...")
            elif tp in (int, float, str):
                kw["type"] = _scalar(float if deg else tp, name)
            else:
                raise InvalidTypeError(f"{cls.__name__}.{f.name}: no command-line form for type {tp}")
            if required:
                p.add_argument(f"--{name}", dest=dest, required=True, help=f"{doc} (required)", **kw)
            else:
                said = _SAYS_DEFAULT.search(doc)  # the documentation names the default: don't say it twice
                p.add_argument(
                    f"--{name}",
                    dest=dest,
                    default=shown,
                    help=doc if said else f"{doc} (default: {_show(shown) if shown is not None else 'none'})",
                    **kw,
                )
            for a in meta.get("aliases", ()):  # an old spelling: works, not shown
                p.add_argument(f"--{a}", dest=dest, default=argparse.SUPPRESS, help=argparse.SUPPRESS, **kw)
        flags[f.name] = name
        flags.update({"--" + a: name for a in meta.get("aliases", ())})
        dests[f.name] = ("deg" if deg else "plain", dest)
    dests[_FLAGS] = flags


def build_parser(
    cls,
    prog: str,
    description: str | None = None,
    usage: str | None = None,
    epilog: str | None = None,
    compile_cache: bool = True,
) -> argparse.ArgumentParser:
    """An argparse parser with one option per field of the dataclass ``cls`` (nested ones flattened), plus
    ``--quiet`` / ``--verbose`` and (``compile_cache``: a command that compiles) ``--no-compile-cache`` /
    ``--compile-cache-dir``; ``usage`` and ``epilog`` replace argparse's usage line and end the help."""
    p = _Parser(
        prog=prog, description=description or (cls.__doc__ or "").strip().split("\n\n")[0], usage=usage, epilog=epilog
    )
    dests: dict[str, tuple] = {}
    _add_fields(p, cls, "", {}, dests)
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--quiet",
        "-q",
        dest="_bcjax_level",
        action="store_const",
        const=logging.WARNING,
        default=logging.INFO,
        help="Show warnings and errors only (no progress, no notes).",
    )
    g.add_argument(
        "--verbose",
        "-v",
        dest="_bcjax_level",
        action="store_const",
        const=logging.DEBUG,
        help="Show debug messages too.",
    )
    if compile_cache:
        p.add_argument(
            "--no-compile-cache",
            dest="_bcjax_compile_cache",
            action="store_false",
            default=True,
            help="Turn off JAX's persistent compilation cache for this run: compile everything afresh, write "
            "nothing (default: on, in ~/.cache/bcjax/jax, or $BCJAX_CACHE_DIR/jax; "
            "BCJAX_COMPILE_CACHE=0 also turns it off).",
        )
        p.add_argument(
            "--compile-cache-dir",
            dest="_bcjax_compile_cache_dir",
            default=None,
            metavar="DIR",
            help="Keep the compilation cache in DIR for this run (default: $JAX_COMPILATION_CACHE_DIR "
            "where set, else the folder above).",
        )
    p.set_defaults(_bcjax_dests=(cls, dests))
    return p


class _Flagged(InvalidArgumentError):
    """A config's error whose field names were already turned into flags (by the innermost config)."""


def name_flags(message: str, flags: dict[str, str]) -> str:
    """A config error's text with field names replaced by the flags that set them.

    ``flags`` maps field name -> flag (no dashes) and ``'--old'`` -> flag for old spellings. A field name is
    replaced where it cannot be prose: a name with an underscore anywhere, any name in the sentence's subject
    (before its first " must "), and a name compared (``lam > 0``).
    """
    for old, new in flags.items():
        if old.startswith("--"):
            message = re.sub(rf"(?<![\w-]){re.escape(old)}(?![\w-])", f"--{new}", message)
    fields = {k: v for k, v in flags.items() if not k.startswith("--")}
    if not fields:
        return message
    word = "|".join(sorted(map(re.escape, fields), key=len, reverse=True))
    name = rf"(?<![\w\-.'\"])({word})(?![\w\-'\"])"

    def flag(m: re.Match) -> str:
        return "--" + fields[m.group(1)]

    cut = message.find(" must ")
    subject, rest = (message[:cut], message[cut:]) if cut >= 0 else ("", message)
    subject = re.sub(name, flag, subject)
    rest = re.sub(name, lambda m: flag(m) if "_" in m.group(1) else m.group(0), rest)
    rest = re.sub(name + r"(?= ?[<>=!]=? )", flag, rest)
    return subject + rest


def _build(cls, dests: dict[str, tuple], ns: dict):
    kw = {}
    for fname, spec in dests.items():
        if fname == _FLAGS:
            continue
        if spec[0] == "nested":
            kw[fname] = _build(spec[1], spec[2], ns)
        else:
            v = ns[spec[1]]
            kw[fname] = math.radians(v) if spec[0] == "deg" and v is not None else v
    try:
        return cls(**kw)
    except _Flagged:
        raise
    except ValueError as e:
        raise _Flagged(name_flags(str(e), dests.get(_FLAGS, {}))) from e


def join_negative(argv: Sequence[str]) -> list[str]:
    """['--y', '-0.3,0.3'] -> ['--y=-0.3,0.3']: argparse would read '-0.3,0.3' as an option."""
    out, i = [], 0
    argv = list(argv)
    while i < len(argv):
        a = argv[i]
        if a.startswith("--") and "=" not in a and i + 1 < len(argv) and _NEG.match(argv[i + 1]):
            out.append(f"{a}={argv[i + 1]}")
            i += 2
        else:
            out.append(a)
            i += 1
    return out


def config_from(p: argparse.ArgumentParser, ns: argparse.Namespace):
    """The config of a parsed namespace, with the command's logging configured (``--quiet`` / ``--verbose``)
    and, for a command that compiles, JAX's compilation cache set up (before any JAX work: ``cli_cache``);
    a ValueError of the config is a usage error naming the flags."""
    words = p.prog.split()
    command = words[2] if words[:2] == ["python", "-m"] and len(words) > 2 else None  # "python -m bcjax.data inspect"
    configure_logging(getattr(ns, "_bcjax_level", logging.INFO), command)
    cls, dests = ns._bcjax_dests
    try:
        cfg = _build(cls, dests, vars(ns))
    except ValueError as e:
        p.error(str(e))
    if hasattr(ns, "_bcjax_compile_cache"):
        from bcjax._util.cache import cli_cache

        cli_cache(ns._bcjax_compile_cache, ns._bcjax_compile_cache_dir)
    return cfg


def parse(
    cls,
    argv: Sequence[str] | None = None,
    prog: str | None = None,
    description: str | None = None,
    usage: str | None = None,
    epilog: str | None = None,
    compile_cache: bool = True,
):
    """Parse ``argv`` (default sys.argv[1:]) into an instance of ``cls``; configures the command's logging and
    (``compile_cache``, for a command that compiles) JAX's compilation cache."""
    p = build_parser(
        cls, prog or f"python -m {cls.__module__}", description, usage=usage, epilog=epilog, compile_cache=compile_cache
    )
    ns = p.parse_args(join_negative(sys.argv[1:] if argv is None else argv))
    return config_from(p, ns)


def from_dict(cls, d: dict):
    """A config dataclass from its ``dataclasses.asdict`` form (nested dicts, lists for tuples).

    Unknown keys raise ValueError naming them (a config.json of another version or an edit).
    """
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - names)
    if unknown:
        raise InvalidArgumentError(f"{cls.__name__} has no field(s) {', '.join(unknown)}")
    kw = {}
    for k, v in d.items():
        tp, _ = _unwrap_optional(hints[k])
        if dataclasses.is_dataclass(tp) and isinstance(v, dict):
            v = from_dict(tp, v)
        elif isinstance(v, list):
            v = tuple(v)
        kw[k] = v
    return cls(**kw)
