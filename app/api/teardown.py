"""Closing a connection in stages when the client may still be sending its request (RFC 9112 §9.6).

The service answers some requests before their body is in: 408 when the body is too slow, 413 when it
is too large. uvicorn then closes the socket at once, and if any of the client's bytes are still
arriving or unread at that moment, the kernel resets the connection instead of ending it. A client
whose stack drops received data on a reset never sees the answer; even on Linux it sees "connection
reset" where it should see an orderly end after a 408 it can act on. The CI run of the slow-client test
met exactly this: the 408 arrived, then a reset.

The remedy is the one RFC 9112 §9.6 describes: after the last byte of the answer, close only the
write side (FIN), keep reading and discarding what the client still sends until it closes its side,
and close fully then, or after ``LINGER_S`` at the latest. Connections whose request was read in full
close at once, as before, and so does a TLS connection (it cannot close one side only).
"""

from __future__ import annotations

import asyncio
from typing import Any

from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

__all__ = ["LINGER_S", "StagedCloseProtocol"]

LINGER_S = 2.0  # enough for the client's stack to take the answer and its FIN; bounds a hostile client


class _StagedClose:
    """The connection's transport as uvicorn sees it, with a ``close`` that lingers when it must."""

    def __init__(self, transport: asyncio.Transport, protocol: StagedCloseProtocol) -> None:
        self._transport = transport
        self._protocol = protocol
        self._closing = False

    def close(self) -> None:
        if self._closing:
            return
        self._closing = True
        transport = self._transport
        lingering_helps = self._protocol.body_unread() and not transport.is_closing()
        if not (lingering_helps and transport.can_write_eof()):
            transport.close()
            return
        transport.write_eof()
        self._protocol.discarding = True
        transport.resume_reading()  # flow control may have paused it: the client's FIN must be seen
        # abort, not close: close would wait for the answer to be flushed, for ever if the client
        # reads nothing, and the linger is the most a client gets
        self._protocol.linger = asyncio.get_running_loop().call_later(LINGER_S, transport.abort)

    def is_closing(self) -> bool:
        return self._closing or self._transport.is_closing()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._transport, name)


class StagedCloseProtocol(HttpToolsProtocol):
    """uvicorn's httptools protocol whose connections end in stages (see the module's docstring)."""

    discarding = False
    linger: asyncio.TimerHandle | None = None

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self.transport = _StagedClose(transport, self)  # type: ignore[assignment]

    def body_unread(self) -> bool:
        """Whether the current request was answered in full before its body had all come in: the
        client may still be sending. Any other close (a request that could not be parsed, an
        application that failed before its answer was complete) happens at once, as uvicorn does it,
        so that the application sees the disconnect and sends nothing after the FIN."""
        cycle = self.cycle
        return cycle is not None and cycle.response_complete and cycle.more_body

    def data_received(self, data: bytes) -> None:
        if not self.discarding:  # the rest of a request already answered: nothing to parse
            super().data_received(data)

    def eof_received(self) -> None:
        # returning None lets asyncio close the transport: the client is done, and so is the service
        if self.linger is not None:
            self.linger.cancel()

    def connection_lost(self, exc: Exception | None) -> None:
        if self.linger is not None:
            self.linger.cancel()
        super().connection_lost(exc)
