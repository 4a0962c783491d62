"""Processes the store tests start: concurrent writers, and writers that get killed with SIGKILL.

Run as ``python -m tests.store.workers zygote``: a process that imports numpy and the store once, then
forks one writer per request read from stdin, so each kill -9 repeat costs a fork instead of a Python
start. The zygote opens no store file itself, so a child's flock is the child's own and dies with it.

Protocol (one line each way): ``loop ROOT SEED`` or ``script ROOT KILL_AT COUNT_FILE`` -> ``pid N``;
``reap N`` -> ``status S`` (negative: killed by signal -S).
"""

from __future__ import annotations

import os
import random
import signal
import sys
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from app.store import ModelStore


def payload(tag: int, n: int) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Arrays and metadata that name each other, so a mixed version (arrays of one save, manifest of
    another) is detected: ``x`` is ``n`` copies of ``tag`` and the metadata records both."""
    arrays = {"x": np.full(n, tag, dtype=np.int64), "y": np.arange(n, dtype=np.float64) * tag}
    return arrays, {"tag": tag, "n": n}


def check_payload(arrays: dict[str, np.ndarray], metadata: dict[str, Any]) -> None:
    tag, n = metadata["tag"], metadata["n"]
    expected, _ = payload(tag, n)
    for name, array in expected.items():
        if not np.array_equal(arrays[name], array):
            raise AssertionError(f"version with tag {tag}: array {name} does not match its manifest")


# ---------------------------------------------------------------------------------------------------
# concurrent writers (multiprocessing, spawn)


def concurrent_writer(root: str, writer: int, count: int, start: Any, results: Any) -> None:
    """Save ``count`` versions, promoting every third one and re-promoting an older one every fifth;
    report (version, tag) pairs.

    ``start`` is a barrier shared by the writers, so they begin together once all have started.
    """
    store = ModelStore(root, lock_timeout_s=60.0)
    rng = random.Random(writer)
    start.wait()
    saved: list[tuple[str, int]] = []
    for i in range(count):
        time.sleep(rng.uniform(0.0, 0.004))  # the work between two saves (training) in a real writer
        tag = writer * 1000 + i
        arrays, metadata = payload(tag, 2000 + 97 * i)
        version = store.save(arrays, metadata, make_default=i % 3 == 0)
        saved.append((version, tag))
        if i % 5 == 4:
            store.set_default(saved[i // 2][0])
    results.put((writer, saved))


# ---------------------------------------------------------------------------------------------------
# writers that get killed


def random_writes(root: str, seed: int) -> None:
    """Save, promote and delete at random until killed."""
    rng = random.Random(seed)
    store = ModelStore(root)
    tag = seed * 100_000
    while True:
        tag += 1
        choice = rng.random()
        if choice < 0.7:
            arrays, metadata = payload(tag, rng.randrange(1, 5_000))
            store.save(arrays, metadata, make_default=rng.random() < 0.5)
        else:
            names = [info.version for info in store.versions() if info.valid]
            if not names:
                continue
            target = rng.choice(names)
            if choice < 0.85:
                store.set_default(target)
            elif target != store.default_version():
                store.delete(target)


def scripted_writes(root: str) -> None:
    """One of each write against a store holding v0001 (the default) and a dead ``.tmp-`` leftover:
    the crash-point script."""
    store = ModelStore(root)
    arrays, metadata = payload(2, 3000)
    v2 = store.save(arrays, metadata, make_default=True)  # cleanup, build, rename, pointer swap
    store.set_default("v0001")  # full check, pointer swap
    store.delete(v2)  # high-water mark, rename to trash, removal


#: The calls a write is made of: a kill before or after each one is a distinct crash point.
INTERCEPTED = (
    ("os", "mkdir"),
    ("os", "fsync"),
    ("os", "rename"),
    ("os", "replace"),
    ("os", "unlink"),
    ("shutil", "rmtree"),
)


def kill_at_point(root: str, kill_at: int, count_file: str) -> None:
    """Wrap the intercepted calls so the process SIGKILLs itself at crash point ``kill_at`` (1-based:
    point 2k-1 is just before the k-th call, 2k just after); 0 counts the points into ``count_file``."""
    import shutil

    modules = {"os": os, "shutil": shutil}
    points = [0]

    def point() -> None:
        points[0] += 1
        if points[0] == kill_at:
            os.kill(os.getpid(), signal.SIGKILL)

    def wrap(real: Callable[..., Any]) -> Callable[..., Any]:
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            point()
            result = real(*args, **kwargs)
            point()
            return result

        return wrapper

    for module, name in INTERCEPTED:
        setattr(modules[module], name, wrap(getattr(modules[module], name)))
    scripted_writes(root)
    Path(count_file).write_text(str(points[0]))


def _child(command: list[str]) -> None:
    try:
        if command[0] == "loop":
            random_writes(command[1], int(command[2]))
        elif command[0] == "script":
            kill_at_point(command[1], int(command[2]), command[3])
        else:
            raise ValueError(f"unknown command {command}")
    except BaseException:
        traceback.print_exc()
        sys.stderr.flush()
        os._exit(1)
    os._exit(0)


def zygote() -> None:
    for line in sys.stdin:
        command = line.split()
        if not command:
            continue
        if command[0] == "reap":
            _, status = os.waitpid(int(command[1]), 0)
            code = -os.WTERMSIG(status) if os.WIFSIGNALED(status) else os.WEXITSTATUS(status)
            print(f"status {code}", flush=True)
            continue
        pid = os.fork()
        if pid == 0:
            _child(command)
        print(f"pid {pid}", flush=True)


if __name__ == "__main__":
    if sys.argv[1] == "zygote":
        zygote()
    elif sys.argv[1] == "loop":
        random_writes(sys.argv[2], int(sys.argv[3]))
    else:
        raise SystemExit(f"usage: python -m tests.store.workers zygote | loop ROOT SEED (got {sys.argv[1:]})")
