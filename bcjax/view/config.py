"""The browser view's options (``python -m bcjax.view``), importable without JAX or viser: ``--help`` needs no more."""

from __future__ import annotations

import dataclasses
import socket

from bcjax._util.errors import BcjaxError, InvalidArgumentError


@dataclasses.dataclass(frozen=True)
class ViewConfig:
    """Serve a browser view of the Panda following a path (viser; loopback only unless --host says otherwise).

    Attributes:
        checkpoint: Trained checkpoint directory that runs in the page evaluate.
        port: TCP port to serve on; 0 picks a free one.
        host: Address to bind: 127.0.0.1 serves this machine only; 0.0.0.0 exposes the page to the network.
        eval: Replay this finished eval directory (trajectory.npz + metrics.json), with no recomputation.
        draw_dir: Where paths drawn in the page are saved; none: <checkpoint>/drawn.
    """

    checkpoint: str = "runs/default"
    port: int = 8080
    host: str = "127.0.0.1"
    eval: str | None = dataclasses.field(default=None, metadata={"argparse": {"metavar": "DIR"}})
    draw_dir: str | None = dataclasses.field(default=None, metadata={"argparse": {"metavar": "DIR"}})

    def __post_init__(self):
        if not 0 <= self.port <= 65535:
            raise InvalidArgumentError(f"port must be 0..65535, got {self.port}")
        if not self.host.strip():
            raise InvalidArgumentError("host must not be empty")


class PortInUseError(BcjaxError, OSError):
    """The port asked for is taken."""


def check_port(host: str, port: int) -> None:
    """Raise PortInUseError if (host, port) cannot be bound (someone listens there)."""
    if port == 0:
        return
    infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    family, _, _, _, addr = infos[0]
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(addr)
        except OSError as e:
            raise PortInUseError(f"port {port} on {host} is in use ({e.strerror}); pick another with --port") from None
