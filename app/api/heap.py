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
    """Trims in a thread of its own when the worker falls idle, at most once per ``interval_s``.

    ``when_idle(still_idle)`` is called when a worker's last caging computation has finished (none
    running, none waiting). The trim runs at once, or, within ``interval_s`` of the last one, when
    that interval is over and only if ``still_idle()`` then: the end of a burst is always trimmed,
    and a busy worker never is (it reuses the freed memory instead). The answer goes out while the
    trim runs, which takes a few ms. ``observe`` gets each trim's duration in seconds (the metrics).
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

    def when_idle(self, still_idle: Callable[[], bool] = lambda: True) -> threading.Timer | None:
        """Schedule a trim unless one is already scheduled; the timer thread, or None."""
        if not self.enabled:
            return None
        with self._lock:
            if self._pending:
                return None
            self._pending = True
        delay = max(0.0, self._last + self.interval_s - time.monotonic())
        timer = threading.Timer(delay, self._run, args=(still_idle,))
        timer.name, timer.daemon = "cagenet-heap-trim", True
        timer.start()
        return timer

    def _run(self, still_idle: Callable[[], bool]) -> None:
        try:
            if still_idle() and self._trim is not None:
                started = time.perf_counter()
                self._trim(0)
                self._last = time.monotonic()
                self.trims += 1
                if self._observe is not None:
                    self._observe(time.perf_counter() - started)
        finally:
            with self._lock:
                self._pending = False
