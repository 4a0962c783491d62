"""API fuzzing: schemathesis against the OpenAPI document a real `cagenet serve` publishes.

A live uvicorn process (tests/live.py) with a write token serves its own /openapi.json; schemathesis
generates requests for every operation in it, writes included (sent with the token, and probed
without it and with a wrong one), valid and invalid, and checks each response: no 5xx, a documented
status code, the documented content type, headers and body schema. The run proves that, for
``MIN_REQUESTS`` or more requests counted as they leave the client, the service keeps its published
contract. It is deterministic (derandomized Hypothesis, no example database) and bounded in time: the
expensive operations (geometry, training, labelling, rendering) get few examples and a coarse grid,
the cheap ones carry the count.
"""

from __future__ import annotations

import math
import time
import zlib
from collections import Counter, defaultdict
from collections.abc import Iterator, MutableMapping
from typing import Any, TypeGuard

import httpx
import pytest
import requests
import schemathesis
from schemathesis import Case
from schemathesis.core import NotSet
from schemathesis.core.result import Ok

from tests.live import LiveServer, live_server

TOKEN = "fuzz-token-7"
WRONG_TOKEN = "not-" + TOKEN
MIN_REQUESTS = 5_000
SEED = 20_260_509

SQUARE = [[0.0, 0.0], [40.0, 0.0], [40.0, 40.0], [0.0, 40.0]]
# a calibration by point pairs: 1 px = 0.5 mm, the table's origin at pixel (100, 170), y up
ROBOT = {"table_to_base": {"x_mm": 400.0, "y_mm": -100.0, "z_mm": 0.0, "yaw_deg": 90.0}}
CORNERS_MM = ((0, 0), (80, 0), (80, 60), (0, 60))
PAIRS = [{"px": [100.0 + 2 * x, 170.0 - 2 * y], "table_mm": [x, y]} for x, y in CORNERS_MM]

# Examples per operation in the fuzzing phase (Hypothesis' max_examples). The cheap operations (a
# lookup, a refusal) carry the count; each of the expensive ones costs 0.1 s to seconds per request.
CHEAP = 550
EXAMPLES: dict[str, int] = {
    "POST /v1/cages": 120,
    "GET /v1/cages/{result_id}/plot.png": 20,
    "GET /v1/cages/{result_id}/view": 15,
    "POST /v1/models": 10,
    "POST /v1/models/{version}/default": 40,
    "POST /v1/objects": 40,
    "GET /v1/objects/{name}": 60,
    "POST /v1/calibrations": 120,
}

CHECKS = (
    "not_a_server_error",
    "status_code_conformance",
    "content_type_conformance",
    "response_schema_conformance",
    "response_headers_conformance",
    "negative_data_rejection",
    "ignored_auth",
    "unsupported_method",
    "allow_header_conformance",
    "missing_required_header",
)


class CountingSession(requests.Session):
    """Every request schemathesis sends, its auth probes included, goes through ``send``: counted
    there, with the time spent, under the operation being fuzzed."""

    def __init__(self) -> None:
        super().__init__()
        self.operation = "setup"
        self.sent: Counter[str] = Counter()
        self.seconds: dict[str, float] = defaultdict(float)
        self.statuses: dict[str, Counter[int]] = defaultdict(Counter)
        self.span: dict[str, tuple[float, float]] = {}

    def send(self, request: requests.PreparedRequest, **kwargs: Any) -> requests.Response:
        started = time.perf_counter()
        try:
            response = super().send(request, **kwargs)
        finally:
            self.sent[self.operation] += 1
            self.seconds[self.operation] += time.perf_counter() - started
        self.statuses[self.operation][response.status_code] += 1
        now = time.perf_counter()
        self.span[self.operation] = (self.span.get(self.operation, (started, now))[0], now)
        return response

    def report(self) -> str:
        lines = [f"{'operation':<40} {'requests':>8} {'served s':>8} {'wall s':>7}  statuses"]
        for operation, seconds in sorted(self.seconds.items(), key=lambda item: -item[1]):
            statuses = " ".join(f"{s}:{n}" for s, n in sorted(self.statuses[operation].items()))
            first, last = self.span[operation]
            lines.append(
                f"{operation:<40} {self.sent[operation]:>8} {seconds:>8.1f} {last - first:>7.1f}  {statuses}"
            )
        first = min(start for start, _ in self.span.values())
        last = max(end for _, end in self.span.values())
        lines.append(
            f"{'total':<40} {self.sent.total():>8} {sum(self.seconds.values()):>8.1f} {last - first:>7.1f}"
        )
        return "\n".join(lines)


