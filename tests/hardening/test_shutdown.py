"""Shutdown (issue 9): SIGTERM to `cagenet serve` drains the requests in flight, then stops everything.

Each in-flight request is held open by the test itself, so that it is in flight for certain: it is
sent with ``Expect: 100-continue`` and its body only after the service has answered "100 Continue"
(uvicorn does when the application starts reading the body) and SIGTERM has been sent. It proves:

- with one worker and with two, requests in flight at SIGTERM are answered 200 in full, one of them
  only sent a second after the signal; from the moment the workers stop, new connections are refused
  (not accepted and left unanswered); the process exits 0, leaving no process behind;
- ``CAGENET_GRACEFUL_SHUTDOWN_S`` bounds the drain: a request that never finishes is given up after
  it and the process still exits 0;
- `cagenet serve --viewer` stops its viewer too (its port stops listening), and `cagenet viewer`
  stops on SIGTERM with exit 0.
"""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import time
from contextlib import suppress
from pathlib import Path

import pytest

from tests.live import ROOT, LiveServer, cli_environment, free_port, live_server, start_cli, stop_group
from tests.measure import left_behind

MUG = json.loads((ROOT / "app" / "examples" / "mug_top.json").read_text())["points"]
EXIT_BOUND_S = 20.0  # a drain of a few requests takes about a second; this is for a loaded machine


def _port(server: LiveServer) -> int:
    return int(server.url.rsplit(":", 1)[1])


class HeldRequest:
    """A POST whose headers are sent (and acknowledged with 100 Continue) before its body."""

    def __init__(self, port: int, path: str, content_type: str, body: bytes) -> None:
        self.body = body
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=30.0)
        head = (
            f"POST {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: {content_type}\r\n"
            f"Content-Length: {len(body)}\r\nExpect: 100-continue\r\nConnection: close\r\n\r\n"
        )
        self.sock.sendall(head.encode())
        interim = self.sock.recv(64)
        # the application is reading this request: it is in flight
        assert interim.startswith(b"HTTP/1.1 100 Continue\r\n\r\n"), interim

    def finish(self) -> tuple[int, bytes]:
        """Send the body; (status, body) of the answer, read until the server closes."""
        with self.sock:
            self.sock.sendall(self.body)
            reply = b""
            while chunk := self.sock.recv(65536):
                reply += chunk
        head, _, content = reply.partition(b"\r\n\r\n")
        return int(head.split()[1]), content


def json_cage(port: int, method: str) -> HeldRequest:
    body = json.dumps({"polygon_mm": MUG, "method": method}).encode()
    return HeldRequest(port, "/v1/cages", "application/json", body)


def image_cage(port: int, png: bytes, method: str) -> HeldRequest:
    boundary = "held-request"
    parts = [
        f'--{boundary}\r\nContent-Disposition: form-data; name="{name}"\r\n\r\n{value}\r\n'.encode()
        for name, value in (("mm_per_px", "0.5"), ("method", method))
    ]
    parts.append(
        f'--{boundary}\r\nContent-Disposition: form-data; name="image"; filename="mug.png"\r\n'
        "Content-Type: image/png\r\n\r\n".encode()
        + png
        + f"\r\n--{boundary}--\r\n".encode()
    )
    return HeldRequest(port, "/v1/cages", f"multipart/form-data; boundary={boundary}", b"".join(parts))


