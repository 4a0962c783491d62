"""A real `cagenet serve` process on a loopback port, for the end-to-end and hardening suites.

Each server runs over a private copy of the shipped model store, in its own process group, and is
killed (the whole group, workers included) when its context ends, whatever the test did.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest

from app.client import CagenetClient, CagenetConnectionError
from tests.measure import children

ROOT = Path(__file__).resolve().parents[1]
# a bound, not the usual time (2-5 s): with an empty numba cache each worker's warm-up compiles the
# kernels before /readyz says ready, 47 s alone in a fresh install and more beside a running suite
START_TIMEOUT_S = 240.0

__all__ = [
    "ROOT",
    "START_TIMEOUT_S",
    "LiveServer",
    "clients_on_two_workers",
    "free_port",
    "live_server",
    "on_the_same_worker",
    "requests_served",
    "stop_group",
]


@dataclass
class LiveServer:
    url: str
    store: Path
    process: subprocess.Popen[bytes]
    log: Path

    def client(self, token: str | None = None) -> CagenetClient:
        return CagenetClient(self.url, token=token, timeout=60.0)

    def log_tail(self, lines: int = 30) -> str:
        text = self.log.read_text(errors="replace") if self.log.exists() else ""
        return "\n".join(text.splitlines()[-lines:])


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port: int = probe.getsockname()[1]
        return port


def stop_group(process: subprocess.Popen[bytes]) -> None:
    """SIGTERM to the server's process group (supervisor and workers), then SIGKILL what is left."""
    for sig, grace in ((signal.SIGTERM, 15.0), (signal.SIGKILL, 5.0)):
        try:
            os.killpg(process.pid, sig)
        except ProcessLookupError:
            break
        try:
            process.wait(grace)
        except subprocess.TimeoutExpired:
            continue
    with suppress(ProcessLookupError):  # a worker that outlived its supervisor keeps the group alive
        os.killpg(process.pid, signal.SIGKILL)
    if process.poll() is None:
        process.wait(5.0)


def cli_environment(**extra: str) -> dict[str, str]:
    """This process's environment without its CAGENET_ settings, one BLAS thread, unbuffered output."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("CAGENET_")}
    return env | {"OPENBLAS_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"} | extra


def start_cli(args: Sequence[str], env: dict[str, str], log: Path) -> subprocess.Popen[bytes]:
    """`python -m app.cli ARGS` from the repository, its output in ``log``, in a process group of its
    own (``stop_group`` ends it and its workers as one)."""
    with log.open("wb") as out:
        return subprocess.Popen(
            [sys.executable, "-m", "app.cli", *args],
            cwd=ROOT,
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
        )


def _wait_for_every_worker(url: str, deadline: float, in_a_row: int = 12) -> None:
    """Until ``in_a_row`` fresh connections in a row find /readyz ready: each worker warms up on its
    own, and the kernel spreads new connections over the workers (SO_REUSEPORT), so a run of ready
    answers on new connections has met every worker."""
    streak = 0
    while streak < in_a_row and time.monotonic() < deadline:
        try:
            ready = httpx.get(f"{url}/readyz", timeout=5.0).status_code == 200
        except httpx.TransportError:
            ready = False
        streak = streak + 1 if ready else 0
        if not ready:
            time.sleep(0.1)


@contextmanager
def live_server(
    folder: Path,
    *,
    workers: int = 1,
    token: str | None = None,
    env: dict[str, str] | None = None,
    args: Sequence[str] = (),
) -> Iterator[LiveServer]:
    """`python -m app.cli serve` over a copy of model_store, ready (/readyz) when this yields."""
    store = folder / "model_store"
    shutil.copytree(
        ROOT / "model_store",
        store,
        ignore=shutil.ignore_patterns(".results", "store.lock", ".tmp-*", ".trash-*"),
    )
    environment = cli_environment(**(env or {}))
    if token is not None:
        environment["CAGENET_API_TOKEN"] = token
    log = folder / "server.log"
    for _attempt in range(3):  # a free port can be taken between the probe and the bind
        port = free_port()
        process = start_cli(
            ["serve", "--host", "127.0.0.1", "--port", str(port), "--store", str(store)]
            + ["--workers", str(workers), "--log-level", "warning", *args],
            environment,
            log,
        )
        server = LiveServer(f"http://127.0.0.1:{port}", store, process, log)
        try:
            deadline = time.monotonic() + START_TIMEOUT_S
            with server.client() as client:
                while process.poll() is None and time.monotonic() < deadline:
                    try:
                        if client.ready()["ready"]:
                            break
                    except CagenetConnectionError:
                        pass
                    time.sleep(0.1)
            if process.poll() is not None and "in use" in server.log_tail():
                continue
            assert process.poll() is None, f"the server exited ({process.returncode}):\n{server.log_tail()}"
            if workers > 1 and time.monotonic() < deadline:
                _wait_for_every_worker(server.url, deadline)
            assert time.monotonic() < deadline, f"not ready in {START_TIMEOUT_S} s:\n{server.log_tail()}"
            yield server
            return
        finally:
            stop_group(process)
    pytest.fail(f"no free port after 3 attempts:\n{server.log_tail()}")


# ---------------------------------------------------------------------------------------------------
# several workers


def requests_served(metrics: str, route: str, method: str) -> float:
    """Requests with status 200 on ``route`` counted by the worker that answered ``metrics``."""
    total = 0.0
    for line in metrics.splitlines():
        match = re.fullmatch(r"cagenet_http_requests_total\{(.*)\} (\S+)", line)
        if match is None:
            continue
        labels = dict(re.findall(r'(\w+)="([^"]*)"', match.group(1)))
        if labels == {"route": route, "method": method, "status": "200"}:
            total += float(match.group(2))
    return total


def _health_count(client: CagenetClient) -> float:
    return requests_served(client.metrics(), "/healthz", "GET")


def on_the_same_worker(a: CagenetClient, b: CagenetClient) -> bool:
    """Whether the kept-alive connections of ``a`` and ``b`` reach one worker: a request through ``a``
    shows in the counters ``b`` reads exactly when they do."""
    before = _health_count(b)
    a.health()
    return _health_count(b) == before + 1


@contextmanager
def clients_on_two_workers(server: LiveServer) -> Iterator[tuple[CagenetClient, CagenetClient]]:
    """Two clients whose connections are held by different workers. Each client keeps one connection
    alive (uvicorn keeps an idle one 5 s) and the kernel hands a new connection to either worker, so
    a few clients are enough to find one on each."""
    opened: list[CagenetClient] = []
    try:
        first = server.client()
        opened.append(first)
        first.health()
        for _ in range(40):
            other = server.client()
            opened.append(other)
            other.health()
            if not on_the_same_worker(first, other):
                yield first, other
                return
        pytest.fail("40 connections all went to one worker: is --workers 2 in effect?")
    finally:
        for c in opened:
            c.close()


def worker_pids(server: LiveServer) -> list[int]:
    """uvicorn's worker processes: the supervisor's children started by multiprocessing's spawn (its
    resource tracker is a child too, and not a worker)."""
    found = []
    for pid in children(server.process.pid):
        try:
            command = Path(f"/proc/{pid}/cmdline").read_bytes()
        except OSError:
            continue
        if b"spawn_main" in command:
            found.append(pid)
    return sorted(found)
