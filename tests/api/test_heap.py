"""A worker hands its freed heap back (malloc_trim) when it falls idle, at most once per interval."""

from __future__ import annotations

import threading
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import pytest

from app.api.heap import HeapTrimmer, malloc_trim
from app.api.routes import cages
from app.pipeline import run_cage
from tests.api.conftest import RECTANGLE, MakeClient


class FakeTrim:
    def __init__(self) -> None:
        self.calls: list[int] = []

    def __call__(self, pad: int) -> int:
        self.calls.append(pad)
        return 1


def test_a_trim_runs_in_its_own_thread_at_most_once_per_interval() -> None:
    trim, seen = FakeTrim(), list[float]()
    trimmer = HeapTrimmer(0.3, trim=trim, observe=seen.append)
    first = trimmer.when_idle()  # idle for ever: at once
    assert first is not None and first is not threading.current_thread()
    first.join()
    assert trim.calls == [0] and len(seen) == 1 and seen[0] >= 0
    # idle again within the interval: the trim waits for the interval's end
    started = time.monotonic()
    second = trimmer.when_idle()
    assert second is not None
    assert trimmer.when_idle() is None, "one is scheduled already"
    second.join()
    assert time.monotonic() - started >= 0.25
    assert trimmer.trims == 2 and len(seen) == 2


def test_a_worker_busy_again_when_the_interval_ends_is_not_trimmed() -> None:
    trim = FakeTrim()
    trimmer = HeapTrimmer(0.2, trim=trim)
    first = trimmer.when_idle()
    assert first is not None
    first.join()
    later = trimmer.when_idle(idle_for=lambda: None)
    assert later is not None
    later.join()
    assert trim.calls == [0], "busy: no trim"
    again = trimmer.when_idle()  # the next idle moment schedules anew
    assert again is not None
    again.join()
    assert trim.calls == [0, 0]


def test_a_steady_stream_of_requests_is_not_trimmed_until_it_stops() -> None:
    """One request after another leaves the worker idle for moments only: the trim waits for a whole
    interval of idleness, counted from the last computation's end."""
    trim = FakeTrim()
    trimmer = HeapTrimmer(0.2, trim=trim)
    idle_since = [time.monotonic()]
    trimmed_at: list[float] = []
    trimmer._observe = lambda _: trimmed_at.append(time.monotonic())
    waiting = trimmer.when_idle(lambda: time.monotonic() - idle_since[0])
    assert waiting is not None
    for _ in range(5):  # a request every 0.1 s, each over at once
        time.sleep(0.1)
        idle_since[0] = time.monotonic()
        assert trimmer.when_idle(lambda: time.monotonic() - idle_since[0]) is None, "still scheduled"
        assert trim.calls == []
    waiting.join()
    assert trim.calls == [0]
    assert trimmed_at[0] - idle_since[0] >= 0.2


def test_off_when_the_interval_is_zero_or_the_c_library_has_no_trim() -> None:
    trim = FakeTrim()
    assert HeapTrimmer(0.0, trim=trim).when_idle() is None
    assert trim.calls == []
    no_trim = HeapTrimmer(1.0, trim=None)
    no_trim._trim = None  # as on musl or macOS
    assert not no_trim.enabled and no_trim.when_idle() is None


def test_glibc_has_malloc_trim() -> None:
    trim = malloc_trim()
    if trim is None:
        pytest.skip("this C library has no malloc_trim (not glibc)")
    assert trim(0) in (0, 1)  # 1: memory was released


def test_the_worker_trims_only_once_no_computation_runs_or_waits(
    make_client: MakeClient, monkeypatch: pytest.MonkeyPatch
) -> None:
    idle_at: list[int] = []

    def held(*args: Any) -> Any:
        time.sleep(0.3)  # the three overlap: one runs, two wait for the slot
        return run_cage(*args)

    monkeypatch.setattr(cages, "run_cage", held)
    client = make_client(compute_slots=1)
    state = client.app.state.cagenet  # type: ignore[attr-defined]

    def when_idle(idle_for: Any) -> None:
        idle_at.append(state._computing)
        assert idle_for() is not None and idle_for() >= 0

    monkeypatch.setattr(state.heap, "when_idle", when_idle)
    body = {"polygon_mm": RECTANGLE, "method": "analytic"}
    with ThreadPoolExecutor(3) as pool:
        answers = [pool.submit(client.post, "/v1/cages", json=body) for _ in range(3)]
        assert all(a.result().status_code == 200 for a in answers)
    assert idle_at == [0], f"one trim, after the last of three computations: {idle_at}"
    assert client.get("/healthz").status_code == 200
    assert idle_at == [0], "a read is no computation"


