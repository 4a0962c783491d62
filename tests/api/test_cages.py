"""POST /v1/cages, GET /v1/cages/{id} and its plot: every success and error path of SPEC §7."""

from __future__ import annotations

import gc
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.api import Settings, create_app
from app.pipeline import CageRequest, recompute_exact, run_cage
from tests.api.conftest import GRID, RECTANGLE, MakeClient, assert_problem, png, scene


def test_polygon_analytic_equals_the_core(client: TestClient) -> None:
    r = client.post("/v1/cages", json={"polygon_mm": RECTANGLE, "method": "analytic", "pin_radius_mm": 1.0})
    assert r.status_code == 200, r.text
    doc = r.json()
    direct = run_cage(CageRequest(polygon_mm=RECTANGLE, pin_radius_mm=1.0, grid_shape=GRID)).document
    assert doc["caging_set"]["analytic"] == direct["caging_set"]["analytic"]
    assert doc["pin_configurations"] == direct["pin_configurations"]
    assert doc["method"] == "analytic" and doc["model_version"] is None
    assert set(doc["links"]) == {"self", "plot", "view"}
    assert doc["timings_ms"]["total"] > 0


def test_both_adds_the_learned_set_and_its_agreement(client: TestClient) -> None:
    doc = client.post("/v1/cages", json={"polygon_mm": RECTANGLE}).json()  # default method: both
    assert doc["method"] == "both"
    assert set(doc["caging_set"]) == {"analytic", "learned"}
    assert doc["model_version"] == "v0001"
    assert 0.0 <= doc["agreement"]["iou"] <= 1.0
    assert doc["similarities"]["top"], "the similarities the prediction rests on"


def test_learned_only_has_no_plot(client: TestClient) -> None:
    doc = client.post("/v1/cages", json={"polygon_mm": RECTANGLE, "method": "learned"}).json()
    assert set(doc["caging_set"]) == {"learned"} and "plot" not in doc["links"]
    assert_problem(client.get(f"/v1/cages/{doc['id']}/plot.png"), 409, "no-analytic-result")


def test_image_upload_gives_the_silhouette_in_mm_and_pins_in_px(client: TestClient) -> None:
    data = scene((100, 80, 120, 60))
    r = client.post(
        "/v1/cages",
        files={"image": ("part.png", data, "image/png")},
        data={"mm_per_px": "0.5", "method": "analytic", "roi": "10,10,300,220"},
    )
    assert r.status_code == 200, r.text
    doc = r.json()
    image = doc["object"]["image"]
    assert image["image_size"] == [320, 240] and image["mm_per_px"] == 0.5
    assert doc["object"]["area_mm2"] == pytest.approx(120 * 60 * 0.25, rel=0.03)
    direct = run_cage(
        CageRequest(image=data, mm_per_px=0.5, roi=(10, 10, 300, 220), grid_shape=GRID)
    ).document
    assert doc["caging_set"]["analytic"]["stable_config"] == direct["caging_set"]["analytic"]["stable_config"]
    assert doc["pin_configurations"] == direct["pin_configurations"]


def test_a_mask_alone_is_an_image(client: TestClient) -> None:
    mask = np.zeros((200, 200), np.uint8)
    mask[50:150, 70:130] = 255
    r = client.post(
        "/v1/cages", files={"mask": ("m.png", png(mask), "image/png")}, data={"method": "analytic"}
    )
    assert r.status_code == 200, r.text
    assert r.json()["object"]["area_mm2"] == pytest.approx(100 * 60, rel=0.03)


def test_recent_results_are_served_by_id_and_from_the_shared_folder(
    client: TestClient, make_client: MakeClient
) -> None:
    doc = client.post("/v1/cages", json={"polygon_mm": RECTANGLE, "method": "analytic"}).json()
    again = client.get(doc["links"]["self"])
    assert again.status_code == 200 and again.json() == doc
    plot = client.get(doc["links"]["plot"])
    assert plot.status_code == 200 and plot.headers["content-type"] == "image/png"
    assert plot.content.startswith(b"\x89PNG")
    # another worker (same results folder, empty memory) reads the document and redraws the plot
    other = make_client()
    assert other.get(doc["links"]["self"]).json() == doc
    redrawn = other.get(doc["links"]["plot"])
    assert redrawn.status_code == 200 and redrawn.content.startswith(b"\x89PNG")


@pytest.mark.parametrize(
    ("result_id", "slug"),
    [("0" * 32, "unknown-result"), ("not-an-id", "unknown-result"), ("..%2F..%2Fetc%2Fpasswd", "not-found")],
)
def test_unknown_results_are_404(client: TestClient, result_id: str, slug: str) -> None:
    assert_problem(client.get(f"/v1/cages/{result_id}"), 404, slug)
    assert_problem(client.get(f"/v1/cages/{result_id}/plot.png"), 404, slug)


