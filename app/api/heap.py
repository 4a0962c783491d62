"""Handing a worker's freed heap back to the system now and then (glibc's ``malloc_trim``).

glibc returns freed memory to the system only from the top of an arena (or whole mappings, for
blocks over the mmap threshold): what a burst of concurrent requests freed in the middle of an arena
stays resident. In one worker after a burst at concurrency 8, 66 MB of its 371 MB were such free
memory, which ``malloc_trim(0)`` gave back at once (measured by calling it from gdb). A trim walks
the arenas (a few ms), so it runs when the worker falls idle, in a thread of its own.
Elsewhere than glibc (musl, macOS) there is no ``malloc_trim`` and nothing is done.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import math
import threading
import time
from collections.abc import Callable
from functools import cache

__all__ = ["HeapTrimmer", "malloc_trim"]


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