def connection_outcome(port: int) -> str:
    """What a new connection meets: "refused", "answered" (served in full), "closed" (at once, with no
    answer) or "hung" (accepted and left unanswered: its client waits for nothing)."""
    try:
        sock = socket.create_connection(("127.0.0.1", port), timeout=2.0)
    except ConnectionRefusedError:
        return "refused"
    with sock:
        try:
            sock.sendall(b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n")
            sock.settimeout(3.0)
            reply = sock.recv(64)
        except TimeoutError:
            return "hung"
        except ConnectionError:  # reset: the port closed between the accept and the answer
            return "refused"
    return "answered" if reply.startswith(b"HTTP/1.1 200") else "closed" if not reply else f"{reply!r}"


def wait_for_exit(server: LiveServer, bound_s: float) -> tuple[int, float]:
    started = time.monotonic()
    try:
        code = server.process.wait(bound_s)
    except subprocess.TimeoutExpired:
        pytest.fail(f"still running {bound_s} s after the last answer:\n{server.log_tail()}")
    return code, time.monotonic() - started


def listening(port: int) -> bool:
    with socket.socket() as probe:
        return probe.connect_ex(("127.0.0.1", port)) == 0


@pytest.mark.parametrize("workers", [1, 2])
def test_sigterm_drains_requests_in_flight(tmp_path: Path, workers: int) -> None:
    from app.knowledge import render_view

    png = render_view(MUG, mm_per_px=0.5, angle_rad=0.7, seed=3).png
    with live_server(tmp_path, workers=workers) as server:
        port = _port(server)
        held = [json_cage(port, "analytic"), image_cage(port, png, "both")]
        signalled = time.monotonic()
        server.process.send_signal(signal.SIGTERM)  # to the service's process, as docker stop does
        first_status, first_body = held[0].finish()

        # the supervisor passes SIGTERM on within half a second; until then connections are served
        outcomes: list[str] = []
        while time.monotonic() - signalled < 5.0 and outcomes[-1:] != ["refused"]:
            outcomes.append(connection_outcome(port))
            time.sleep(0.1)
        time.sleep(max(0.0, signalled + 1.0 - time.monotonic()))  # the second one a second late
        second_status, second_body = held[1].finish()
        code, exit_s = wait_for_exit(server, EXIT_BOUND_S)
        left = left_behind(server.process.pid)
        log = server.log_tail()

    print(
        f"\n{workers} worker(s): exit {code} {exit_s:.1f} s after the last answer; new connections "
        f"after SIGTERM: {outcomes}"
    )
    assert first_status == 200 and json.loads(first_body)["caging_set"]["analytic"]["status"] == "caged"
    assert second_status == 200, second_body[:300]
    assert set(json.loads(second_body)["caging_set"]) == {"analytic", "learned"}
    assert "hung" not in outcomes, f"a connection was accepted and never answered: {outcomes}"
    assert outcomes[-1] == "refused", outcomes
    assert code == 0, log
    assert left == [], f"processes left behind: {left}"


def test_the_drain_is_bounded(tmp_path: Path) -> None:
    grace_s = 2
    with live_server(tmp_path, env={"CAGENET_GRACEFUL_SHUTDOWN_S": str(grace_s)}) as server:
        never_finished = json_cage(_port(server), "analytic")  # its body never comes
        server.process.send_signal(signal.SIGTERM)
        code, exit_s = wait_for_exit(server, EXIT_BOUND_S)
        log = server.log.read_text(errors="replace")
        reply = b""
        with never_finished.sock as sock, suppress(ConnectionError):
            sock.settimeout(5.0)
            while chunk := sock.recv(65536):
                reply += chunk

    status_line = reply.split(b"\r\n", 1)[0]
    print(f"\ngraceful shutdown {grace_s} s: exit {code} after {exit_s:.1f} s; abandoned: {status_line!r}")
    assert code == 0, log
    # it waited for the request (the body timeout, 30 s, is not what ended it), then gave up on it:
    # uvicorn cancels it and answers a plain 500 when nothing was sent yet
    assert 0.9 * grace_s <= exit_s < EXIT_BOUND_S, log
    assert "timeout graceful shutdown exceeded" in log
    assert reply == b"" or reply.startswith(b"HTTP/1.1 5"), reply[:300]


def test_sigterm_stops_the_viewer_of_serve(tmp_path: Path) -> None:
    viewer_port = free_port()
    env = {"CAGENET_VIEWER_PORT": str(viewer_port)}
    with live_server(tmp_path, env=env, args=["--viewer"]) as server:
        assert listening(viewer_port), server.log_tail()
        held = json_cage(_port(server), "analytic")
        server.process.send_signal(signal.SIGTERM)
        status, _ = held.finish()
        code, exit_s = wait_for_exit(server, EXIT_BOUND_S)
        left = left_behind(server.process.pid)
        log = server.log_tail()

    print(f"\nserve --viewer: exit {code} {exit_s:.1f} s after the last answer")
    assert status == 200
    assert code == 0, log
    assert not listening(viewer_port) and not listening(_port(server))
    assert left == [], f"processes left behind: {left}"


def test_sigterm_stops_cagenet_viewer(tmp_path: Path) -> None:
    port = free_port()
    log = tmp_path / "viewer.log"
    environment = cli_environment(CAGENET_RESULTS_DIR=str(tmp_path / "results"))
    process = start_cli(["viewer", "--port", str(port), "--store", str(tmp_path / "none")], environment, log)
    try:
        deadline = time.monotonic() + 60.0
        while not listening(port) and process.poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
        assert listening(port), log.read_text()
        process.send_signal(signal.SIGTERM)
        code = process.wait(EXIT_BOUND_S)
        left = left_behind(process.pid)
    finally:
        stop_group(process)

    assert code == 0, log.read_text()
    assert "cagenet viewer stopped" in log.read_text()
    assert not listening(port)
    assert left == [], f"processes left behind: {left}"