def test_results_are_bounded(make_client: MakeClient, tmp_path: Path) -> None:
    client = make_client(recent_results=3, recent_outcomes=1, results_dir=tmp_path / "bounded")
    ids = [
        client.post("/v1/cages", json={"polygon_mm": RECTANGLE, "method": "analytic"}).json()["id"]
        for _ in range(4)
    ]
    results = client.app.state.cagenet.results  # type: ignore[attr-defined]
    assert len(results) == 1, "in memory: the last recent_outcomes only"
    assert [results.outcome(i) is not None for i in ids] == [False, False, False, True], (
        "the g landscape (~10 MB) of the last recent_outcomes only"
    )
    # on disk: the last recent_results documents (pruned in batches, so at least those)
    assert all(client.get(f"/v1/cages/{i}").status_code == 200 for i in ids[1:])
    # an older result is still served and plotted (recomputed from its document)
    assert client.get(f"/v1/cages/{ids[1]}").status_code == 200
    assert client.get(f"/v1/cages/{ids[1]}/plot.png").content.startswith(b"\x89PNG")


def test_a_plot_leaves_no_figure_for_the_collector(client: TestClient) -> None:
    """A matplotlib figure is cyclic garbage once drawn; left to the collector's schedule, tens of them
    piled up in a worker under load (+150 MB). The route collects it before answering."""
    result_id = client.post("/v1/cages", json={"polygon_mm": RECTANGLE, "method": "analytic"}).json()["id"]
    assert client.get(f"/v1/cages/{result_id}/plot.png").status_code == 200  # matplotlib imported
    gc.collect()
    assert client.get(f"/v1/cages/{result_id}/plot.png").status_code == 200
    left = gc.collect()
    assert left < 2_000, f"{left:,} unreachable objects after a plot (a figure is ~10,000)"


def test_the_workers_start_up_objects_are_frozen_while_it_serves(make_client: MakeClient) -> None:
    # what makes the collection after a plot cheap (a few ms instead of ~100)
    gc.unfreeze()
    client = make_client()
    assert gc.get_freeze_count() > 10_000
    client.__exit__(None, None, None)
    assert gc.get_freeze_count() == 0


def test_a_stored_document_recomputes_to_the_same_result(client: TestClient) -> None:
    body = {"polygon_mm": RECTANGLE, "method": "analytic", "clearance_mm": 6.0, "stroke_mm": 90.0}
    doc = client.post("/v1/cages", json=body).json()
    assert doc["request"]["clearance_mm"] == 6.0 and doc["request"]["stroke_mm"] == 90.0
    again = recompute_exact(doc).document
    assert again["caging_set"]["analytic"] == doc["caging_set"]["analytic"]
    assert again["pin_configurations"] == doc["pin_configurations"]


def _png_header(width: int, height: int) -> bytes:
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    chunk = b"IHDR" + ihdr
    return b"\x89PNG\r\n\x1a\n" + struct.pack(">I", len(ihdr)) + chunk + struct.pack(">I", zlib.crc32(chunk))


@pytest.mark.parametrize(
    ("data", "status", "slug"),
    [
        (b"\x89PNG\r\n\x1a\n" + b"\0" * 20, 400, "undecodable"),
        (b"hello, I am a text file", 415, "unsupported-type"),
        (b"", 400, "undecodable"),
        (_png_header(20_000, 20_000) + b"\0" * 64, 413, "too-large"),
    ],
    ids=["truncated", "text", "empty", "pixel-bomb"],
)
def test_bad_images(client: TestClient, data: bytes, status: int, slug: str) -> None:
    r = client.post("/v1/cages", files={"image": ("x.png", data, "image/png")}, data={"method": "analytic"})
    assert_problem(r, status, slug)


@pytest.mark.parametrize(
    ("boxes", "slug"),
    [
        ((), "no-object"),
        (((40, 60, 80, 80), (200, 60, 80, 80)), "several-objects"),
        (((0, 60, 120, 80),), "object-cut"),
        (((150, 110, 3, 3),), "object-too-small"),
    ],
)
def test_segmentation_outcomes_are_422(client: TestClient, boxes: tuple, slug: str) -> None:  # type: ignore[type-arg]
    r = client.post(
        "/v1/cages", files={"image": ("x.png", scene(*boxes), "image/png")}, data={"method": "analytic"}
    )
    body = assert_problem(r, 422, slug)
    if slug == "several-objects":
        assert body["count"] == 2 and len(body["bboxes"]) == 2


