"""/v1/calibrations, POST /v1/cages with a calibration, and the URScript / waypoint exports."""

from __future__ import annotations

import json
import re
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.core.calibration import Calibration, GraspMotion, UrScriptOptions
from app.core.calibration.document import result_waypoints
from app.core.calibration.urscript import urscript_program
from app.core.geometry import polygon_area
from tests import shapes
from tests.api.conftest import RECTANGLE, MakeClient, assert_problem
from tests.calibration.synthetic import MARKER_SIZE_MM, MARKERS, Camera, layout_document, png, render
from tests.calibration.test_urscript import check_plausible

CAMERA = Camera(tilt_deg=35, azimuth_deg=0)
POLYGON = shapes.ellipse() + np.array([10.0, -5.0])
ROBOT = {
    "table_to_base": {"x_mm": 400.0, "y_mm": -150.0, "z_mm": 12.5, "yaw_deg": 90.0},
    "mount": {"offset_mm": [0, 0, 180], "pin1_yaw_deg": 0},
}
GRID = np.array([[-120.0, -90], [120, -90], [120, 90], [-120, 90], [0, 0]])
IMAGE = png(render(CAMERA, POLYGON, MARKERS, marker_size_mm=MARKER_SIZE_MM))


def roi() -> str:
    px = CAMERA.project(POLYGON)
    (x0, y0), (x1, y1) = np.floor(px.min(axis=0)) - 25, np.ceil(px.max(axis=0)) + 25
    return ",".join(str(int(v)) for v in (x0, y0, x1 - x0, y1 - y0))


def post_markers(client: TestClient, name: str = "bench", image: bytes = IMAGE, **fields: Any) -> Any:
    data = {"name": name, "layout": json.dumps(layout_document()), "robot": json.dumps(ROBOT)} | fields
    return client.post("/v1/calibrations", files={"image": ("table.png", image, "image/png")}, data=data)


def pairs_body(name: str = "pts", grid: np.ndarray = GRID) -> dict[str, Any]:
    pairs = [
        {"px": p.tolist(), "table_mm": t.tolist()} for p, t in zip(CAMERA.project(grid), grid, strict=True)
    ]
    return {"name": name, "pairs": pairs, "image_size": [640, 480], "robot": ROBOT}


def test_post_get_list_delete(client: TestClient) -> None:
    r = post_markers(client)
    assert r.status_code == 201, r.text
    assert r.headers["location"] == "/v1/calibrations/bench"
    doc = r.json()
    assert doc["version"] == "v0001" and doc["versions"] == ["v0001"] and len(doc["sha256"]) == 64
    assert doc["summary"]["source"] == "markers" and doc["summary"]["points"] == 16
    assert doc["summary"]["reprojection"]["rms_px"] < 0.2
    assert doc["calibration"]["table"]["markers"]["found"] == [3, 4, 5, 6]
    assert client.post("/v1/calibrations", json=pairs_body()).status_code == 201
    assert post_markers(client).json()["version"] == "v0002"
    listed = client.get("/v1/calibrations").json()["calibrations"]
    assert [(c["name"], c["version"], c["valid"]) for c in listed] == [
        ("bench", "v0002", True),
        ("pts", "v0001", True),
    ]
    one = client.get("/v1/calibrations/bench", params={"version": "v0001"}).json()
    assert one["version"] == "v0001" and one["versions"] == ["v0001", "v0002"]
    assert Calibration.from_document(one["calibration"]).robot.source == "given"
    assert client.delete("/v1/calibrations/bench").status_code == 204
    assert_problem(client.get("/v1/calibrations/bench"), 404, "unknown-calibration")
    assert_problem(client.delete("/v1/calibrations/bench"), 404, "unknown-calibration")
    assert_problem(
        client.get("/v1/calibrations/pts", params={"version": "v0009"}), 404, "unknown-calibration"
    )


