"""A worker runs at most ``compute_slots`` caging computations at once; the others wait their turn,
and reads are not held behind them."""

from __future__ import annotations

import threading
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import pytest

from app.api.routes import cages
from app.pipeline import run_cage
from tests.api.conftest import RECTANGLE, MakeClient

HOLD_S = 0.3


class Recorder:
    """Stands in for run_cage: holds each call ``HOLD_S`` and records how many overlapped."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.running = 0
        self.most = 0
        self.real = run_cage

    def __call__(self, *args: Any) -> Any:
        with self.lock:
            self.running += 1
            self.most = max(self.most, self.running)
        try:
            time.sleep(HOLD_S)
            return self.real(*args)
        finally:
            with self.lock:
                self.running -= 1


@pytest.mark.parametrize("slots", [1, 3])
def test_computations_overlap_up_to_the_slots(
    slots: int, make_client: MakeClient, monkeypatch: pytest.MonkeyPatch
) -> None:
    recorder = Recorder()
    monkeypatch.setattr(cages, "run_cage", recorder)
    client = make_client(compute_slots=slots)

    def post(_: int) -> int:
        status: int = client.post(
            "/v1/cages", json={"polygon_mm": RECTANGLE, "method": "analytic"}
        ).status_code
        return status

    with ThreadPoolExecutor(4) as pool:
        assert list(pool.map(post, range(4))) == [200] * 4
    assert recorder.most == slots


def test_reads_are_answered_while_the_slot_is_taken(
    make_client: MakeClient, monkeypatch: pytest.MonkeyPatch
) -> None:
    recorder = Recorder()
    monkeypatch.setattr(cages, "run_cage", recorder)
    client = make_client(compute_slots=1)
    with ThreadPoolExecutor(3) as pool:
        busy = [
            pool.submit(client.post, "/v1/cages", json={"polygon_mm": RECTANGLE, "method": "analytic"})
            for _ in range(2)
        ]
        time.sleep(HOLD_S / 3)  # the first computation holds the slot, the second waits for it
        started = time.perf_counter()
        assert client.get("/healthz").status_code == 200
        assert client.get("/v1/models").status_code == 200
        waited = time.perf_counter() - started
        assert all(f.result().status_code == 200 for f in busy)
    assert waited < HOLD_S, f"reads waited {waited:.2f} s behind the computations"