def fuzz_config(known: dict[str, list[str]]) -> schemathesis.Config:
    """Schemathesis' settings. ``known`` maps parameters ("path.result_id", "body.calibration") to
    real ids they take half the time, so lookups reach their found paths and not only 404."""
    known = {name: values for name, values in known.items() if values}
    return schemathesis.Config.from_dict(
        {
            "seed": SEED,
            "generation": {"deterministic": True, "database": "none", "max-examples": CHEAP},
            "checks": {"enabled": False} | {name: {"enabled": True} for name in CHECKS},
            "auth": {"openapi": {"bearer": {"bearer": TOKEN}}},
            "phases": {"stateful": {"enabled": False}},
            "suppress-health-check": ["too_slow", "filter_too_much", "data_too_large"],
            "dictionaries": {key.replace(".", "-"): {"values": values} for key, values in known.items()},
            "parameters": {key: {"dictionary": key.replace(".", "-"), "probability": 0.5} for key in known},
            "operations": [
                {"include-name": name, "generation": {"max-examples": examples}}
                for name, examples in EXAMPLES.items()
            ],
        }
    )


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    folder = tmp_path_factory.mktemp("fuzz")
    env = {
        # a coarse grid and a small physics budget: a cage costs tens of ms, not seconds
        "CAGENET_GRID": "[21, 21, 36]",
        "CAGENET_VERIFY_SAMPLES": "2",
        "CAGENET_VERIFY_TIME_BUDGET_S": "1",
        # an upload answers 202 rather than wait for its labels; a long polygon is a 413 before geometry
        "CAGENET_SYNC_LABEL_SECONDS": "0.5",
        "CAGENET_MAX_POLYGON_VERTICES": "500",
        # labels of fuzzed objects stay out of the user's cache
        "CAGENET_LABEL_CACHE": str(folder / "labels"),
        "CAGENET_RESULTS_DIR": str(folder / "results"),
    }
    with live_server(folder, token=TOKEN, env=env) as server:
        yield server


def known_resources(server: LiveServer) -> dict[str, list[str]]:
    """Real ids for the path parameters, so lookups reach their found paths, not only 404."""
    auth = {"Authorization": f"Bearer {TOKEN}"}
    with httpx.Client(base_url=server.url, headers=auth, timeout=120) as client:

        def post(path: str, body: dict[str, Any]) -> dict[str, Any]:
            response = client.post(path, json=body)
            assert response.status_code in (200, 201, 202), response.text
            doc: dict[str, Any] = response.json()
            return doc

        post("/v1/calibrations", {"name": "fuzzcell", "pairs": PAIRS, "robot": ROBOT})
        results = [
            post("/v1/cages", {"polygon_mm": SQUARE, "method": method} | extra)["id"]
            for method, extra in (("both", {}), ("learned", {}), ("analytic", {"calibration": "fuzzcell"}))
        ]
        added = post("/v1/objects", {"name": "fuzzbrick", "views": [{"polygon_mm": SQUARE}]})
    return {
        "path.result_id": results,
        # and the versions POST /v1/models trains before (versions are numbered in sequence)
        "path.version": ["v0001", "v0002", "v0003", "v0004"],
        "path.name": ["fuzzbrick", "fuzzcell"],
        # a 201 (labelled in time) has no job to name
        "path.job_id": [added["job"]["id"]] if added["job"] else [],
        "body.model_version": ["v0001"],
        "body.calibration": ["fuzzcell", "fuzzcell@v0001"],
    }


@pytest.fixture(scope="module")
def session() -> Iterator[CountingSession]:
    with CountingSession() as counting:
        yield counting


@pytest.fixture(scope="module")
def api_schema(live: LiveServer) -> schemathesis.BaseSchema:
    config = fuzz_config(known_resources(live))
    return schemathesis.openapi.from_url(f"{live.url}/openapi.json", config=config)