@pytest.mark.parametrize(
    ("form", "field"),
    [
        ({"mm_per_px": "-1"}, "mm_per_px"),
        ({"mm_per_px": "nan"}, "mm_per_px"),
        ({"pin_radius_mm": "-0.5"}, "pin_radius_mm"),
        ({"method": "guess"}, "method"),
        ({"roi": "1,2,3"}, "roi"),
        ({"colour": "red"}, "colour"),
    ],
)
def test_bad_form_fields_are_validation_problems(
    client: TestClient, form: dict[str, str], field: str
) -> None:
    r = client.post("/v1/cages", files={"image": ("x.png", scene((100, 80, 60, 40)), "image/png")}, data=form)
    body = assert_problem(r, 422, "validation")
    assert field in body["detail"] and body["errors"]


@pytest.mark.parametrize(
    "body",
    [
        {"polygon_mm": [[0, 0], [1, 1]]},
        {"polygon_mm": [[0, 0], [1, 0], [2, 0]]},  # zero area
        {"polygon_mm": [[0, 0], [10, 10], [10, 0], [0, 10]]},  # self-intersecting
        {"polygon_mm": RECTANGLE, "stroke_mm": 0},
        {"polygon_mm": RECTANGLE, "surprise": 1},
        {"points": RECTANGLE},
    ],
)
def test_bad_polygons_are_422(client: TestClient, body: dict) -> None:  # type: ignore[type-arg]
    r = client.post("/v1/cages", json=body)
    assert r.status_code == 422 and r.headers["content-type"].startswith("application/problem+json"), r.text


def test_not_json_and_unsupported_media_types(client: TestClient) -> None:
    r = client.post("/v1/cages", content=b"{nope", headers={"content-type": "application/json"})
    assert_problem(r, 422, "validation")
    r = client.post("/v1/cages", content=b"GIF89a", headers={"content-type": "image/gif"})
    assert_problem(r, 415, "unsupported-type")
    r = client.post("/v1/cages", data={"method": "analytic"}, files={"other": ("a", b"x")})
    assert r.status_code == 422


def test_limits_from_settings(make_client: MakeClient) -> None:
    client = make_client(max_request_bytes=5_000, max_polygon_vertices=10)
    big = scene((100, 80, 60, 40), size=(640, 480)) + b"\0" * 10_000
    assert_problem(client.post("/v1/cages", files={"image": ("x.png", big, "image/png")}), 413, "too-large")
    circle = [[np.cos(t), np.sin(t)] for t in np.linspace(0, 2 * np.pi, 20, endpoint=False)]
    assert_problem(client.post("/v1/cages", json={"polygon_mm": circle}), 413, "too-large")
    small_pixels = make_client(max_image_pixels=10_000)
    r = small_pixels.post("/v1/cages", files={"image": ("x.png", scene((100, 80, 60, 40)), "image/png")})
    assert_problem(r, 413, "too-large")


def test_unknown_model_version_is_404_and_a_bad_name_422(client: TestClient) -> None:
    r = client.post(
        "/v1/cages", json={"polygon_mm": RECTANGLE, "method": "learned", "model_version": "v0042"}
    )
    detail = assert_problem(r, 404, "unknown-model-version")["detail"]
    assert "<store>" in detail and "/tmp" not in detail, "the server's paths stay on the server"
    r = client.post(
        "/v1/cages", json={"polygon_mm": RECTANGLE, "method": "learned", "model_version": "../v1"}
    )
    assert_problem(r, 422, "invalid-input")


def test_no_model_is_503_but_analytic_still_works(tmp_path: Path) -> None:
    empty = tmp_path / "empty_store"
    client = TestClient(create_app(Settings(store=empty, grid=GRID)))
    r = client.post("/v1/cages", json={"polygon_mm": RECTANGLE, "method": "both"})
    body = assert_problem(r, 503, "no-model")
    assert "no default version" in body["detail"] and r.headers["retry-after"]
    assert client.post("/v1/cages", json={"polygon_mm": RECTANGLE, "method": "analytic"}).status_code == 200


def test_physics_verification_on_request(client: TestClient) -> None:
    pytest.importorskip("pymunk", reason="pymunk (the physics extra) is not installed")
    body = {"polygon_mm": RECTANGLE, "method": "analytic", "verify": "physics"}
    doc = client.post("/v1/cages", json=body).json()
    v = doc["verification"]
    assert v["engine"] == "pymunk" and v["starts_ok"] is True
    assert v["n_inside"] == v["n_outside"] == 20 and v["inside_x0_rate"] >= 0.95
    assert doc["timings_ms"]["verify"] > 0 and doc["request"]["verify"] == "physics"
    assert doc["caging_set"]["analytic"]["trust"]["trusted"] is True
    plain = client.post("/v1/cages", json={"polygon_mm": RECTANGLE, "method": "analytic"}).json()
    assert "verification" not in plain
    r = client.post("/v1/cages", json={**body, "method": "learned"})
    assert_problem(r, 422, "invalid-input")
    assert_problem(client.post("/v1/cages", json={**body, "verify": "maybe"}), 422, "validation")
