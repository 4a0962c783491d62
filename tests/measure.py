"""What the load tests and the API bench measure of a running server: latency percentiles, and the
processes under it with their resident memory (bench/bench_api.py imports this too)."""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from contextlib import suppress
from pathlib import Path

__all__ = ["children", "left_behind", "percentile", "process_group", "process_rss", "process_tree"]


def percentile(values: Sequence[float], q: float) -> float:
    """Nearest-rank percentile (``q`` in 0..100): always one of the values; NaN when there are none."""
    if not values:
        return math.nan
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, max(0, math.ceil(q / 100 * len(ordered)) - 1))]


def _stat_fields(pid: int) -> list[str] | None:
    """``/proc/<pid>/stat`` after the command name: state, ppid, pgrp... (None once the process is gone).
    The name may hold spaces and parentheses, hence the split after the last ')'."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None


def _live_where(field: int, value: int) -> list[int]:
    """Live processes (zombies left out: they hold no memory or port) whose /proc stat field
    ``field`` (after the name: 1 the parent, 2 the process group) is ``value``."""
    found: list[int] = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            fields = _stat_fields(int(entry.name))
            if fields is not None and fields[0] != "Z" and int(fields[field]) == value:
                found.append(int(entry.name))
    return found


def children(pid: int) -> list[int]:
    """The live processes whose parent is ``pid``."""
    return _live_where(1, pid)


def process_group(pgid: int) -> list[int]:
    """The live processes of process group ``pgid`` (a server started in its own session: all of it)."""
    return _live_where(2, pgid)


def left_behind(pgid: int, grace_s: float = 2.0) -> list[int]:
    """The processes of group ``pgid`` still alive after up to ``grace_s`` of waiting (call it once the
    leader has exited). The grace is for multiprocessing's resource tracker: it exits once it reads
    the end of its pipe from the supervisor, a moment after the supervisor itself (still there in
    about 1 run in 10 here)."""
    deadline = time.monotonic() + grace_s
    while (alive := process_group(pgid)) and time.monotonic() < deadline:
        time.sleep(0.05)
    return alive


def process_tree(pid: int) -> list[int]:
    """``pid`` and every live process under it."""
    found: list[int] = []
    todo = [pid]
    while todo:
        current = todo.pop()
        found.append(current)
        todo.extend(children(current))
    return found


def process_rss(pid: int) -> dict[int, int]:
    """RSS in bytes of ``pid`` and every process under it (uvicorn's workers and their helpers)."""
    try:
        import psutil  # type: ignore[import-untyped, unused-ignore]
    except ImportError:
        psutil = None
    if psutil is not None:
        root = psutil.Process(pid)
        out: dict[int, int] = {}
        for p in [root, *root.children(recursive=True)]:
            with suppress(psutil.Error):
                out[p.pid] = int(p.memory_info().rss)
        return out
    sizes: dict[int, int] = {}
    for current in process_tree(pid):
        try:
            status = Path(f"/proc/{current}/status").read_text()
        except OSError:
            continue
        for line in status.splitlines():
            if line.startswith("VmRSS:"):
                sizes[current] = int(line.split()[1]) * 1024
    return sizes