@pytest.fixture(autouse=True)
def _node_id_for_schemathesis(request: pytest.FixtureRequest) -> None:
    # schemathesis' fixture-loaded schemas (4.32) read and rename ``Node._nodeid``, which pytest 9.2
    # no longer has: give them one (its renames then only reach schemathesis' own reports)
    if not hasattr(request.node, "_nodeid"):
        request.node._nodeid = request.node.nodeid


schema = schemathesis.pytest.from_fixture("api_schema")


def is_points(value: object) -> TypeGuard[list[list[float]]]:
    return (
        isinstance(value, list)
        and len(value) >= 3
        and all(
            isinstance(p, list)
            and len(p) == 2
            and all(isinstance(v, int | float) and not isinstance(v, bool) for v in p)
            for p in value
        )
    )


def star_shaped(points: list[list[float]]) -> list[list[float]]:
    """The same vertices in angular order about their mean: a simple polygon unless points repeat."""
    cx = sum(x for x, _ in points) / len(points)
    cy = sum(y for _, y in points) / len(points)
    return sorted(points, key=lambda p: math.atan2(p[1] - cy, p[0] - cx))


def checksum(*parts: object) -> int:
    """A choice made from a case's own data, so that Hypothesis replaying the case makes it again
    (``parts`` must have a stable repr: no object addresses)."""
    return zlib.crc32(repr(parts).encode())


def simplify(holder: dict[str, Any]) -> None:
    points = holder.get("polygon_mm")
    if is_points(points) and checksum(points) % 2 == 0:
        holder["polygon_mm"] = star_shaped(points)


@schema.parametrize()
def test_the_service_keeps_its_openapi_contract(case: Case[Any], session: CountingSession) -> None:
    body = case.body
    # Random vertices mostly make a self-intersecting polygon (422 at once): those of every other
    # polygon are put in angular order, so that geometry, learning, physics and labelling also run on
    # simple shapes nobody drew.
    if case.operation.label == "POST /v1/cages" and isinstance(body, dict):
        simplify(body)
    if case.operation.label == "POST /v1/objects" and isinstance(body, dict):
        views = body.get("views")
        for view in views if isinstance(views, list) else []:
            if isinstance(view, dict):
                simplify(view)
    # Training on the extended knowledge base labels 101 views first: a minute on a cold label cache.
    # Its request is the paper one with another name from the same enum: it is trained as that.
    if (
        case.operation.label == "POST /v1/models"
        and isinstance(body, dict)
        and body.get("knowledge_base") == "extended"
    ):
        body["knowledge_base"] = "paper"
    # Writes come with the token, without one or with a malformed header (both generated); those
    # with the token whose data has a checksum divisible by 4 carry a wrong one instead (403).
    headers, data = case.headers, None if isinstance(case.body, NotSet) else case.body
    if (
        isinstance(headers, MutableMapping)
        and headers.get("Authorization") == f"Bearer {TOKEN}"
        and checksum(case.operation.label, case.path_parameters, case.query, data) % 4 == 0
    ):
        headers["Authorization"] = f"Bearer {WRONG_TOKEN}"
    session.operation = case.operation.label
    case.call_and_validate(session=session, timeout=120)


def test_every_operation_was_fuzzed_enough(
    session: CountingSession,
    api_schema: schemathesis.BaseSchema,
    capsys: pytest.CaptureFixture[str],
    request: pytest.FixtureRequest,
) -> None:
    fuzzing = "test_the_service_keeps_its_openapi_contract"  # by name: schemathesis wraps the function
    if not any(item.name == fuzzing for item in request.session.items):
        pytest.skip(f"counts the requests of {fuzzing}, which is not selected")
    with capsys.disabled():
        print(f"\nAPI fuzzing, requests sent and time spent waiting for the service:\n{session.report()}")
    assert session.sent.total() >= MIN_REQUESTS
    results = list(api_schema.get_all_operations())
    operations = [result.ok() for result in results if isinstance(result, Ok)]
    assert len(operations) == len(results), "some operations of the document do not load"
    assert {operation.label for operation in operations} == set(session.sent)
    writes: Counter[int] = Counter()
    for operation in operations:
        if operation.definition.raw.get("security"):  # a write: refused without the token
            statuses = session.statuses[operation.label]
            assert 401 in statuses, (operation.label, statuses)
            writes += statuses
    assert 403 in writes, "no write was sent with a wrong token"
    assert any(status < 300 for status in writes), "no write was accepted with the token"
