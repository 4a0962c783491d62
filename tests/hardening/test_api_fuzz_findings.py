"""What the API fuzzing (test_api_fuzz.py) found, each pinned by the request that found it.

Before the fixes: a 405 whose ``Allow`` named only some of the path's methods, a body FastAPI cannot
decode answering an undocumented 400, JSON ``true`` taken for the number 1 and ``"2"`` for 2,
coordinates the core refuses that the document allowed, writes behind a token that the document did
not say needed one, and a training request whose tiny ``bandwidth_factor`` crashed the fit (500)
instead of being refused. The static files' 405 guards the reach of the first fix.
"""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.api import Settings, create_app
from app.core.learning.mtkr import MTKRHyperparameters, TaskData, fit
from app.errors import InvalidInputError
from tests.api.conftest import RECTANGLE, assert_problem

REPO = Path(__file__).resolve().parents[2]
TOKEN = "findings-token"


def make_client(folder: Path, **settings: Any) -> TestClient:
    store = folder / "model_store"
    if not store.exists():
        shutil.copytree(REPO / "model_store", store, ignore=shutil.ignore_patterns(".results", "store.lock"))
    app = create_app(Settings(store=store, grid=(21, 21, 36), results_dir=folder / "results", **settings))
    return TestClient(app, raise_server_exceptions=False)


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    with make_client(tmp_path_factory.mktemp("findings")) as test_client:
        yield test_client


@pytest.mark.parametrize(
    ("method", "path", "allowed"),
    [
        ("OPTIONS", "/v1/models", "GET, POST"),
        ("PUT", "/v1/models/v0001", "GET, DELETE"),
        ("PATCH", "/v1/calibrations", "GET, POST"),
        ("PUT", "/v1/cages", "POST"),
    ],
)
def test_a_405_lists_every_method_of_the_path(
    client: TestClient, method: str, path: str, allowed: str
) -> None:
    response = client.request(method, path)
    assert_problem(response, 405, "method-not-allowed")
    assert response.headers["allow"] == allowed


def test_a_405_of_the_static_files_keeps_their_allow(client: TestClient) -> None:
    if not (REPO / "static" / "index.html").is_file():
        pytest.skip("no static folder beside the package")
    assert client.post("/static/index.html").headers["allow"] == "GET, HEAD"


def test_a_body_that_is_not_text_is_the_documented_400(client: TestClient) -> None:
    headers = {"Content-Type": "application/json"}
    response = client.post("/v1/models", content=b"\xff\x46", headers=headers)
    assert_problem(response, 400, "unparsable-body")
    paths = client.get("/openapi.json").json()["paths"]
    for path in ("/v1/models", "/v1/objects", "/v1/cages", "/v1/calibrations"):
        assert "400" in paths[path]["post"]["responses"], path


@pytest.mark.parametrize(
    ("path", "body"),
    [
        ("/v1/models", {"hyperparameters": {"mu": True}}),
        ("/v1/models", {"make_default": 1}),
        ("/v1/models", {"hyperparameters": {"latent_k": "3"}}),
        ("/v1/cages", {"polygon_mm": [[0, 0], [True, 0], [1, 1]], "method": "analytic"}),
        ("/v1/cages", {"polygon_mm": RECTANGLE, "method": "analytic", "stroke_mm": "150"}),
        ("/v1/objects", {"name": "brick", "views": [{"polygon_mm": RECTANGLE, "probability": True}]}),
    ],
)
def test_json_bodies_take_json_types_as_documented(client: TestClient, path: str, body: Any) -> None:
    assert_problem(client.post(path, json=body), 422, "validation")


def test_integers_still_count_as_numbers(client: TestClient) -> None:
    square = [[0, 0], [40, 0], [40, 40], [0, 40]]
    response = client.post("/v1/cages", json={"polygon_mm": square, "method": "analytic", "stroke_mm": 150})
    assert response.status_code == 200, response.text


def test_coordinates_have_the_documented_bound(client: TestClient) -> None:
    schema = client.get("/openapi.json").json()["components"]["schemas"]["CageJsonRequest"]
    coordinate = schema["properties"]["polygon_mm"]["items"]["items"]
    assert (coordinate["minimum"], coordinate["maximum"]) == (-1e6, 1e6)
    far = [[0.0, 0.0], [2e6, 0.0], [0.0, 1.0]]
    assert_problem(client.post("/v1/cages", json={"polygon_mm": far}), 422, "validation")


def test_the_writes_declare_the_token_they_need(tmp_path: Path) -> None:
    def secured(doc: dict[str, Any]) -> set[str]:
        return {
            f"{method.upper()} {path}"
            for path, operations in doc["paths"].items()
            for method, operation in operations.items()
            if operation.get("security") == [{"bearer": []}]
        }

    with make_client(tmp_path, api_token=TOKEN) as guarded:
        doc = guarded.get("/openapi.json").json()
        assert doc["components"]["securitySchemes"]["bearer"]["scheme"] == "bearer"
        writes = secured(doc)
        assert writes == {
            "POST /v1/models",
            "DELETE /v1/models/{version}",
            "POST /v1/models/{version}/default",
            "POST /v1/objects",
            "DELETE /v1/objects/{name}",
            "POST /v1/calibrations",
            "DELETE /v1/calibrations/{name}",
        }
        for label in writes:  # each one refuses a request without the token, and with a wrong one
            method, path = label.split()
            concrete = path.replace("{version}", "v0001").replace("{name}", "brick")
            assert_problem(guarded.request(method, concrete), 401, "unauthorized")
            wrong = {"Authorization": f"Bearer not-{TOKEN}"}
            assert_problem(guarded.request(method, concrete, headers=wrong), 403, "forbidden")
    with make_client(tmp_path) as open_writes:
        doc = open_writes.get("/openapi.json").json()
        assert secured(doc) == set() and "securitySchemes" not in doc["components"]


def test_a_bandwidth_whose_square_underflows_is_refused() -> None:
    # the fuzzer's bandwidth_factor 5e-324 on a knowledge base with a one-view object: the kernel's
    # 0/0 at that view's centre made the fit fail with an IndexError (500)
    rng = np.random.default_rng(0)
    tasks = [
        TaskData("one-view", rng.normal(size=(1, 3)) * 10, rng.normal(size=(1, 2))),
        TaskData("five-views", rng.normal(size=(5, 3)) * 10, rng.normal(size=(5, 2))),
    ]
    for factor in (5e-324, 1e-170):
        with pytest.raises(InvalidInputError, match="too small: its square underflows"):
            fit(tasks, MTKRHyperparameters(bandwidth_factor=factor, latent_k=1))
    fit(tasks, MTKRHyperparameters(bandwidth_factor=1e-150, latent_k=1))  # tiny, but its square is not 0
