"""Store faults as the service meets them (issue 9), on a real ``cagenet serve`` with two workers.

tests/store proves the store on its own: kill -9 at every step and at 50 random points of saves,
promotions and deletions (test_crash), two processes saving and promoting at once with no version
lost or mixed (test_concurrency), every kind of damage refused (test_integrity). This file proves what
the service makes of the same faults:

- A default damaged after its promotion (a flipped byte in arrays.npz; separately, a hand-edited
  manifest.json) is refused: GET of that version is a 503 ``corrupt-model`` problem naming the file
  and the damage, predictions asking for it are refused the same way, a promotion of it is a 409.
  Both workers keep serving the previous default (each answers with ``model_version`` v0001, also
  one that had served no prediction before: it verified the default it started with) and
  ``/readyz`` on each says which default is refused and why, without a server path. The damaged
  files and the pointer are left byte-for-byte as they were.
- A damaged default pointer file is refused the same way (here in-process: nothing about it needs
  a second worker).
- A worker killed with SIGKILL while promotions run through the API, again and again: after every
  kill the pointer names a version that loads in full, no version folder is partial, the replaced
  worker serves, and the next promotion cleans what the killed one left.
"""

from __future__ import annotations

import http.client
import os
import random
import re
import shutil
import signal
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path

import httpx
import pytest
from fastapi.testclient import TestClient

from app.api import Settings, create_app
from app.client import CagenetAPIError, CagenetClient
from app.store import ModelStore
from tests.api.conftest import GRID
from tests.live import ROOT, LiveServer, clients_on_two_workers, live_server

TOKEN = "store-faults-token-31"
SHIPPED = "v0001"
SQUARE = [[0.0, 0.0], [40.0, 0.0], [40.0, 40.0], [0.0, 40.0]]
KILLS = 5
RESPAWN_TIMEOUT_S = 60.0


