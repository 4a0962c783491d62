"""Several writers at once (processes and threads): every version distinct, complete and unmixed."""

from __future__ import annotations

import contextlib
import itertools
import multiprocessing
import queue
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

from app.store import ModelStore
from tests.store.workers import check_payload, concurrent_writer, payload

SAVES_PER_WRITER = 20


def test_two_processes_saving_and_promoting_at_once(tmp_path: Path) -> None:
    """Two spawned processes save 20 versions each (promoting some) while this one keeps reading."""
    root = tmp_path / "store"
    store = ModelStore(root)
    ctx = multiprocessing.get_context("spawn")
    start = ctx.Barrier(2)
    results: Any = ctx.Queue()
    writers = [
        ctx.Process(target=concurrent_writer, args=(str(root), w, SAVES_PER_WRITER, start, results))
        for w in (1, 2)
    ]
    for p in writers:
        p.start()

    reports: list[tuple[int, list[tuple[str, int]]]] = []
    reads = 0
    deadline = time.monotonic() + 120
    while len(reports) < len(writers):
        assert time.monotonic() < deadline, "writers did not finish"
        # a reader during the writes: never an error, never a partial version
        infos = store.versions()
        assert all(info.valid for info in infos), [i for i in infos if not i.valid]
        if store.default_version() is not None:
            served = store.load(None)
            check_payload(served.arrays, served.metadata)
            reads += 1
        with contextlib.suppress(queue.Empty):
            reports.append(results.get(timeout=0.005))
    for p in writers:
        p.join(timeout=30)
        assert p.exitcode == 0
    results.close()
    results.join_thread()

    saved = [pair for _, pairs in reports for pair in pairs]
    versions = [v for v, _ in saved]
    assert len(versions) == len(set(versions)) == 2 * SAVES_PER_WRITER
    assert [i.version for i in store.versions(deep=True) if i.valid] == sorted(versions)
    for version, tag in saved:
        loaded = store.load(version)
        assert loaded.metadata["tag"] == tag
        check_payload(loaded.arrays, loaded.metadata)
    assert store.default_version() in versions
    assert reads > 0
    # the writes really interleaved (measured in 3 runs: the writer changes 29 to 35 times in 40 saves)
    writer_by_version = {v: tag // 1000 for v, tag in saved}
    order = [writer_by_version[v] for v in sorted(versions)]
    assert sum(a != b for a, b in itertools.pairwise(order)) >= 3, order


def test_threads_sharing_one_store_object(store: ModelStore) -> None:
    def write(tag: int) -> str:
        arrays, metadata = payload(tag, 500 + tag)
        return store.save(arrays, metadata, make_default=tag % 2 == 0)

    with ThreadPoolExecutor(max_workers=4) as pool:
        versions = list(pool.map(write, range(40)))
    assert len(set(versions)) == 40
    assert [i.version for i in store.versions(deep=True) if i.valid] == sorted(versions)
    for version in versions:
        loaded = store.load(version)
        check_payload(loaded.arrays, loaded.metadata)
    assert store.load(None).metadata["tag"] % 2 == 0


def test_threads_with_one_store_object_each(tmp_path: Path) -> None:
    def write(tag: int) -> str:
        arrays, metadata = payload(tag, 100)
        return ModelStore(tmp_path).save(arrays, metadata)

    with ThreadPoolExecutor(max_workers=4) as pool:
        versions = list(pool.map(write, range(20)))
    assert sorted(versions) == [f"v{n:04d}" for n in range(1, 21)]


FORK_SCRIPT = """
import os, sys
import numpy as np
from app.store import ModelStore
store = ModelStore(sys.argv[1])
store.save({"a": np.zeros(2)}, {"by": "parent"})  # the lock object exists before the fork
pid = os.fork()
if pid == 0:
    store.save({"a": np.ones(2)}, {"by": "child"}, make_default=True)
    os._exit(0)
_, status = os.waitpid(pid, 0)
assert os.waitstatus_to_exitcode(status) == 0, status
store.save({"a": np.zeros(2)}, {"by": "parent"})
"""


def test_a_store_opened_before_fork_writes_in_the_child(tmp_path: Path) -> None:
    """A pre-forking server may open the store before starting its workers."""
    done = subprocess.run([sys.executable, "-c", FORK_SCRIPT, str(tmp_path)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    store = ModelStore(tmp_path)
    assert [i.metadata["by"] for i in store.versions() if i.metadata] == ["parent", "child", "parent"]
    assert store.load(None).version == "v0002"
