"""Handing a worker's freed heap back to the system now and then (glibc's ``malloc_trim``).

glibc returns freed memory to the system only from the top of an arena (or whole mappings, for
blocks over the mmap threshold): what a burst of concurrent requests freed in the middle of an arena
stays resident. In one worker after a burst at concurrency 8, 66 MB of its 371 MB were such free
memory, which ``malloc_trim(0)`` gave back at once (measured by calling it from gdb). A trim walks
the arenas (a few ms), so it runs when the worker falls idle, in a thread of its own.
Elsewhere than glibc (musl, macOS) there is no ``malloc_trim`` and nothing is done.

Since the trims give freed memory back, a worker need not give it back on every ``free``: with the
trimmer on, ``keep_freed_heap`` sets glibc's mmap threshold to 64 MiB and its trim threshold to
1 GiB. glibc's defaults (a threshold that starts at 128 KiB and moves) and the 1 MiB threshold the
service used before both hand freed blocks back at once, so the next request faults the same pages
in again: 5,500 page faults per learned prediction and 10,400 per `both` on bench_api's image with
1 MiB. Alternating the two policies request by request in one process, one thread: learned 39.4 ->
31.4 ms, `both` 84.9 -> 79.2 ms (medians of 28). Two workers, `both` at concurrency 8: 96 against
120 ms of worker CPU per answer, 18.9 against 15.9 req/s (medians of 4 rounds, alternating servers).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import math
import os
import threading
import time
from collections.abc import Callable, Mapping
from functools import cache

__all__ = ["HeapTrimmer", "keep_freed_heap", "malloc_trim"]


@cache
def malloc_trim() -> Callable[[int], int] | None:
    """glibc's ``malloc_trim``, or None where the C library has none."""
    name = ctypes.util.find_library("c")
    if name is None:
        return None
    try:
        function = ctypes.CDLL(name).malloc_trim
    except (OSError, AttributeError):
        return None
    function.argtypes = [ctypes.c_size_t]
    function.restype = ctypes.c_int
    trim: Callable[[int], int] = function
    return trim


MMAP_THRESHOLD = 64 << 20  # bytes: a 9 MB g landscape or grid comes from the heap, not a fresh mapping
TRIM_THRESHOLD = 1 << 30  # bytes of free heap top kept between trims
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc's malloc.h


@cache
def _mallopt() -> Callable[[int, int], int] | None:
    name = ctypes.util.find_library("c")
    if name is None or malloc_trim() is None:  # malloc_trim tells glibc from other C libraries
        return None
    try:
        function = ctypes.CDLL(name).mallopt
    except (OSError, AttributeError):
        return None
    function.argtypes = [ctypes.c_int, ctypes.c_int]
    function.restype = ctypes.c_int
    set_option: Callable[[int, int], int] = function
    return set_option


def keep_freed_heap(environ: Mapping[str, str] = os.environ) -> dict[str, int]:
    """Keep freed memory in the process between trims (glibc's mmap and trim thresholds); returns
    the settings made. One the operator gave (``MALLOC_MMAP_THRESHOLD_``, ``MALLOC_TRIM_THRESHOLD_``,
    read by glibc when the process started) is left as it is."""
    mallopt = _mallopt()
    if mallopt is None:
        return {}
    wanted = (
        ("MALLOC_MMAP_THRESHOLD_", _M_MMAP_THRESHOLD, MMAP_THRESHOLD),
        ("MALLOC_TRIM_THRESHOLD_", _M_TRIM_THRESHOLD, TRIM_THRESHOLD),
    )
    # mallopt returns 1 when it took the setting
    return {
        name: value for name, option, value in wanted if name not in environ and mallopt(option, value) == 1
    }


class HeapTrimmer:
    """Trims in a thread of its own once the worker has stayed idle for ``interval_s``, and at most
    once per ``interval_s``.

    ``when_idle(idle_for)`` is called when a worker's last caging computation has finished (none
    running, none waiting); ``idle_for()`` then tells how long the worker has been idle since, or None
    while it is busy. The trim waits until the worker has been idle for the whole interval: the end of
    a burst is always trimmed, a busy worker never is (it reuses the freed memory instead), and
    neither is one serving a steady stream of requests one at a time. That last case was the cost of
    trimming as soon as a worker fell idle: a controller sending one request after another left the
    worker idle for a few ms between them, a trim gave the freed heap back, and the next request
    faulted it in again, about 20 ms of CPU per request on `both` (147 against 127 ms, one worker at
    concurrency 1). The answer goes out while a trim runs, which takes a few ms. ``observe`` gets each
    trim's duration in seconds (the metrics).
    """

    def __init__(
        self,
        interval_s: float,
        trim: Callable[[int], int] | None = None,
        observe: Callable[[float], None] | None = None,
    ) -> None:
        self.interval_s = interval_s
        self._trim = trim if trim is not None else malloc_trim()
        self._observe = observe
        self._lock = threading.Lock()
        self._pending = False  # a trim is scheduled or running
        self._last = -math.inf
        self.trims = 0

    @property
    def enabled(self) -> bool:
        return self.interval_s > 0 and self._trim is not None

    def when_idle(self, idle_for: Callable[[], float | None] = lambda: math.inf) -> threading.Thread | None:
        """Schedule a trim unless one is already scheduled; the thread that waits for it, or None."""
        if not self.enabled:
            return None
        with self._lock:
            if self._pending:
                return None  # the scheduled one reads idle_for() again when its wait is over
            self._pending = True
        thread = threading.Thread(target=self._run, args=(idle_for,), name="cagenet-heap-trim", daemon=True)
        thread.start()
        return thread

    def _wait_left(self, idle_s: float) -> float:
        now = time.monotonic()
        return max(0.0, self.interval_s - idle_s, self._last + self.interval_s - now)

    def _run(self, idle_for: Callable[[], float | None]) -> None:
        try:
            while True:
                idle_s = idle_for()
                if idle_s is None:
                    return  # busy again: its next idle moment schedules anew
                wait = self._wait_left(idle_s)
                if wait <= 0:
                    break
                time.sleep(wait)
            if self._trim is not None:
                started = time.perf_counter()
                self._trim(0)
                self._last = time.monotonic()
                self.trims += 1
                if self._observe is not None:
                    self._observe(time.perf_counter() - started)
        finally:
            with self._lock:
                self._pending = False
