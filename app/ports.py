"""A loopback port check shared by the service and the live viewer."""

from __future__ import annotations

import errno
import socket

from app.errors import InvalidInputError

__all__ = ["PortInUseError", "check_port_free"]


class PortInUseError(InvalidInputError):
    """The configured port is taken: said plainly rather than moved to another port."""


def check_port_free(host: str, port: int, *, what: str, hint: str) -> None:
    """Raise PortInUseError when ``host:port`` cannot be bound.

    uvicorn would log a busy port and exit after its workers started, and viser would silently take
    the next free port (a robot cell's bookmark would then show nothing); both are worse than one
    clear line before anything starts. ``what`` names the server, ``hint`` says how to pick another.
    """
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind((host, port))
        except OSError as error:
            if error.errno == errno.EADDRINUSE:
                raise PortInUseError(f"{what} port {port} on {host} is in use: {hint}") from None
            raise PortInUseError(f"cannot bind the {what} to {host}:{port}: {error.strerror}") from None