def test_the_trims_are_in_the_metrics(make_client: MakeClient) -> None:
    client = make_client(heap_trim_interval_s=0.001)
    state = client.app.state.cagenet  # type: ignore[attr-defined]
    if not state.heap.enabled:
        pytest.skip("this C library has no malloc_trim (not glibc)")
    assert client.post("/v1/cages", json={"polygon_mm": RECTANGLE, "method": "analytic"}).status_code == 200
    deadline = time.monotonic() + 5
    while state.heap.trims == 0 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert "cagenet_heap_trim_seconds_count 1.0" in client.get("/metrics").text


# a fresh process that frees a 48 MB block and prints how much free memory its heap then holds
# (glibc's mallinfo2); argv[1] says whether to call keep_freed_heap first
_FREE_AND_LOOK = """
import ctypes, sys
import numpy as np
from app.api.heap import keep_freed_heap
applied = keep_freed_heap() if sys.argv[1] == "keep" else {}
class MallInfo2(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in
                "arena ordblks smblks hblks hblkhd usmblks fsmblks uordblks fordblks keepcost".split()]
mallinfo2 = ctypes.CDLL("libc.so.6").mallinfo2
mallinfo2.restype = MallInfo2
block = np.ones(6 << 20)
block.sum()
del block
print(",".join(sorted(applied)), mallinfo2().fordblks)
"""


def _free_heap_after_a_large_free(mode: str, **env: str) -> tuple[str, int]:
    import os
    import subprocess
    import sys

    environment = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")} | env
    out = subprocess.run(
        [sys.executable, "-c", _FREE_AND_LOOK, mode],
        env=environment,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    return (out[0] if len(out) == 2 else ""), int(out[-1])


glibc_only = pytest.mark.skipif(malloc_trim() is None, reason="not glibc: no mallopt thresholds to set")


@glibc_only
def test_a_freed_block_stays_in_the_heap_for_the_next_request() -> None:
    """48 MB, over glibc's largest moving mmap threshold (32 MiB): by default it is a mapping of its
    own, unmapped when freed, and the next request would fault all of it in again; kept, it stays."""
    applied, kept = _free_heap_after_a_large_free("keep")
    assert applied == "MALLOC_MMAP_THRESHOLD_,MALLOC_TRIM_THRESHOLD_"
    assert kept >= 48 << 20, f"only {kept} bytes free in the heap after freeing 48 MB"
    _, default = _free_heap_after_a_large_free("default")
    assert default < 8 << 20, f"glibc's defaults kept {default} bytes: the test shows nothing"


@glibc_only
def test_thresholds_the_operator_set_are_left_alone() -> None:
    applied, kept = _free_heap_after_a_large_free("keep", MALLOC_MMAP_THRESHOLD_=str(1 << 20))
    assert applied == "MALLOC_TRIM_THRESHOLD_"
    assert kept < 8 << 20, "the operator's 1 MiB threshold hands the block back"


@pytest.mark.parametrize(("interval", "kept"), [(1.0, True), (0.0, False)])
def test_a_worker_keeps_freed_heap_only_when_it_trims(
    make_client: MakeClient, monkeypatch: pytest.MonkeyPatch, interval: float, kept: bool
) -> None:
    from app.api import app as app_module

    calls: list[str] = []

    def recorded() -> dict[str, int]:
        calls.append("kept")
        return {}

    monkeypatch.setattr(app_module, "keep_freed_heap", recorded)
    make_client(heap_trim_interval_s=interval)
    assert calls == (["kept"] if kept else [])
