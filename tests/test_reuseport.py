"""Each worker of a multi-worker service listens on a socket of its own on the one port (SO_REUSEPORT)."""

from __future__ import annotations

import pickle
import socket
from multiprocessing.reduction import ForkingPickler
from pathlib import Path

import pytest

from app.cli.reuseport import PortShare, bind_shared_port, reuseport_available
from tests.live import live_server, on_the_same_worker

pytestmark = pytest.mark.skipif(not reuseport_available(), reason="this system has no SO_REUSEPORT")


def _refused(port: int) -> bool:
    try:
        socket.create_connection(("127.0.0.1", port), timeout=2).close()
    except ConnectionRefusedError:
        return True
    return False


def test_the_supervisors_socket_holds_the_port_without_taking_connections() -> None:
    share = bind_shared_port("127.0.0.1", 0)
    try:
        assert isinstance(share, PortShare)
        port = share.getsockname()[1]
        assert port > 0
        assert _refused(port), "a bound socket that does not listen must not accept"
        # a plain bind of the port (another program) fails: the port is held
        with socket.socket() as other, pytest.raises(OSError, match="in use"):
            other.bind(("127.0.0.1", port))
    finally:
        share.close()


def test_a_worker_gets_a_socket_of_its_own_on_the_same_port() -> None:
    """uvicorn hands its sockets to each spawned worker through multiprocessing's pickler: what arrives
    is a new socket on the same address, and each of two such sockets takes connections."""
    share = bind_shared_port("127.0.0.1", 0)
    port = share.getsockname()[1]
    workers = [pickle.loads(ForkingPickler.dumps(share)) for _ in range(2)]
    try:
        for sock in workers:
            assert type(sock) is socket.socket
            assert sock.getsockname() == ("127.0.0.1", port)
            assert sock.getsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT) == 1
            assert sock.fileno() != share.fileno()
        for sock in workers:
            sock.listen(64)
            sock.setblocking(False)
        clients = [socket.create_connection(("127.0.0.1", port), timeout=2) for _ in range(32)]
        accepted = []
        for sock in workers:
            count = 0
            while True:
                try:
                    conn, _ = sock.accept()
                except BlockingIOError:
                    break
                conn.close()
                count += 1
            accepted.append(count)
        for c in clients:
            c.close()
        assert sum(accepted) == 32
        assert min(accepted) > 0, f"the kernel gave all 32 connections to one socket: {accepted}"
    finally:
        for sock in workers:
            sock.close()
        share.close()


def test_connections_opened_together_reach_both_workers(tmp_path: Path) -> None:
    """The shared socket gave a client's burst of connections to one worker; a socket each spreads
    them (16 connections all on one worker: odds of 1 in 32,768 if the kernel's hash is fair)."""
    with live_server(tmp_path, workers=2) as server:
        clients = [server.client() for _ in range(16)]
        try:
            for c in clients:
                c.health()  # each holds its kept-alive connection from here on
            same = [on_the_same_worker(clients[0], c) for c in clients[1:]]
            assert not all(same), "all 16 connections went to the first one's worker"
        finally:
            for c in clients:
                c.close()
