"""Check that docs/api.md documents every name of ``bcjax.__all__``, and nothing else.

    .venv/bin/python docs/check_api.py

A name is documented by one autodoc line on the page, e.g. ``.. autofunction:: bcjax.fk``.
Exits 1 with the missing (or stale) names, before Sphinx runs (``make docs``).
"""

import re
import sys
from collections import Counter
from pathlib import Path

PAGE = Path(__file__).resolve().with_name("api.md")
DIRECTIVE = re.compile(r"^\.\. auto(?:function|class|exception|data|attribute|module)::\s+bcjax\.(\w+)\s*$", re.M)


def main() -> int:
    sys.path.insert(0, str(PAGE.parent.parent))  # the checkout's bcjax, installed or not
    import bcjax

    found = DIRECTIVE.findall(PAGE.read_text(encoding="utf-8"))
    public = set(bcjax.__all__)
    missing = sorted(public - set(found))
    stale = sorted(set(found) - public)
    twice = sorted(n for n, c in Counter(found).items() if c > 1)
    for what, names in (
        ("not documented", missing),
        ("documented but not in bcjax.__all__", stale),
        ("documented twice", twice),
    ):
        if names:
            print(f"docs/check_api.py: {what} on {PAGE.name}: {', '.join(names)}", file=sys.stderr)
    if missing or stale or twice:
        print(
            "docs/check_api.py: add one line per name to docs/api.md, e.g. '.. autofunction:: bcjax.NAME'",
            file=sys.stderr,
        )
        return 1
    print(f"docs/check_api.py: all {len(public)} names of bcjax.__all__ are on {PAGE.name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
