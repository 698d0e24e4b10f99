"""Small shared pieces of the command-line entry points."""

from __future__ import annotations

import argparse
import re


def floats(n: int | None = None, what: str = "values"):
    """argparse type: comma-separated floats (exactly n of them if n is given)."""

    def parse(s: str) -> tuple[float, ...]:
        try:
            v = tuple(float(p) for p in s.split(","))
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected comma-separated numbers for {what}, got {s!r}") from None
        if n is not None and len(v) != n:
            raise argparse.ArgumentTypeError(f"expected {n} comma-separated numbers for {what}, got {s!r}")
        return v

    return parse


def range_pair(s: str) -> tuple[float, float]:
    """argparse type: 'LO,HI' in metres with LO < HI."""
    lo, hi = floats(2, "LO,HI [m]")(s)
    if not lo < hi:
        raise argparse.ArgumentTypeError(f"expected LO < HI, got {s!r}")
    return lo, hi


_NEG = re.compile(r"^-\d*\.?\d+(e-?\d+)?,")


def join_negative(argv: list[str]) -> list[str]:
    """['--y', '-0.3,0.3'] -> ['--y=-0.3,0.3']: argparse would read '-0.3,0.3' as an option."""
    out, i = [], 0
    while i < len(argv):
        a = argv[i]
        if a.startswith("--") and "=" not in a and i + 1 < len(argv) and _NEG.match(argv[i + 1]):
            out.append(f"{a}={argv[i + 1]}")
            i += 2
        else:
            out.append(a)
            i += 1
    return out