def flip_a_byte(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01
    path.write_bytes(bytes(data))


def edit_created_at(path: Path) -> None:
    """A hand edit of one value that leaves the manifest valid JSON: its seal no longer matches."""
    text = path.read_text()
    edited = re.sub(r'("created_at": ")\d{4}', r"\g<1>1999", text, count=1)
    assert edited != text
    path.write_text(edited)


DAMAGES: dict[str, tuple[str, Callable[[Path], None], str]] = {
    "flipped-byte-in-arrays": ("arrays.npz", flip_a_byte, "sha256 is"),
    "edited-manifest": ("manifest.json", edit_created_at, "manifest_sha256 is"),
}


def copy_of_the_shipped_version(server: LiveServer) -> str:
    """A new version saved through the store API, sealed like any trained one. Its arrays are the
    shipped ones: training a version takes minutes and would prove nothing more here."""
    store = ModelStore(server.store)
    shipped = store.load(SHIPPED)
    return store.save(dict(shipped.arrays), shipped.metadata)


def snapshot(paths: list[Path]) -> dict[Path, bytes]:
    return {path: path.read_bytes() for path in paths}


@pytest.mark.parametrize("damage", list(DAMAGES))
def test_a_damaged_default_is_refused_and_every_worker_serves_the_previous_one(
    tmp_path: Path, damage: str
) -> None:
    file_name, spoil, reason = DAMAGES[damage]
    with live_server(tmp_path, workers=2, token=TOKEN) as server:
        # /readyz answered from one worker; the other may still be starting. A worker falls back on
        # the default it verified when it started, so both must have started on the shipped one
        # before it changes (a worker that starts after the promotion verifies the new version,
        # and has nothing older to fall back on once that is damaged: a CI run showed it).
        with on_both_workers(server):
            pass
        version = copy_of_the_shipped_version(server)
        with server.client(token=TOKEN) as writer:
            assert writer.promote(version)["is_default"]
        folder = server.store / "versions" / version
        spoil(folder / file_name)
        untouched = snapshot([folder / "arrays.npz", folder / "manifest.json", server.store / "default"])

        with on_both_workers(server) as workers:
            for client in workers:
                # each worker: this request is the first prediction it makes since the damage
                doc = client.cage_polygon(SQUARE, method="learned")
                assert doc["model_version"] == SHIPPED
                ready = client.ready()
                assert ready["ready"] and ready["model_version"] == SHIPPED
                assert f"default {version} refused" in ready["detail"], ready
                assert f"{file_name}: {reason}" in ready["detail"], ready
                assert str(tmp_path) not in ready["detail"], "a server path on /readyz"
                with pytest.raises(CagenetAPIError) as asked:
                    client.cage_polygon(SQUARE, method="learned", model_version=version)
                assert (asked.value.status, asked.value.slug) == (503, "corrupt-model")

        with httpx.Client(base_url=server.url, timeout=60) as http:
            shown = http.get(f"/v1/models/{version}")
            assert shown.status_code == 503, shown.text
            assert shown.headers["content-type"].startswith("application/problem+json")
            problem = shown.json()
            assert problem["type"] == "urn:cagenet:problem:corrupt-model"
            assert (problem["version"], problem["file"]) == (version, file_name)
            assert reason in problem["reason"] and f"{file_name}: {reason}" in problem["detail"]
            assert str(tmp_path) not in shown.text, "a server path in the problem"
            listing = http.get("/v1/models").json()
            assert listing["default"] == version, "the pointer is the operator's to change, not the service's"
            promoted = http.post(
                f"/v1/models/{version}/default", headers={"Authorization": f"Bearer {TOKEN}"}
            )
            assert promoted.status_code == 409 and promoted.json()["file"] == file_name
            assert str(tmp_path) not in promoted.text

        assert snapshot(list(untouched)) == untouched, "the service rewrote a damaged file or the pointer"

        # the operator's way out: promote a good version; every worker takes it at once
        with server.client(token=TOKEN) as writer:
            writer.promote(SHIPPED)
        with on_both_workers(server) as workers:
            for client in workers:
                assert client.ready()["detail"] == "default model loaded"
                assert client.cage_polygon(SQUARE, method="learned")["model_version"] == SHIPPED


def test_a_damaged_pointer_is_refused_and_the_last_good_default_served(tmp_path: Path) -> None:
    store = tmp_path / "model_store"
    shutil.copytree(ROOT / "model_store", store)
    settings = Settings(store=store, grid=GRID, results_dir=tmp_path / "results")
    with TestClient(create_app(settings), raise_server_exceptions=False) as client:
        (store / "default").write_bytes(b"v0001/../../etc\n")
        cage = client.post("/v1/cages", json={"polygon_mm": SQUARE, "method": "learned"})
        assert cage.status_code == 200 and cage.json()["model_version"] == SHIPPED
        ready = client.get("/readyz").json()
        assert ready["ready"] and ready["model_version"] == SHIPPED
        assert ready["detail"].startswith(
            "the default pointer refused (the default pointer <store>/default holds"
        )
        assert str(tmp_path) not in ready["detail"]
    assert (store / "default").read_bytes() == b"v0001/../../etc\n"


# ---------------------------------------------------------------------------------------------------
# SIGKILL while promoting


def serving_workers(server: LiveServer) -> set[int]:
    """uvicorn's worker processes (the supervisor's children started by multiprocessing's spawn) that
    have built the application: uvicorn logs "Started server process [pid]" then, and accepts
    connections a moment later. Needs the server's log at level info."""
    started = {int(pid) for pid in re.findall(r"Started server process \[(\d+)\]", server.log.read_text())}
    found = set()
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) not in started:
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
            cmdline = Path(f"/proc/{entry}/cmdline").read_bytes()
        except OSError:
            continue  # exited while listing
        if int(stat.rsplit(")", 1)[1].split()[1]) == server.process.pid and b"spawn_main" in cmdline:
            found.add(int(entry))
    return found


def wait_for_two_serving(server: LiveServer, besides: frozenset[int] = frozenset()) -> set[int]:
    """Wait until two workers (none of ``besides``) serve; their pids."""
    deadline = time.monotonic() + RESPAWN_TIMEOUT_S
    while len(workers := serving_workers(server) - besides) < 2:
        assert time.monotonic() < deadline, f"not two workers serving: {workers}\n{server.log_tail()}"
        time.sleep(0.05)
    return workers


