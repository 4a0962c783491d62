"""The service's thread budget: the cores shared among the workers, the operator's own settings kept,
and the variables really in the environment of a 2-worker server's worker processes."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from app.api.threads import (
    MATCH_THREADS_VARIABLE,
    THREAD_VARIABLES,
    apply_thread_budget,
    available_cores,
    thread_budget,
)
from tests.live import live_server


@given(st.integers(1, 64), st.integers(1, 256))
def test_the_budget_shares_the_cores_and_never_drops_to_zero(workers: int, cores: int) -> None:
    budget = thread_budget(workers, cores)
    assert budget >= 1
    assert budget * workers <= max(cores, workers)  # never more busy threads than cores, unless 1 each
    assert (budget + 1) * workers > cores  # and no core left idle that a worker could have had


@pytest.mark.parametrize(("workers", "cores"), [(0, 2), (2, 0), (-1, 4)])
def test_a_nonsense_count_is_refused(workers: int, cores: int) -> None:
    with pytest.raises(ValueError, match="must be >= 1"):
        thread_budget(workers, cores)


def test_two_workers_on_two_cores_get_one_thread_each() -> None:
    env: dict[str, str] = {}
    applied = apply_thread_budget(2, cores=2, environ=env)
    assert applied == env
    assert {env[name] for name in THREAD_VARIABLES} == {"1"}
    assert env[MATCH_THREADS_VARIABLE] == "1"


def test_match_threads_stay_at_two_on_a_large_machine() -> None:
    env: dict[str, str] = {}
    apply_thread_budget(2, cores=16, environ=env)
    assert env["OPENBLAS_NUM_THREADS"] == "8"
    assert env[MATCH_THREADS_VARIABLE] == "2"


def test_what_the_operator_set_is_kept() -> None:
    env = {"OPENBLAS_NUM_THREADS": "3", MATCH_THREADS_VARIABLE: "4"}
    applied = apply_thread_budget(2, cores=2, environ=env)
    assert env["OPENBLAS_NUM_THREADS"] == "3" and env[MATCH_THREADS_VARIABLE] == "4"
    assert "OPENBLAS_NUM_THREADS" not in applied and MATCH_THREADS_VARIABLE not in applied
    assert env["NUMBA_NUM_THREADS"] == "1"


def test_one_worker_is_not_limited() -> None:
    env: dict[str, str] = {}
    assert apply_thread_budget(1, cores=2, environ=env) == {}
    assert env == {}


def test_available_cores_is_positive() -> None:
    assert available_cores() >= 1


def _children(pid: int) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                found.append(int(entry.name))
    return found


def _environ(pid: int) -> dict[str, str]:
    raw = Path(f"/proc/{pid}/environ").read_bytes()
    return dict(item.split("=", 1) for item in raw.decode(errors="replace").split("\0") if "=" in item)


@pytest.mark.skipif(not Path("/proc/self/environ").exists(), reason="needs Linux's /proc")
def test_the_worker_processes_of_a_two_worker_server_have_the_budget(tmp_path: Path) -> None:
    want = str(thread_budget(2, available_cores()))
    ours = {name: os.environ[name] for name in THREAD_VARIABLES if name in os.environ}
    with live_server(tmp_path, workers=2) as server:  # which sets OPENBLAS_NUM_THREADS=1, as an operator
        environs = [_environ(pid) for pid in _children(server.process.pid)]
    assert len(environs) >= 2, f"expected 2 worker processes, found {len(environs)}"
    for env in environs:
        assert env["OPENBLAS_NUM_THREADS"] == "1"
        for name in THREAD_VARIABLES[1:]:
            assert env[name] == ours.get(name, want), name
        assert env[MATCH_THREADS_VARIABLE] == str(min(int(want), 2))
