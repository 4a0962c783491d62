"""One port for several worker processes, each listening on a socket of its own (``SO_REUSEPORT``).

uvicorn's supervisor binds one listening socket and hands it to every worker, and each worker's event
loop accepts whatever connections are waiting, in one go. A client that opens a few connections at
once (a controller with requests in flight, a load balancer's pool) then has them all taken by one
worker while the other sits idle: in ``bench/bench_api.py``'s `both` cell at concurrency 8 against
two workers, one worker used 4.9-5.5 s of CPU and the other 0.01 s in each of four rounds, and the
throughput was one worker's. With a socket per worker bound with ``SO_REUSEPORT``, the kernel picks
the listening socket for each new connection by a hash of its addresses, so connections spread
over the workers whatever their loops are doing.

The supervisor keeps one socket bound to the port but never listening: it holds the port (and gives
it its number when port 0 asks for any) and receives no connection. uvicorn passes its sockets to
each worker it spawns by pickling them; this one pickles into a fresh socket bound to the same
address with ``SO_REUSEPORT``, which the worker then listens on. A worker that dies takes its socket
with it, the kernel stops sending connections there, and its replacement binds a new one.
"""

from __future__ import annotations

import logging
import socket
from typing import Any, TypeVar

__all__ = ["PortShare", "bind_shared_port", "reuseport_available"]

logger = logging.getLogger("uvicorn.error")
_Socket = TypeVar("_Socket", bound=socket.socket)


def reuseport_available() -> bool:
    return hasattr(socket, "SO_REUSEPORT")


def _bound(kind: type[_Socket], family: int, host: str, port: int) -> _Socket:
    """A ``kind`` socket bound to (host, port) with SO_REUSEPORT."""
    sock = kind(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        sock.bind((host, port))
    except OSError:
        sock.close()
        raise
    return sock


def _reuseport_socket(family: int, host: str, port: int) -> socket.socket:
    """What a worker listens on: a socket of its own on the shared address."""
    sock = _bound(socket.socket, family, host, port)
    sock.set_inheritable(True)
    return sock


class PortShare(socket.socket):
    """The supervisor's socket: bound with SO_REUSEPORT, never listening; pickled (to a worker) it
    becomes a new socket of the worker's own on the same address."""

    def __reduce_ex__(self, protocol: Any) -> tuple[Any, tuple[int, str, int]]:
        host, port = self.getsockname()[:2]
        return _reuseport_socket, (int(self.family), host, port)


def bind_shared_port(host: str, port: int, *, scheme: str = "http") -> PortShare:
    """Bind the port for the workers, and log where the service runs as uvicorn does."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = _bound(PortShare, family, host, port)
    shown = f"[{host}]" if family == socket.AF_INET6 else host
    logger.info(
        "Uvicorn running on %s://%s:%d (Press CTRL+C to quit); each worker listens on its own socket "
        "(SO_REUSEPORT)",
        scheme,
        shown,
        sock.getsockname()[1],
    )
    return sock