def test_cage_with_a_calibration_and_its_exports(client: TestClient) -> None:
    assert post_markers(client).status_code == 201
    r = client.post(
        "/v1/cages",
        files={"image": ("scene.png", IMAGE, "image/png")},
        data={"calibration": "bench", "method": "analytic", "roi": roi()},
    )
    assert r.status_code == 200, r.text
    doc = r.json()
    assert doc["object"]["area_mm2"] == pytest.approx(abs(polygon_area(POLYGON)), rel=0.01)
    assert doc["request"]["calibration"] == "bench" and doc["request"]["mm_per_px"] is None
    assert {"urscript", "waypoints"} <= set(doc["links"])
    for pc in doc["pin_configurations"]:
        robot = pc["robot"]
        assert robot["robot_frame"] == "given" and robot["gripper_pose_base"]["z_mm"] == pytest.approx(12.5)
        assert len(robot["pins_base_mm"]["start"]) == 4 and "pins_image_px" in pc

    script = client.get(doc["links"]["urscript"], params={"config": "tolerant"})
    assert script.status_code == 200 and script.headers["content-type"].startswith("text/plain")
    check_plausible(script.text)
    # the service's program is the core's for the stored document and the default settings
    cal, _, waypoints = result_waypoints(client.get(doc["links"]["self"]).json(), "tolerant", GraspMotion())
    expected = urscript_program(
        cal,
        waypoints,
        stroke_mm=150.0,
        options=UrScriptOptions(),
        label=f"result {doc['id']} config tolerant",
    )
    assert script.text == expected
    waypoints_doc = client.get(doc["links"]["waypoints"]).json()
    assert [w["name"] for w in waypoints_doc] == ["approach", "open", "descend", "close", "lift"]
    assert waypoints_doc[1]["gripper"]["action"] == "open" and waypoints_doc[3]["gripper"] == {
        "action": "close"
    }
    heights = [w["tcp_pose_base"]["z_mm"] for w in waypoints_doc]
    assert heights == pytest.approx([92.5, 92.5, 14.5, 14.5, 74.5])
    assert waypoints_doc[0]["flange_pose_base"]["z_mm"] == pytest.approx(92.5 + 180)
    assert_problem(client.get(doc["links"]["urscript"], params={"config": "best"}), 422, "validation")


def test_polygon_requests_take_a_calibration_too(client: TestClient) -> None:
    assert client.post("/v1/calibrations", json=pairs_body()).status_code == 201
    r = client.post(
        "/v1/cages", json={"polygon_mm": RECTANGLE, "method": "analytic", "calibration": "pts@v0001"}
    )
    assert r.status_code == 200, r.text
    doc = r.json()
    assert doc["calibration"]["version"] == "v0001" and "robot" in doc["pin_configurations"][0]


def test_settings_drive_the_program(make_client: MakeClient) -> None:
    client = make_client(
        ur_open_output=4, ur_close_output=5, ur_descent_speed_mm_s=10.0, ur_approach_height_mm=120.0
    )
    assert client.post("/v1/calibrations", json=pairs_body()).status_code == 201
    doc = client.post(
        "/v1/cages", json={"polygon_mm": RECTANGLE, "method": "analytic", "calibration": "pts"}
    ).json()
    text = client.get(doc["links"]["urscript"]).text
    assert "set_standard_digital_out(4, True)" in text and "set_standard_digital_out(5, True)" in text
    assert re.search(r"movel\(p\[[^\]]*\], a=0\.5000, v=0\.0100\)", text)
    approach = [float(v) for v in re.findall(r"movej\(p\[([^\]]*)\]", text)[0].split(",")]
    assert approach[2] == pytest.approx((12.5 + 120.0) / 1000)


def test_refusals_of_the_calibration_itself(client: TestClient) -> None:
    layout = layout_document() | {
        "markers": {"3": [-140.0, 100.0, 0.0], "4": [140.0, 100.0, 90.0], "7": [0, 0, 0], "8": [0, 60, 0]}
    }
    body = assert_problem(post_markers(client, layout=json.dumps(layout)), 422, "missing-markers")
    assert body["numbers"]["found"] == [3, 4] and body["numbers"]["missing"] == [7, 8]
    dup = json.dumps(layout_document()).replace('"4":', '"3":')
    assert_problem(post_markers(client, layout=dup), 422, "duplicate-markers")
    line = np.c_[np.linspace(-100, 100, 5), np.linspace(-50, 50, 5)]
    body = assert_problem(
        client.post("/v1/calibrations", json=pairs_body(grid=line)), 422, "collinear-points"
    )
    assert body["numbers"]["ratio"] < 0.01
    dense = np.stack(np.meshgrid(np.linspace(-120, 120, 4), np.linspace(-90, 90, 3)), axis=-1).reshape(-1, 2)
    bad = pairs_body(grid=dense)
    bad["pairs"][2]["px"][0] += 25.0
    body = assert_problem(client.post("/v1/calibrations", json=bad), 422, "calibration-inaccurate")
    assert body["numbers"]["worst_pair"] == 2 and body["numbers"]["rms_px"] > 1
    assert_problem(post_markers(client, name="../x"), 422, "invalid-input")
    assert_problem(post_markers(client, image=b"not an image"), 415, "unsupported-type")
    assert_problem(
        client.post("/v1/calibrations", content=b"x", headers={"content-type": "text/plain"}),
        415,
        "unsupported-type",
    )
    assert client.get("/v1/calibrations").json() == {"calibrations": []}


