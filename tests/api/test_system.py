"""Health, readiness, metrics, info, the OpenAPI document, and problem+json for unrouted requests."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient
from openapi_spec_validator import validate

from app.api import Settings
from tests.api.conftest import RECTANGLE, assert_problem


def test_health_and_info(client: TestClient) -> None:
    assert client.get("/healthz").json() == {"status": "ok"}
    ready = client.get("/readyz")
    assert ready.status_code == 200 and ready.json()["model_version"] == "v0001"
    info = client.get("/v1/info").json()
    assert info["default_model"] == "v0001" and info["api_version"] == "1"
    assert info["limits"]["max_image_pixels"] > 0 and info["auth_required_for_writes"] is False


def test_metrics_count_by_route_template_and_stage(client: TestClient) -> None:
    doc = client.post("/v1/cages", json={"polygon_mm": RECTANGLE, "method": "analytic"}).json()
    client.get(f"/v1/cages/{doc['id']}")
    client.get("/v1/cages/" + "f" * 32)
    r = client.get("/metrics")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/plain")
    text = r.text
    assert 'cagenet_http_requests_total{method="POST",route="/v1/cages",status="200"} 1.0' in text
    assert 'cagenet_http_requests_total{method="GET",route="/v1/cages/{result_id}",status="200"} 1.0' in text
    assert 'cagenet_http_requests_total{method="GET",route="/v1/cages/{result_id}",status="404"} 1.0' in text
    assert 'cagenet_stage_seconds_count{stage="floods"} 1.0' in text
    assert "cagenet_http_request_seconds_bucket" in text


def test_unrouted_requests_are_problems(client: TestClient) -> None:
    assert_problem(client.get("/v2/anything"), 404, "not-found")
    assert_problem(client.put("/v1/cages"), 405, "method-not-allowed")


def test_openapi_document_is_valid_and_complete(client: TestClient) -> None:
    doc = client.get("/openapi.json").json()
    validate(doc)
    paths = doc["paths"]
    expected = {
        "/v1/cages": {"post"},
        "/v1/cages/{result_id}": {"get"},
        "/v1/cages/{result_id}/plot.png": {"get"},
        "/v1/models": {"get", "post"},
        "/v1/models/{version}": {"get", "delete"},
        "/v1/models/{version}/default": {"post"},
        "/v1/objects": {"get", "post"},
        "/v1/objects/{name}": {"get", "delete"},
        "/v1/jobs/{job_id}": {"get"},
        "/healthz": {"get"},
        "/readyz": {"get"},
        "/metrics": {"get"},
        "/v1/info": {"get"},
    }
    for path, methods in expected.items():
        assert methods <= set(paths[path]), path
    schemas = doc["components"]["schemas"]
    for name in ("CageResult", "CageJsonRequest", "ObjectUpload", "Problem", "ModelInfo", "JobModel", "Info"):
        assert name in schemas, name
    post = paths["/v1/cages"]["post"]
    assert set(post["requestBody"]["content"]) == {"multipart/form-data", "application/json"}
    assert "application/problem+json" in post["responses"]["422"]["content"]


def test_settings_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CAGENET_PORT", "9123")
    monkeypatch.setenv("CAGENET_GRID", "[21, 21, 36]")
    monkeypatch.setenv("CAGENET_API_TOKEN", "s3cret-token")
    s = Settings()
    assert s.port == 9123 and s.grid == (21, 21, 36) and s.api_token is not None
    assert s.host == "127.0.0.1", "loopback unless asked"
    assert "s3cret" not in repr(s), "the token never shows in logs"
    monkeypatch.setenv("CAGENET_GRID", "[20, 21, 36]")
    with pytest.raises(ValueError, match="odd"):
        Settings()


@pytest.mark.parametrize("blank", ["", "   "])
def test_an_empty_token_is_refused_at_start(monkeypatch: pytest.MonkeyPatch, blank: str) -> None:
    monkeypatch.setenv("CAGENET_API_TOKEN", blank)
    with pytest.raises(ValueError, match="api_token is empty"):
        Settings()


def test_concurrent_requests_run_on_a_thread_safe_numba_layer(client: TestClient) -> None:
    """Requests run in a thread pool; numba's workqueue layer aborts on concurrent parallel launches."""
    from concurrent.futures import ThreadPoolExecutor

    import numba

    def one(_: int) -> int:
        r = client.post("/v1/cages", json={"polygon_mm": RECTANGLE, "method": "analytic"})
        status: int = r.status_code
        return status

    with ThreadPoolExecutor(4) as pool:
        assert list(pool.map(one, range(8))) == [200] * 8
    assert numba.threading_layer() in ("omp", "tbb")  # type: ignore[attr-defined]
