"""An application per test over a private copy of the shipped model store, on a coarse grid (fast)."""

from __future__ import annotations

import shutil
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.api import Settings, create_app

REPO = Path(__file__).resolve().parents[2]
GRID = (41, 41, 90)
RECTANGLE = [[0.0, 0.0], [60.0, 0.0], [60.0, 30.0], [0.0, 30.0]]


@pytest.fixture
def store(tmp_path: Path) -> Path:
    target = tmp_path / "model_store"
    shutil.copytree(REPO / "model_store", target)
    return target


MakeClient = Callable[..., TestClient]


@pytest.fixture
def make_client(store: Path, tmp_path: Path) -> Iterator[MakeClient]:
    clients: list[TestClient] = []

    def make(**overrides: Any) -> TestClient:
        settings = {
            "store": store,
            "grid": GRID,
            "results_dir": tmp_path / "results",
            "sync_label_seconds": 60.0,
        } | overrides
        client = TestClient(create_app(Settings(**settings)), raise_server_exceptions=False)  # type: ignore[arg-type]
        client.__enter__()
        clients.append(client)
        return client

    yield make
    for client in clients:
        client.__exit__(None, None, None)


@pytest.fixture
def client(make_client: MakeClient) -> TestClient:
    return make_client()


def png(image: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", image)
    assert ok
    return bytes(buf)


def scene(*boxes: tuple[int, int, int, int], size: tuple[int, int] = (320, 240)) -> bytes:
    """A light table with dark filled rectangles (x, y, w, h px) on it, as PNG bytes."""
    w, h = size
    image = np.full((h, w, 3), 215, np.uint8)
    for x, y, bw, bh in boxes:
        cv2.rectangle(image, (x, y), (x + bw - 1, y + bh - 1), (40, 50, 60), thickness=-1)
    return png(image)


def assert_problem(response: Any, status: int, slug: str) -> dict[str, Any]:
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith("application/problem+json")
    body: dict[str, Any] = response.json()
    assert body["status"] == status
    assert body["type"] == f"urn:cagenet:problem:{slug}", body
    assert body["title"] and body["detail"]
    return body
