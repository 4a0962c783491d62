"""kill -9 in the middle of writes: every version folder is complete and loadable or absent, and the
default pointer always names a loadable version (issue 9, "Store faults")."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from app.store import ModelStore
from app.store.names import VERSION_PATTERN
from tests.store.workers import check_payload, payload

REPO = Path(__file__).resolve().parents[2]


def worker_env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}


class Zygote:
    """A process that has imported numpy and the store and forks a writer per request (see workers)."""

    def __init__(self) -> None:
        self.process = subprocess.Popen(
            [sys.executable, "-m", "tests.store.workers", "zygote"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            cwd=REPO,
            env=worker_env(),
        )

    def _ask(self, line: str, answer: str) -> int:
        assert self.process.stdin is not None and self.process.stdout is not None
        self.process.stdin.write(line + "\n")
        self.process.stdin.flush()
        word, value = self.process.stdout.readline().split()
        assert word == answer
        return int(value)

    def start(self, command: str) -> int:
        return self._ask(command, "pid")

    def reap(self, pid: int) -> int:
        """Exit status of a child: negative for the signal that killed it."""
        return self._ask(f"reap {pid}", "status")

    def close(self) -> None:
        assert self.process.stdin is not None and self.process.stdout is not None
        self.process.stdin.close()
        self.process.wait(timeout=10)
        self.process.stdout.close()


@pytest.fixture(scope="module")
def zygote() -> Iterator[Zygote]:
    z = Zygote()
    yield z
    z.close()


@dataclass
class Observed:
    """What the kills left behind, counted over repeats."""

    repeats: int = 0
    with_tmp_leftover: int = 0
    with_other_leftover: int = 0
    versions: set[str] = field(default_factory=set)


def check_store(root: Path, observed: Observed) -> None:
    """The invariants after a kill, then one more save that must clean the leftovers up."""
    store = ModelStore(root)
    entries = sorted(p.name for p in store.versions_dir.iterdir())
    folders = [name for name in entries if VERSION_PATTERN.fullmatch(name)]
    leftovers = [name for name in entries if name.startswith(".") and name != ".high-water"]
    leftovers += [p.name for p in root.iterdir() if p.name.startswith(".")]
    observed.repeats += 1
    observed.with_tmp_leftover += any(n.startswith(".tmp-") for n in leftovers)
    observed.with_other_leftover += any(not n.startswith(".tmp-") for n in leftovers)

    for name in folders:  # complete and loadable, arrays matching their manifest
        loaded = store.load(name)
        check_payload(loaded.arrays, loaded.metadata)
    assert [info.version for info in store.versions() if info.valid] == folders
    default = store.default_version()
    if default is not None:
        assert store.load(None).version == default
    observed.versions.update(folders)


def assert_cleaned_by_next_save(root: Path) -> None:
    store = ModelStore(root)
    arrays, metadata = payload(7, 10)
    store.save(arrays, metadata)
    assert [
        p.name for p in store.versions_dir.iterdir() if p.name.startswith(".") and p.name != ".high-water"
    ] == []
    assert [p.name for p in root.iterdir() if p.name.startswith(".")] == []


def seeded_store(root: Path, *, leftover: bool = False) -> None:
    arrays, metadata = payload(1, 2000)
    store = ModelStore(root)
    store.save(arrays, metadata, make_default=True)
    if leftover:  # what an earlier killed save leaves, for the next save to clean up
        dead = store.versions_dir / ".tmp-0000000000000000"
        dead.mkdir()
        for name in ("arrays.npz", "manifest.json"):
            (dead / name).write_bytes(b"partial")


@pytest.fixture
def fast_tmp(tmp_path: Path) -> Iterator[Path]:
    """A folder on tmpfs when there is one: fsync is free there, and a kill -9 (unlike a power cut) does
    not depend on what was fsynced, so the crash points behave the same as on a disk."""
    shm = Path("/dev/shm")
    if not (shm.is_dir() and os.access(shm, os.W_OK)):
        yield tmp_path
        return
    with tempfile.TemporaryDirectory(dir=shm, prefix="cagenet-store-test-") as folder:
        yield Path(folder)


def test_kill_at_every_step_of_each_write(zygote: Zygote, fast_tmp: Path) -> None:
    """Deterministic: the scripted writes (save + promote, set_default, delete) are run once per crash
    point, killed just before or just after each mkdir/fsync/rename/replace/unlink/rmtree call."""
    dry = fast_tmp / "dry"
    seeded_store(dry, leftover=True)
    count_file = fast_tmp / "count"
    assert zygote.reap(zygote.start(f"script {dry} 0 {count_file}")) == 0
    points = int(count_file.read_text())
    assert points >= 30  # 3 writes of 3 to 10 intercepted calls each, 2 points per call
    observed = Observed()
    for kill_at in range(1, points + 1):
        root = fast_tmp / f"k{kill_at}"
        seeded_store(root, leftover=True)
        assert zygote.reap(zygote.start(f"script {root} {kill_at} {count_file}")) == -signal.SIGKILL
        check_store(root, observed)
        default = ModelStore(root).default_version()
        assert default is not None  # seeded with one, and a write never un-sets it
        assert_cleaned_by_next_save(root)
    assert observed.with_tmp_leftover > 0 and observed.with_other_leftover > 0


def run_random_kills(
    zygote: Zygote, root: Path, repeats: int, seed: int, *, until_mid_save: int = 0
) -> Observed:
    """``repeats`` kills at random moments, then more (up to ``until_mid_save`` in all) until one has
    landed in the middle of a save."""
    rng = random.Random(seed)
    seeded_store(root)
    observed = Observed()
    repeat = 0
    while repeat < repeats or (observed.with_tmp_leftover == 0 and repeat < until_mid_save):
        pid = zygote.start(f"loop {root} {seed * 1000 + repeat}")
        time.sleep(rng.uniform(0.0, 0.12))  # a save takes ~15 ms on this disk, mostly fsync
        os.kill(pid, signal.SIGKILL)
        assert zygote.reap(pid) == -signal.SIGKILL  # killed, not crashed on its own
        check_store(root, observed)
        assert ModelStore(root).default_version() is not None
        repeat += 1
    assert_cleaned_by_next_save(root)
    return observed


def test_kill_at_random_points_20_times(zygote: Zygote, tmp_path: Path) -> None:
    observed = run_random_kills(zygote, tmp_path / "store", repeats=20, seed=1)
    # measured over 8 seeds: 4 to 13 of 20 kills left a half-built .tmp- folder (killed mid-save),
    # 1 to 8 another leftover (pointer or high-water temporary, trash); 8 to 22 versions completed
    assert observed.repeats == 20 and observed.with_tmp_leftover + observed.with_other_leftover > 0
    assert len(observed.versions) > 1


@pytest.mark.slow
def test_kill_at_random_points_50_times(zygote: Zygote, tmp_path: Path) -> None:
    """At least 50 kills, and at least one mid-save: how many of 50 land mid-save depends on how long a
    save's fsyncs take on the disk at the time (a CI run once had none in 50), so more are made, up
    to 250, until one has."""
    observed = run_random_kills(zygote, tmp_path / "store", repeats=50, seed=2, until_mid_save=250)
    assert observed.repeats >= 50 and observed.with_tmp_leftover > 0


def test_kill_a_freshly_started_writer(tmp_path: Path) -> None:
    """The same with a plain subprocess (its own Python start), killed once it is saving."""
    root = tmp_path / "store"
    seeded_store(root)
    observed = Observed()
    for seed in range(3):
        process = subprocess.Popen(
            [sys.executable, "-m", "tests.store.workers", "loop", str(root), str(seed)],
            cwd=REPO,
            env=worker_env(),
        )
        deadline = time.monotonic() + 30
        start = len(ModelStore(root).versions())
        while len(ModelStore(root).versions()) < start + 3:  # it is running: a few saves landed
            assert process.poll() is None and time.monotonic() < deadline
            time.sleep(0.005)
        process.send_signal(signal.SIGKILL)
        assert process.wait(timeout=10) == -signal.SIGKILL
        check_store(root, observed)
    assert_cleaned_by_next_save(root)
