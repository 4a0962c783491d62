"""How many threads each worker process of the service may use: the cores divided among the workers.

OpenBLAS, OpenMP, numba's parallel kernels and OpenCV each start one thread per core in every
process, and the shape-context matches of one prediction run on ``match_threads`` more. With two
workers on two cores that is up to four busy threads per core under load: measured with
``bench/bench_api.py``'s image, `both`, 2 workers, concurrency 8, on this 2-core machine under other
load, 8.4 and 9.0 req/s with the libraries' defaults against 14.8 and 11.3 req/s with one thread per
worker (two rounds each, alternating). One request at a time is no faster with the extra threads
when the other worker is busy, so each worker gets ``cores // workers`` of them.

The budget is set as environment variables, which the libraries read when they load: the service
sets them before uvicorn starts its worker processes. A variable the operator has set is kept.
"""

from __future__ import annotations

import os
from collections.abc import MutableMapping

__all__ = ["THREAD_VARIABLES", "apply_thread_budget", "available_cores", "thread_budget"]

# read by OpenBLAS, OpenMP (scipy, OpenCV's builds), MKL, numba and OpenCV's parallel_for
THREAD_VARIABLES = (
    "OPENBLAS_NUM_THREADS",
    "OMP_NUM_THREADS",
    "MKL_NUM_THREADS",
    "NUMBA_NUM_THREADS",
    "OPENCV_FOR_THREADS_NUM",
)
MATCH_THREADS_VARIABLE = "CAGENET_MATCH_THREADS"
MATCH_THREADS_MAX = 2  # a prediction's matches gain little from more (app.api.settings.match_threads)


def available_cores() -> int:
    """The cores this process may run on (its affinity mask, which a container's cpuset narrows)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def thread_budget(workers: int, cores: int) -> int:
    """Threads per worker: the cores shared out, at least one."""
    if workers < 1 or cores < 1:
        raise ValueError(f"workers and cores must be >= 1, got {workers} and {cores}")
    return max(1, cores // workers)


def apply_thread_budget(
    workers: int, cores: int | None = None, environ: MutableMapping[str, str] | None = None
) -> dict[str, str]:
    """Set the thread variables for ``workers`` processes sharing ``cores`` (default: this process's)
    where they are unset; returns the ones it set. With a single worker nothing is limited: the
    libraries' defaults already use every core, and that process has loaded them anyway."""
    env = os.environ if environ is None else environ
    if workers <= 1:
        return {}
    budget = thread_budget(workers, available_cores() if cores is None else cores)
    wanted = dict.fromkeys(THREAD_VARIABLES, str(budget))
    wanted[MATCH_THREADS_VARIABLE] = str(min(budget, MATCH_THREADS_MAX))
    applied = {name: value for name, value in wanted.items() if name not in env}
    env.update(applied)
    return applied
