"""What one worker holds while it serves: settings, stores, loaded models, recent results, jobs, metrics."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar, cast

import anyio
from fastapi import Request

from app.api.heap import HeapTrimmer
from app.api.jobs import JobRegistry
from app.api.metrics import Metrics
from app.api.predictors import PredictorCache
from app.api.results import ResultCache
from app.api.settings import Settings
from app.api.warmup import WarmUp
from app.store import ModelStore, ObjectStore

__all__ = ["ServiceState", "service_state"]

T = TypeVar("T")


@dataclass
class ServiceState:
    settings: Settings
    store: ModelStore
    objects: ObjectStore
    predictors: PredictorCache
    results: ResultCache
    jobs: JobRegistry
    metrics: Metrics
    heap: HeapTrimmer = field(default_factory=lambda: HeapTrimmer(0.0))
    warm_up: WarmUp | None = None  # started by the app's lifespan when settings.warm_up
    # uploaded objects labelled by this worker: name -> (sha256 of the file, summary of its views)
    labelled: dict[str, tuple[str, list[dict[str, Any]]]] = field(default_factory=dict)
    labelled_lock: threading.Lock = field(default_factory=threading.Lock)
    _compute: anyio.CapacityLimiter | None = None
    _computing: int = 0  # only the event loop's thread changes it
    _idle_since: float = 0.0  # time.monotonic() when _computing last fell to 0

    async def compute(self, function: Callable[..., T], *args: Any) -> T:
        """``function(*args)`` in a thread, once one of the worker's ``compute_slots`` is free."""
        if self._compute is None:  # made here: anyio needs the running event loop to make one
            self._compute = anyio.CapacityLimiter(self.settings.compute_slots)
        self._computing += 1  # running or waiting for a slot
        try:
            return await anyio.to_thread.run_sync(function, *args, limiter=self._compute)
        finally:
            self._computing -= 1
            if self._computing == 0:
                self._idle_since = time.monotonic()
                self.heap.when_idle(self._idle_for)

    def _idle_for(self) -> float | None:
        """Seconds since the last computation ended, None while one runs or waits."""
        return None if self._computing else time.monotonic() - self._idle_since

    @classmethod
    def from_settings(cls, settings: Settings) -> ServiceState:
        store = ModelStore(settings.store)
        metrics = Metrics()
        return cls(
            settings=settings,
            store=store,
            objects=ObjectStore(settings.resolved_objects_dir),
            predictors=PredictorCache(store, match_threads=settings.match_threads),
            results=ResultCache(
                settings.recent_results, settings.resolved_results_dir, outcomes=settings.recent_outcomes
            ),
            jobs=JobRegistry(folder=settings.resolved_results_dir / "jobs"),
            metrics=metrics,
            heap=HeapTrimmer(settings.heap_trim_interval_s, observe=metrics.observe_trim),
        )


def service_state(request: Request) -> ServiceState:
    return cast(ServiceState, request.app.state.cagenet)