@contextmanager
def on_both_workers(server: LiveServer) -> Iterator[tuple[CagenetClient, CagenetClient]]:
    """clients_on_two_workers, retried while a worker is still starting: it accepts nothing until its
    application is built, so meanwhile every connection goes to the other."""
    deadline = time.monotonic() + RESPAWN_TIMEOUT_S
    while True:
        stack = ExitStack()
        try:
            pair = stack.enter_context(clients_on_two_workers(server))
            break
        except pytest.fail.Exception:
            assert time.monotonic() < deadline, "one of the two workers never answered"
            time.sleep(0.5)
    with stack:
        yield pair


class Promoter(threading.Thread):
    """Promotes v0001 and the other version in turn through the API until stopped, each request on a
    new connection so that it reaches either worker; counts what came back. http.client, not httpx:
    an httpx client costs ~50 ms to make (its TLS context), time in which no promotion would be in
    flight for a kill to cut."""

    def __init__(self, server: LiveServer, versions: tuple[str, str]) -> None:
        super().__init__(daemon=True)
        self.port = int(server.url.rsplit(":", 1)[1])
        self.versions = versions
        self.stop = threading.Event()
        self.outcomes: Counter[str] = Counter()

    def run(self) -> None:
        headers = {"Authorization": f"Bearer {TOKEN}", "Content-Length": "0"}
        turn = 0
        while not self.stop.is_set():
            turn += 1
            connection = http.client.HTTPConnection("127.0.0.1", self.port, timeout=30)
            try:
                connection.request("POST", f"/v1/models/{self.versions[turn % 2]}/default", headers=headers)
                status = connection.getresponse().status
            except (http.client.RemoteDisconnected, ConnectionResetError, BrokenPipeError):
                self.outcomes["cut by a kill"] += 1  # the worker died with the request in hand
                continue
            except OSError:
                self.outcomes["no connection"] += 1
                time.sleep(0.01)
                continue
            finally:
                connection.close()
            self.outcomes[str(status)] += 1


def test_sigkill_of_a_worker_while_promoting_leaves_a_loadable_default(tmp_path: Path) -> None:
    rng = random.Random(9)
    with live_server(tmp_path, workers=2, token=TOKEN, args=["--log-level", "info"]) as server:
        other = copy_of_the_shipped_version(server)
        store = ModelStore(server.store)
        promoters = [Promoter(server, (SHIPPED, other)) for _ in range(3)]
        for promoter in promoters:
            promoter.start()
        pointers: Counter[str] = Counter()
        left_a_temporary = 0
        try:
            for _ in range(KILLS):
                workers = wait_for_two_serving(server)
                time.sleep(rng.uniform(0.05, 0.4))  # promotions under way on both workers
                victim = rng.choice(sorted(workers))
                os.kill(victim, signal.SIGKILL)
                # what the killed worker left: a pointer that names a version loading in full
                pointers[store.load(None).version] += 1
                left_a_temporary += any(p.name.startswith(".default") for p in server.store.iterdir())
                wait_for_two_serving(server, besides=frozenset({victim}))
        finally:
            for promoter in promoters:
                promoter.stop.set()
            for promoter in promoters:
                promoter.join(60)
        outcomes = sum((p.outcomes for p in promoters), Counter[str]())
        assert outcomes["200"] > 0 and outcomes["cut by a kill"] > 0, outcomes
        assert set(outcomes) <= {"200", "cut by a kill", "no connection"}, outcomes

        assert {info.version: info.valid for info in store.versions(deep=True)} == {
            SHIPPED: True,
            other: True,
        }
        names = sorted(p.name for p in (server.store / "versions").iterdir() if not p.name.startswith("."))
        assert names == [SHIPPED, other], "a partial version folder"
        with CagenetClient(server.url, token=TOKEN, timeout=60) as writer:
            assert writer.promote(other)["is_default"]
        leftovers = [p.name for p in server.store.iterdir() if p.name.startswith(".default")]
        assert leftovers == [], "a killed promotion's temporary pointer outlived the next promotion"
        with on_both_workers(server) as both:
            for client in both:
                assert client.cage_polygon(SQUARE, method="learned")["model_version"] == other
        print(
            f"{KILLS} kills: pointer after each {dict(pointers)}, {left_a_temporary} left a temporary "
            f"pointer; promotions {dict(outcomes)}"
        )
