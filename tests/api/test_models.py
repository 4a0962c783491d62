"""/v1/models: list, inspect, train, promote (picked up without a restart), delete; refusal of damage."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from tests.api.conftest import RECTANGLE, MakeClient, assert_problem


def test_list_and_inspect(client: TestClient) -> None:
    listing = client.get("/v1/models").json()
    assert listing["default"] == "v0001"
    (row,) = listing["versions"]
    assert row["valid"] and row["is_default"] and row["knowledge_base"]["name"] == "paper"
    assert row["metadata"] is None, "the list stays small; the version's own page has the metadata"
    full = client.get("/v1/models/v0001").json()
    assert full["metadata"]["knowledge_base"]["name"] == "paper"
    missing = assert_problem(client.get("/v1/models/v0999"), 404, "unknown-model-version")
    assert "/tmp" not in missing["detail"] and "pytest" not in missing["detail"], "no server paths"
    assert_problem(client.get("/v1/models/latest"), 422, "invalid-input")


def _forge_copy(store: Path, version: str) -> None:
    """A copy of v0001 under another name: its sealed manifest names v0001, so it must be refused."""
    shutil.copytree(store / "versions" / "v0001", store / "versions" / version)


def test_a_damaged_default_is_refused_and_the_last_good_one_served(client: TestClient, store: Path) -> None:
    assert client.get("/readyz").json()["model_version"] == "v0001"
    _forge_copy(store, "v0002")
    (store / "default").write_text("v0002\n")
    r = client.post("/v1/cages", json={"polygon_mm": RECTANGLE, "method": "learned"})
    assert r.status_code == 200 and r.json()["model_version"] == "v0001"
    ready = client.get("/readyz").json()
    assert ready["ready"] and ready["model_version"] == "v0001" and "v0002 refused" in ready["detail"]
    assert_problem(client.post("/v1/models/v0002/default"), 409, "corrupt-model")
    listing = client.get("/v1/models").json()
    assert {v["version"]: v["valid"] for v in listing["versions"]} == {"v0001": True, "v0002": False}


def test_a_damaged_default_at_start_is_not_ready(make_client: MakeClient, store: Path) -> None:
    arrays = store / "versions" / "v0001" / "arrays.npz"
    data = bytearray(arrays.read_bytes())
    data[len(data) // 2] ^= 0x01
    arrays.write_bytes(bytes(data))
    client = make_client()
    r = client.get("/readyz")
    assert r.status_code == 503 and not r.json()["ready"] and "sha256" in r.json()["detail"]
    refused = client.post("/v1/cages", json={"polygon_mm": RECTANGLE, "method": "learned"})
    assert_problem(refused, 503, "corrupt-model")
    assert "retry-after" not in refused.headers  # damage does not pass by itself: no retry loop


def test_delete_rules(client: TestClient) -> None:
    assert_problem(client.delete("/v1/models/v0001"), 409, "conflict")
    assert_problem(client.delete("/v1/models/v0007"), 404, "unknown-model-version")
    assert_problem(client.delete("/v1/models/v1"), 422, "invalid-input")


@pytest.mark.slow
def test_train_promote_predict_delete(client: TestClient) -> None:
    r = client.post("/v1/models", json={"knowledge_base": "paper", "hyperparameters": {"latent_k": 3}})
    assert r.status_code == 201, r.text
    version = r.json()["version"]
    assert r.headers["location"] == f"/v1/models/{version}" and version == "v0002"
    assert r.json()["metadata"]["model"]["hyperparameters"]["latent_k"] == 3
    assert not r.json()["is_default"]
    pinned = client.post(
        "/v1/cages", json={"polygon_mm": RECTANGLE, "method": "learned", "model_version": version}
    )
    assert pinned.json()["model_version"] == version
    promoted = client.post(f"/v1/models/{version}/default")
    assert promoted.status_code == 200 and promoted.json()["is_default"]
    # picked up by the next request, no restart
    after = client.post("/v1/cages", json={"polygon_mm": RECTANGLE, "method": "learned"}).json()
    assert after["model_version"] == version
    assert client.get("/readyz").json()["model_version"] == version
    assert client.post("/v1/models/v0001/default").status_code == 200
    assert client.delete(f"/v1/models/{version}").status_code == 204
    assert [v["version"] for v in client.get("/v1/models").json()["versions"]] == ["v0001"]


def test_train_validation(client: TestClient) -> None:
    for body in (
        {"knowledge_base": "mine"},
        {"hyperparameters": {"latent_k": 0}},
        {"hyperparameters": {"mu": -1}},
        {"hyperparameters": {"design": "cubic"}},
        {"epochs": 3},
    ):
        assert_problem(client.post("/v1/models", json=body), 422, "validation")


def test_writes_need_the_token_when_one_is_set(make_client: MakeClient) -> None:
    client = make_client(api_token="s3cret")
    writes: list[tuple[str, str, dict[str, object]]] = [
        ("post", "/v1/models", {"json": {}}),
        ("post", "/v1/models/v0001/default", {}),
        ("delete", "/v1/models/v0001", {}),
        ("post", "/v1/objects", {"json": {}}),
        ("delete", "/v1/objects/thing", {}),
    ]
    for method, path, kwargs in writes:
        missing = getattr(client, method)(path, **kwargs)
        assert_problem(missing, 401, "unauthorized")
        assert missing.headers["www-authenticate"].startswith("Bearer")
        wrong = getattr(client, method)(path, headers={"Authorization": "Bearer guess"}, **kwargs)
        assert_problem(wrong, 403, "forbidden")
        basic = getattr(client, method)(path, headers={"Authorization": "Basic czNjcmV0"}, **kwargs)
        assert_problem(basic, 401, "unauthorized")
    ok = client.post("/v1/models/v0001/default", headers={"Authorization": "Bearer s3cret"})
    assert ok.status_code == 200
    # reads and predictions stay open
    assert client.get("/v1/models").status_code == 200
    assert client.post("/v1/cages", json={"polygon_mm": RECTANGLE, "method": "learned"}).status_code == 200
    assert client.get("/v1/info").json()["auth_required_for_writes"] is True
