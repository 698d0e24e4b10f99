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

The config's own ``__post_init__`` validates values; its ValueError becomes a
one-line error (exit status 1), and so are argparse's own (an unknown flag or
choice, a missing argument): every bad input to a bcjax command exits 1 with one line.

Why our own ~150 lines rather than tyro: bcjax's flags predate this module
(comma-separated tuples, degrees, ``--no-X``, flat names for nested fields)
and users' scripts rely on them; tyro would change each of those spellings.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import re
import sys
import types
import typing
from typing import Any, Literal, Sequence
from bcjax._util.errors import InvalidArgumentError, InvalidTypeError

_NEG = re.compile(r"^-\d*\.?\d+(e[-+]?\d+)?(,|$)")


def nested(default, prefix: str = "", flags: dict[str, str] | None = None, **kw):
    """A dataclass field holding a nested config.

    Args:
        default: The nested config's default instance.
        prefix: Flag prefix of its fields (``"sde-"``: ``samples`` -> ``--sde-samples``).
        flags: Field name -> flag name for fields that keep a flat name (``{"sigma": "sigma"}``).
    """
    return dataclasses.field(default_factory=lambda: default,
                             metadata={"nested_prefix": prefix, "nested_flags": flags or {}, **kw})


def field_docs(cls) -> dict[str, str]:
    """Field name -> its text in the class docstring's ``Attributes:`` section (continuation lines joined)."""
    doc = cls.__doc__ or ""
    m = re.search(r"^\s*Attributes:\s*$(.*?)(?=^\s*\w[\w ]*:\s*$|\Z)", doc, flags=re.M | re.S)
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
            raise argparse.ArgumentTypeError(
                f"--{name} expects comma-separated {elem.__name__}s, got {s!r}") from None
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
            raise argparse.ArgumentTypeError(f"--{name} expects a{'n' if elem is int else ''} "
                                             f"{elem.__name__}, got {s!r}") from None

    return parse


def _show(v) -> str:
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
    for f in dataclasses.fields(cls):
        meta = f.metadata
        if meta.get("cli", True) is False:
            continue
        value = _field_default(f)
        required = value is dataclasses.MISSING
        tp, optional = _unwrap_optional(hints[f.name])
        if dataclasses.is_dataclass(tp):
            sub: dict[str, tuple] = {}
            _add_fields(p, tp, meta.get("nested_prefix", ""), meta.get("nested_flags", {}), sub)
            dests[f.name] = ("nested", tp, sub)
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
            g.add_argument(f"--{name}", dest=dest, action="store_true", default=value,
                           help=f"{doc} (default: {'on; --no-' + name + ' turns it off' if value else 'off'})")
            g.add_argument(f"--no-{name}", dest=dest, action="store_false", help=argparse.SUPPRESS)
        else:
            kw: dict[str, Any] = dict(meta.get("argparse", {}))
            if meta.get("positional_str"):
                p.add_argument(dest, help=doc)
                dests[f.name] = ("plain", dest)
                continue
            if meta.get("positional"):
                p.add_argument(dest, choices=typing.get_args(tp), help=doc)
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
                p.add_argument(f"--{name}", dest=dest, default=shown,
                               help=f"{doc} (default: {_show(shown) if shown is not None else 'none'})", **kw)
        dests[f.name] = ("deg" if deg else "plain", dest)


def build_parser(cls, prog: str, description: str | None = None) -> argparse.ArgumentParser:
    """An argparse parser with one option per field of the dataclass ``cls`` (nested ones flattened)."""
    p = _Parser(prog=prog, description=description or (cls.__doc__ or "").strip().split("\n\n")[0])
    dests: dict[str, tuple] = {}
    _add_fields(p, cls, "", {}, dests)
    p.set_defaults(_bcjax_dests=(cls, dests))
    return p


def _build(cls, dests: dict[str, tuple], ns: dict):
    kw = {}
    for fname, spec in dests.items():
        if spec[0] == "nested":
            kw[fname] = _build(spec[1], spec[2], ns)
        else:
            v = ns[spec[1]]
            kw[fname] = math.radians(v) if spec[0] == "deg" and v is not None else v
    return cls(**kw)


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
    """The config of a parsed namespace; a ValueError of the config is a usage error."""
    cls, dests = ns._bcjax_dests
    try:
        return _build(cls, dests, vars(ns))
    except ValueError as e:
        p.error(str(e))


def parse(cls, argv: Sequence[str] | None = None, prog: str | None = None, description: str | None = None):
    """Parse ``argv`` (default sys.argv[1:]) into an instance of ``cls``."""
    p = build_parser(cls, prog or f"python -m {cls.__module__}", description)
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
