"""Prometheus metrics of one worker: requests by route template and status, latencies, stage timings."""

from __future__ import annotations

import time
from collections.abc import Awaitable, Callable

from fastapi import Request, Response
from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from prometheus_client.exposition import CONTENT_TYPE_LATEST

__all__ = ["CONTENT_TYPE_LATEST", "Metrics"]

LATENCY_BUCKETS = (0.005, 0.01, 0.025, 0.05, 0.1, 0.15, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0)


class Metrics:
    """A registry per application, so two apps in one process (tests) keep separate counts."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.requests = Counter(
            "cagenet_http_requests",
            "HTTP requests by route template, method and status",
            ["route", "method", "status"],
            registry=self.registry,
        )
        self.latency = Histogram(
            "cagenet_http_request_seconds",
            "HTTP request latency by route template and method",
            ["route", "method"],
            buckets=LATENCY_BUCKETS,
            registry=self.registry,
        )
        self.stages = Histogram(
            "cagenet_stage_seconds",
            "time per pipeline stage of POST /v1/cages",
            ["stage"],
            buckets=LATENCY_BUCKETS,
            registry=self.registry,
        )
        self.results = Gauge("cagenet_results_cached", "results held in memory", registry=self.registry)
        self.in_flight = Gauge("cagenet_http_in_flight", "requests being served", registry=self.registry)
        self.heap_trims = Histogram(
            "cagenet_heap_trim_seconds",
            "malloc_trim calls that gave freed heap back to the system, and their time",
            buckets=(0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1),
            registry=self.registry,
        )

    def observe_trim(self, seconds: float) -> None:
        self.heap_trims.observe(seconds)

    def observe_stages(self, timings_ms: dict[str, float]) -> None:
        for stage, ms in timings_ms.items():
            if stage != "total":
                self.stages.labels(stage).observe(ms / 1e3)

    def exposition(self) -> bytes:
        return generate_latest(self.registry)

    async def middleware(
        self, request: Request, call_next: Callable[[Request], Awaitable[Response]]
    ) -> Response:
        started = time.perf_counter()
        self.in_flight.inc()
        status = 500
        try:
            response = await call_next(request)
            status = response.status_code
            return response
        finally:
            self.in_flight.dec()
            route = request.scope.get("route")
            # the template, not the raw path: ids would make one series per request
            template = getattr(route, "path", None) or "unmatched"
            self.requests.labels(template, request.method, str(status)).inc()
            self.latency.labels(template, request.method).observe(time.perf_counter() - started)
