"""An answer given before the request's body is in ends the connection in stages (app/api/teardown.py).

Against a real `cagenet serve`, clients that keep sending their body a byte a millisecond get their
408 (body too slow) or 413 (body too large) and then an orderly end of the connection (EOF), never a
reset. Without the staged close about one such client in six saw "connection reset" after its 408,
because its next byte was in the server's socket when the socket closed; CI met it in the
slow-client test. A client that keeps sending after the answer and never closes is cut off once the
linger ends.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Iterator
from dataclasses import dataclass

import pytest

from app.api.teardown import LINGER_S
from tests.live import LiveServer, live_server

BODY_TIMEOUT_S = 1.0
MAX_REQUEST_BYTES = 20_000
GAP_S = 0.001  # between the bytes of a dribbling body: one is nearly always on its way at the answer
CLIENTS = 12

MULTIPART_HEAD = (
    b"POST /v1/cages HTTP/1.1\r\nHost: x\r\nContent-Type: multipart/form-data; boundary=cut\r\n"
    b"Content-Length: 15000\r\n\r\n"  # under the limit: the body is slow, not large
    b'--cut\r\nContent-Disposition: form-data; name="image"; filename="p.png"\r\n'
    b"Content-Type: image/png\r\n\r\n\x89PNG\r\n\x1a\n"
)
CHUNKED_JSON_HEAD = (
    b"POST /v1/cages HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
    b"Transfer-Encoding: chunked\r\n\r\n"
)
FRAME = b"400\r\n" + b" " * 0x400 + b"\r\n"  # 1 KiB of a chunked JSON body's whitespace


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    env = {"CAGENET_BODY_TIMEOUT_S": str(BODY_TIMEOUT_S), "CAGENET_MAX_REQUEST_BYTES": str(MAX_REQUEST_BYTES)}
    with live_server(tmp_path_factory.mktemp("teardown"), env=env) as server:
        yield server


@dataclass
class Ending:
    status: int | None
    ended_by: str  # "EOF", "reset", or "open" when the server had not ended it by the time limit
    cut_off_after_s: float | None  # from the answer to the first write the server refused


async def keep_sending(port: int, head: bytes, piece: bytes, close_on_eof: bool, watch_s: float) -> Ending:
    """Send ``head``, then ``piece`` every GAP_S, reading all the while; stop at the end of the
    answer when ``close_on_eof``, else once a write is refused; at the latest after ``watch_s``."""
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    writer.write(head)
    reply = b""
    answered_at: float | None = None

    async def read() -> str:
        nonlocal reply, answered_at
        try:
            while data := await reader.read(65536):
                answered_at = answered_at or time.monotonic()
                reply += data
            return "EOF"
        except ConnectionResetError:
            return "reset"

    reading = asyncio.create_task(read())
    cut_off_at = None
    started = time.monotonic()
    while time.monotonic() - started < watch_s and not (close_on_eof and reading.done()):
        try:
            writer.write(piece)
            await writer.drain()
        except ConnectionError:
            cut_off_at = time.monotonic()
            break
        await asyncio.sleep(GAP_S)
    await asyncio.wait({reading}, timeout=1.0)
    ended_by = reading.result() if reading.done() else "open"
    reading.cancel()
    writer.close()
    first = reply.split(b"\r\n", 1)[0].split()
    status = int(first[1]) if len(first) > 1 and first[1].isdigit() else None
    after = None if cut_off_at is None or answered_at is None else cut_off_at - answered_at
    return Ending(status, ended_by, after)


def port_of(server: LiveServer) -> int:
    return int(server.url.rsplit(":", 1)[1])


async def many(port: int, head: bytes, piece: bytes) -> list[Ending]:
    return await asyncio.gather(
        *(keep_sending(port, head, piece, close_on_eof=True, watch_s=10.0) for _ in range(CLIENTS))
    )


def test_a_body_too_slow_gets_its_408_and_an_orderly_end(live: LiveServer) -> None:
    endings = asyncio.run(many(port_of(live), MULTIPART_HEAD, b" "))
    print("\nslow multipart bodies:", sorted((e.status, e.ended_by) for e in endings))
    assert [e.status for e in endings] == [408] * CLIENTS
    assert [e.ended_by for e in endings] == ["EOF"] * CLIENTS


def test_a_body_too_large_gets_its_413_and_an_orderly_end(live: LiveServer) -> None:
    endings = asyncio.run(many(port_of(live), CHUNKED_JSON_HEAD, FRAME))
    print("\nendless chunked bodies:", sorted((e.status, e.ended_by) for e in endings))
    assert [e.status for e in endings] == [413] * CLIENTS
    assert [e.ended_by for e in endings] == ["EOF"] * CLIENTS


def test_a_client_that_sends_on_and_never_closes_is_cut_off_after_the_linger(live: LiveServer) -> None:
    ending = asyncio.run(
        keep_sending(port_of(live), MULTIPART_HEAD, b" ", close_on_eof=False, watch_s=LINGER_S + 8.0)
    )
    assert ending.status == 408 and ending.ended_by == "EOF", ending
    assert ending.cut_off_after_s is not None, "the server still read on after its linger"
    print(f"\nsent on after the 408 and its EOF: cut off {ending.cut_off_after_s:.2f} s later")
    assert 0.8 * LINGER_S < ending.cut_off_after_s < LINGER_S + 2.0, ending


def test_a_request_read_in_full_closes_at_once(live: LiveServer) -> None:
    """No linger where the client has sent everything: after ``Connection: close`` the socket is
    closed for good at once, so a byte sent after the EOF is refused (a lingering server would read
    and drop it for LINGER_S)."""

    async def ask() -> tuple[bytes, float]:
        reader, writer = await asyncio.open_connection("127.0.0.1", port_of(live))
        writer.write(b"GET /healthz HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n")
        reply = await reader.read()  # to EOF
        eof = time.monotonic()
        try:
            while time.monotonic() - eof < LINGER_S + 1.0:
                writer.write(b"x")
                await writer.drain()
                await asyncio.sleep(0.01)
        except ConnectionError:
            pass
        writer.close()
        return reply, time.monotonic() - eof

    reply, refused_after = asyncio.run(ask())
    assert reply.startswith(b"HTTP/1.1 200")
    assert refused_after < 0.5 * LINGER_S, f"bytes after the answer were taken for {refused_after:.2f} s"
