"""``python -m bcjax.view``: serve the browser view until Ctrl-C."""

from __future__ import annotations

import argparse
import sys
import time

import bcjax  # noqa: F401  (first: sets the fast XLA CPU flags before JAX starts)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m bcjax.view",
                                description="Serve a browser view of the Panda following a path (viser).")
    p.add_argument("--checkpoint", default="runs/default", help="trained checkpoint to evaluate in the page (default: runs/default)")
    p.add_argument("--port", type=int, default=8080, help="TCP port; 0 picks a free one (default: 8080)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to bind (default: 127.0.0.1, this machine only; 0.0.0.0 exposes the page to the network)")
    p.add_argument("--eval", dest="eval_dir", default=None, metavar="DIR",
                   help="replay a finished eval directory (trajectory.npz + metrics.json), no recomputation")
    p.add_argument("--draw-dir", default=None, metavar="DIR", help="where paths drawn in the page are saved (default: <checkpoint>/drawn)")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if not 0 <= args.port <= 65535:
        print(f"error: --port must be 0..65535, got {args.port}", file=sys.stderr)
        return 2
    from bcjax.view.server import PortInUseError, start

    try:
        app = start(args.host, args.port, checkpoint=args.checkpoint, eval_dir=args.eval_dir, draw_dir=args.draw_dir)
    except PortInUseError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    except OSError as e:  # e.g. an address that is not this machine's
        print(f"error: cannot serve on {args.host}:{args.port}: {e.strerror or e}", file=sys.stderr)
        return 1
    url_host = f"[{args.host}]" if ":" in args.host else args.host
    print(f"bcjax.view: serving http://{url_host}:{app.server.get_port()}/ (Ctrl-C stops)", flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        app.close()
        app.server.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
