"""A dependency-free progress bar on stderr."""

from __future__ import annotations

import sys
import time
from typing import TextIO

__all__ = ["Progress"]


class Progress:
    """``what: [#####.....] k/n  elapsed s``, redrawn in place on a terminal; elsewhere (logs, CI)
    one line at each tenth of the way, so a log is not flooded."""

    def __init__(self, total: int, what: str, *, enabled: bool = True, stream: TextIO | None = None) -> None:
        self.total = max(int(total), 0)
        self.what = what
        self.enabled = enabled and self.total > 0
        self.stream = stream if stream is not None else sys.stderr
        self.done = 0
        self._start = time.perf_counter()
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._last_tenth = -1
        if self.enabled:
            self._draw()

    def _line(self) -> str:
        width = 30
        filled = round(width * self.done / self.total)
        elapsed = time.perf_counter() - self._start
        return (
            f"{self.what}: [{'#' * filled}{'.' * (width - filled)}] {self.done}/{self.total}  {elapsed:.1f} s"
        )

    def _draw(self) -> None:
        if self._tty:
            self.stream.write("\r" + self._line())
            self.stream.flush()
            return
        tenth = 10 * self.done // self.total
        if tenth != self._last_tenth:
            self._last_tenth = tenth
            self.stream.write(self._line() + "\n")
            self.stream.flush()

    def advance(self, n: int = 1) -> None:
        self.done = min(self.total, self.done + n)
        if self.enabled:
            self._draw()

    def close(self) -> None:
        if self.enabled and self._tty:
            self.stream.write("\n")
            self.stream.flush()
        self.enabled = False
