"""/v1/objects and /v1/jobs: add objects to the knowledge base, label them off the event loop."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
import trimesh
from fastapi.testclient import TestClient

from tests.api.conftest import MakeClient, assert_problem

SQUARE = [[0.0, 0.0], [40.0, 0.0], [40.0, 40.0], [0.0, 40.0]]
TRIANGLE = [[0.0, 0.0], [50.0, 0.0], [10.0, 30.0]]


def _upload(client: TestClient, name: str = "block", views: list | None = None) -> dict:  # type: ignore[type-arg]
    body = {"name": name, "description": "test block", "views": views or [{"polygon_mm": SQUARE}]}
    r = client.post("/v1/objects", json=body)
    assert r.status_code == 201, r.text
    assert r.headers["location"] == f"/v1/objects/{name}"
    return r.json()  # type: ignore[no-any-return]


def test_polygons_upload_list_get_delete(client: TestClient, store: Path) -> None:
    doc = _upload(
        client,
        views=[{"polygon_mm": SQUARE, "probability": 0.7}, {"polygon_mm": TRIANGLE, "probability": 0.3}],
    )
    assert doc["status"] == "labelled" and doc["kind"] == "polygons"
    assert [v["probability"] for v in doc["views"]] == [0.7, 0.3]
    assert doc["views"][0]["caged"] is True
    assert (store / "kb" / "block.json").is_file(), "uploads live in the store's kb folder"
    listing = client.get("/v1/objects").json()["objects"]
    assert [o["name"] for o in listing] == ["block"] and listing[0]["views"] is None
    assert client.get("/v1/objects/block").json()["views"] == doc["views"]
    assert_problem(
        client.post("/v1/objects", json={"name": "block", "views": [{"polygon_mm": SQUARE}]}), 409, "conflict"
    )
    assert client.delete("/v1/objects/block").status_code == 204
    assert_problem(client.get("/v1/objects/block"), 404, "unknown-object")
    assert_problem(client.delete("/v1/objects/block"), 404, "unknown-object")


def test_another_worker_sees_the_object(client: TestClient, make_client: MakeClient) -> None:
    doc = _upload(client)
    other = make_client()
    assert other.get("/v1/objects/block").json()["views"] == doc["views"]


@pytest.mark.parametrize(
    "body",
    [
        {"name": "../evil", "views": [{"polygon_mm": SQUARE}]},
        {"name": "a/b", "views": [{"polygon_mm": SQUARE}]},
        {"name": "x" * 65, "views": [{"polygon_mm": SQUARE}]},
        {"name": "ok", "views": []},
        {"name": "ok", "views": [{"polygon_mm": [[0, 0], [1, 1]]}]},
        {"name": "ok", "views": [{"polygon_mm": [[0, 0], [10, 10], [10, 0], [0, 10]]}]},
        {"name": "ok", "views": [{"polygon_mm": SQUARE, "probability": 2}]},
    ],
)
def test_bad_polygon_uploads_are_422_and_store_nothing(client: TestClient, store: Path, body: dict) -> None:  # type: ignore[type-arg]
    r = client.post("/v1/objects", json=body)
    assert r.status_code == 422 and r.headers["content-type"].startswith("application/problem+json"), r.text
    assert not [p for p in (store / "kb").iterdir() if p.name != "README.md" and not p.name.startswith(".")]


def _stl(mesh: trimesh.Trimesh) -> bytes:
    data = mesh.export(file_type="stl")
    assert isinstance(data, bytes)
    return data


def test_mesh_upload_is_labelled_as_a_job(make_client: MakeClient) -> None:
    client = make_client(sync_label_seconds=0.0)  # always answer 202 and let the client poll
    box = trimesh.creation.box((60.0, 30.0, 20.0))
    r = client.post("/v1/objects", data={"name": "box"}, files={"file": ("box.stl", _stl(box), "model/stl")})
    assert r.status_code == 202, r.text
    job = r.json()["job"]
    assert r.json()["status"] == "labelling" and job["links"]["self"] == f"/v1/jobs/{job['id']}"
    deadline = time.monotonic() + 120
    while True:
        state = client.get(job["links"]["self"]).json()
        if state["status"] in ("succeeded", "failed") or time.monotonic() > deadline:
            break
        time.sleep(0.1)
    assert state["status"] == "succeeded", state
    assert state["progress"]["done"] == state["progress"]["total"] > 0
    doc = client.get("/v1/objects/box").json()
    assert doc["status"] == "labelled" and doc["kind"] == "mesh"
    assert len(doc["views"]) == 3, "a box rests on three distinct faces"
    assert abs(sum(v["probability"] for v in doc["views"]) - 1.0) < 1e-6


@pytest.mark.parametrize(
    ("filename", "data", "status"),
    [
        ("notes.txt", b"hello, this is not a mesh", 415),
        ("broken.stl", b"solid x\nfacet normal 0 0 1\nendsolid", 422),
        ("open.stl", None, 422),
    ],
)
def test_bad_meshes(client: TestClient, filename: str, data: bytes | None, status: int) -> None:
    if data is None:  # a box with one face removed: no stable poses
        box = trimesh.creation.box((10.0, 10.0, 10.0))
        box.update_faces(list(range(len(box.faces) - 1)))
        data = _stl(box)
    r = client.post(
        "/v1/objects", data={"name": "thing"}, files={"file": (filename, data, "application/octet-stream")}
    )
    assert r.status_code == status and r.headers["content-type"].startswith("application/problem+json"), (
        r.text
    )
    assert_problem(client.get("/v1/objects/thing"), 404, "unknown-object")


def test_a_job_is_found_by_another_worker(make_client: MakeClient) -> None:
    first, second = make_client(sync_label_seconds=0.0), make_client()
    r = first.post("/v1/objects", json={"name": "plate", "views": [{"polygon_mm": TRIANGLE}]})
    assert r.status_code == 202, r.text
    link = r.json()["job"]["links"]["self"]
    deadline = time.monotonic() + 60
    while (state := second.get(link)).json()["status"] not in ("succeeded", "failed"):
        assert time.monotonic() < deadline, state.json()
        time.sleep(0.05)
    assert state.status_code == 200 and state.json()["status"] == "succeeded"


def test_unknown_job(client: TestClient) -> None:
    assert_problem(client.get("/v1/jobs/" + "0" * 32), 404, "unknown-job")


@pytest.mark.slow
def test_uploaded_objects_join_training(client: TestClient) -> None:
    _upload(client, name="square-block")
    r = client.post("/v1/models", json={"knowledge_base": "paper", "include_objects": True})
    assert r.status_code == 201, r.text
    kb = r.json()["metadata"]["knowledge_base"]
    assert kb["name"] == "paper+objects"
    assert "square-block" in [o["name"] for o in kb["objects"]]