def test_cage_errors(client: TestClient) -> None:
    image = {"image": ("scene.png", IMAGE, "image/png")}
    assert_problem(
        client.post("/v1/cages", files=image, data={"calibration": "nope"}), 404, "unknown-calibration"
    )
    assert client.post("/v1/calibrations", json=pairs_body()).status_code == 201
    body = assert_problem(
        client.post("/v1/cages", files=image, data={"calibration": "pts", "mm_per_px": "0.5"}),
        422,
        "invalid-input",
    )
    assert "not both" in body["detail"]
    # even an explicit mm_per_px of 1: both were given
    assert_problem(
        client.post("/v1/cages", files=image, data={"calibration": "pts", "mm_per_px": "1"}),
        422,
        "invalid-input",
    )
    small = png(render(Camera(size=(320, 240), focal_px=400), POLYGON, {}, marker_size_mm=MARKER_SIZE_MM))
    body = assert_problem(
        client.post("/v1/cages", files={"image": ("s.png", small, "image/png")}, data={"calibration": "pts"}),
        422,
        "invalid-input",
    )
    assert "calibration was made at 640 x 480 px" in body["detail"]
    plain = client.post("/v1/cages", json={"polygon_mm": RECTANGLE, "method": "analytic"}).json()
    assert "urscript" not in plain["links"]
    body = assert_problem(client.get(f"/v1/cages/{plain['id']}/urscript"), 409, "not-calibrated")
    assert "without a calibration" in body["detail"]
    assert_problem(client.get(f"/v1/cages/{plain['id']}/waypoints"), 409, "not-calibrated")
    assert_problem(client.get(f"/v1/cages/{'0' * 32}/urscript"), 404, "unknown-result")


def test_no_robot_frame_and_oversized_openings_are_not_executable(client: TestClient) -> None:
    body = pairs_body()
    del body["robot"]
    assert client.post("/v1/calibrations", json=body).status_code == 201
    doc = client.post(
        "/v1/cages", json={"polygon_mm": RECTANGLE, "method": "analytic", "calibration": "pts"}
    ).json()
    assert doc["pin_configurations"][0]["robot"]["robot_frame"] == "identity"
    problem = assert_problem(client.get(doc["links"]["urscript"]), 409, "not-executable")
    assert "no robot frame" in problem["detail"]
    assert client.get(doc["links"]["waypoints"]).status_code == 200  # plain data: the caller decides
    assert client.post("/v1/calibrations", json=pairs_body("robot")).status_code == 201
    narrow = client.post(
        "/v1/cages",
        json={"polygon_mm": RECTANGLE, "method": "analytic", "calibration": "robot", "stroke_mm": 40},
    ).json()
    assert_problem(client.get(narrow["links"]["urscript"]), 409, "not-executable")


def test_writes_need_the_token_when_one_is_configured(make_client: MakeClient) -> None:
    client = make_client(api_token="s3cret")
    assert_problem(client.post("/v1/calibrations", json=pairs_body()), 401, "unauthorized")
    ok = client.post("/v1/calibrations", json=pairs_body(), headers={"Authorization": "Bearer s3cret"})
    assert ok.status_code == 201
    assert_problem(client.delete("/v1/calibrations/pts"), 401, "unauthorized")
    assert client.get("/v1/calibrations/pts").status_code == 200  # reads stay open


def test_a_tampered_calibration_is_refused(client: TestClient, store: Any) -> None:
    assert client.post("/v1/calibrations", json=pairs_body()).status_code == 201
    path = store / "calibrations" / "pts" / "v0001.json"
    path.write_text(path.read_text().replace('"source": "points"', '"source": "pointz"'))
    assert_problem(client.get("/v1/calibrations/pts"), 503, "corrupt-calibration")
    r = client.post("/v1/cages", json={"polygon_mm": RECTANGLE, "method": "analytic", "calibration": "pts"})
    assert_problem(r, 503, "corrupt-calibration")
    assert client.get("/v1/calibrations").json()["calibrations"][0]["valid"] is False


def test_openapi_lists_the_routes(client: TestClient) -> None:
    paths = client.get("/openapi.json").json()["paths"]
    assert {
        "/v1/calibrations",
        "/v1/calibrations/{name}",
        "/v1/cages/{result_id}/urscript",
        "/v1/cages/{result_id}/waypoints",
    } <= set(paths)
