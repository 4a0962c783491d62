"""GET /v1/cages/{id}/view through the application (FastAPI TestClient)."""

from __future__ import annotations

import shutil
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from app.api import Settings, create_app
from tests.viewer.conftest import GRID, L_CONNECTOR, REPO

MakeClient = Callable[..., TestClient]


@pytest.fixture
def make_client(tmp_path: Path) -> Iterator[MakeClient]:
    store = tmp_path / "model_store"
    shutil.copytree(REPO / "model_store", store, ignore=shutil.ignore_patterns("store.lock", ".results"))
    clients: list[TestClient] = []

    def make(**overrides: Any) -> TestClient:
        settings = {"store": store, "grid": GRID, "results_dir": tmp_path / "results"} | overrides
        client = TestClient(create_app(Settings(**settings)), raise_server_exceptions=False)  # type: ignore[arg-type]
        client.__enter__()
        clients.append(client)
        return client

    yield make
    for client in clients:
        client.__exit__(None, None, None)


def _cage(client: TestClient, method: str = "analytic") -> dict[str, Any]:
    response = client.post("/v1/cages", json={"polygon_mm": L_CONNECTOR, "method": method})
    assert response.status_code == 200, response.text
    doc: dict[str, Any] = response.json()
    return doc


def _assert_page(response: Any) -> str:
    assert response.status_code == 200, response.text
    assert response.headers["content-type"].startswith("text/html")
    html: str = response.text
    assert "window.__VISER_EMBED_DATA__=" in html
    assert "<canvas" not in html.split("__VISER_EMBED_DATA__")[0][-200:]  # the client draws it, not us
    return html


def test_view_returns_a_self_contained_page(make_client: MakeClient) -> None:
    client = make_client()
    doc = _cage(client)
    assert doc["links"]["view"] == f"/v1/cages/{doc['id']}/view"
    html = _assert_page(client.get(doc["links"]["view"]))
    # self-contained: no script or stylesheet fetched from elsewhere
    assert 'src="http' not in html and 'href="http' not in html


def test_view_of_a_result_another_worker_computed_is_recomputed(
    make_client: MakeClient, tmp_path: Path
) -> None:
    first = make_client()
    doc = _cage(first)
    other = make_client()  # same results folder, empty memory: like a second worker
    assert other.app.state.cagenet.results.outcome(doc["id"]) is None  # type: ignore[attr-defined]
    _assert_page(other.get(f"/v1/cages/{doc['id']}/view"))


def test_view_of_a_learned_only_result(make_client: MakeClient) -> None:
    client = make_client()
    doc = _cage(client, "learned")
    assert "analytic" not in doc["caging_set"]
    _assert_page(client.get(f"/v1/cages/{doc['id']}/view"))


@pytest.mark.parametrize(
    ("result_id", "slug"),
    [
        ("0123456789abcdef0123456789abcdef", "unknown-result"),
        ("not-an-id", "unknown-result"),
        ("..%2F..%2Fetc", "not-found"),  # no such route once decoded
    ],
)
def test_view_of_an_unknown_result_is_a_404_problem(
    make_client: MakeClient, result_id: str, slug: str
) -> None:
    response = make_client().get(f"/v1/cages/{result_id}/view")
    assert response.status_code == 404
    assert response.headers["content-type"].startswith("application/problem+json")
    body = response.json()
    assert body["type"] == f"urn:cagenet:problem:{slug}"
    assert body["status"] == 404 and body["title"] and body["detail"]


def test_repeated_views_leak_no_threads(make_client: MakeClient) -> None:
    client = make_client()
    doc = _cage(client)
    _assert_page(client.get(f"/v1/cages/{doc['id']}/view"))
    baseline = threading.active_count()
    for _ in range(4):
        _assert_page(client.get(f"/v1/cages/{doc['id']}/view"))
    assert threading.active_count() <= baseline


def test_view_is_in_the_openapi_document(make_client: MakeClient) -> None:
    spec = make_client().get("/openapi.json").json()
    operation = spec["paths"]["/v1/cages/{result_id}/view"]["get"]
    assert "text/html" in operation["responses"]["200"]["content"]
    assert "application/problem+json" in operation["responses"]["404"]["content"]
