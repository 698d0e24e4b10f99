"""``python -m bcjax.view``: serve the browser view until Ctrl-C (flags from bcjax.view.config.ViewConfig).

The server (viser, JAX) is imported after the arguments are parsed: ``--help`` answers at once.
"""

from __future__ import annotations

import ipaddress
import os
import signal
import socket
import sys
import time

import bcjax  # noqa: F401  (first: sets the fast XLA CPU flags before JAX starts)
from bcjax._util import cli, extras
from bcjax.view.config import ViewConfig


def _is_loopback(host: str) -> bool:
    try:
        return all(ipaddress.ip_address(info[4][0]).is_loopback for info in socket.getaddrinfo(host, None))
    except (OSError, ValueError):
        return False


def main(argv=None) -> int:
    cfg = cli.parse(ViewConfig, argv, prog="python -m bcjax.view")
    try:
        extras.require("viser", "the browser view (python -m bcjax.view)")
    except extras.MissingExtraError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    from bcjax.view.server import PortInUseError, start

    try:
        app = start(cfg.host, cfg.port, checkpoint=cfg.checkpoint, eval_dir=cfg.eval, draw_dir=cfg.draw_dir)
    except PortInUseError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    except OSError as e:  # e.g. an address that is not this machine's
        print(f"error: cannot serve on {cfg.host}:{cfg.port}: {e.strerror or e}", file=sys.stderr)
        return 1
    if not _is_loopback(cfg.host):
        print(
            f"warning: serving on {cfg.host}: anyone who can reach this address can use the page "
            "(run evaluations, write drawn files)",
            file=sys.stderr,
        )
    url_host = f"[{cfg.host}]" if ":" in cfg.host else cfg.host
    print(f"bcjax.view: serving http://{url_host}:{app.server.get_port()}/ (Ctrl-C stops)", flush=True)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))  # a plain kill stops the server cleanly too
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C must not interrupt the shutdown
        app.close()
        app.server.stop()
    return 0


if __name__ == "__main__":
    code = main()
    # An evaluation thread may still be inside XLA (a compile); finalising the interpreter around it
    # aborts in C++ ("terminate called ..."), so leave at once after the server has stopped.
    sys.stdout.flush(), sys.stderr.flush()
    os._exit(code)
