"""``python -m bcjax.bench <what>``: one JSON object of figures on stdout (see bcjax.bench)."""

from __future__ import annotations

import json
import shlex
import sys

import bcjax  # noqa: F401  (first: sets the fast XLA CPU flags before JAX starts)
from bcjax._util import cli
from bcjax.bench import Config, report, run


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    cfg = cli.parse(Config, argv, prog=report.COMMAND, compile_cache=False)  # compile_s: real compiles
    print(json.dumps(run(cfg, " ".join([report.COMMAND, shlex.join(argv)]).strip()), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
