"""`cagenet calibrate` and `cagenet cage --calibration`: stored calibrations end to end, and the errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from tests import shapes
from tests.calibration.synthetic import MARKER_SIZE_MM, MARKERS, Camera, layout_document, png, render

CAMERA = Camera(tilt_deg=30, azimuth_deg=45)
POLYGON = shapes.rectangle() + np.array([-30.0, -15.0])
ROBOT = {"table_to_base": {"x_mm": 400, "y_mm": -150, "z_mm": 12.5, "yaw_deg": 90}}


@pytest.fixture
def files(tmp_path: Path) -> dict[str, Path]:
    image = tmp_path / "table.png"
    image.write_bytes(png(render(CAMERA, POLYGON, MARKERS, marker_size_mm=MARKER_SIZE_MM)))
    layout = tmp_path / "layout.json"
    layout.write_text(json.dumps(layout_document()))
    robot = tmp_path / "robot.json"
    robot.write_text(json.dumps(ROBOT))
    grid = np.array([[-120.0, -90], [120, -90], [120, 90], [-120, 90], [0, 0]])
    pairs = tmp_path / "pairs.json"
    pairs.write_text(
        json.dumps(
            {
                "pairs": [
                    {"px": p.tolist(), "table_mm": t.tolist()}
                    for p, t in zip(CAMERA.project(grid), grid, strict=True)
                ]
            }
        )
    )
    return {"image": image, "layout": layout, "robot": robot, "pairs": pairs, "store": tmp_path / "store"}


def test_calibrate_from_markers_stores_a_version(
    files: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    args = [
        "calibrate",
        str(files["image"]),
        "--markers",
        str(files["layout"]),
        "--robot",
        str(files["robot"]),
    ]
    assert main([*args, "--name", "bench", "--store", str(files["store"])]) == 0
    out = capsys.readouterr().out
    assert (
        "4 of 4 DICT_6X6_50 markers found" in out
        and "RMS reprojection" in out
        and "stored as bench v0001" in out
    )
    assert main([*args, "--name", "bench", "--store", str(files["store"]), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["version"] == "v0002" and doc["summary"]["reprojection"]["rms_px"] < 0.2
    assert doc["calibration"]["robot"]["source"] == "given"
    assert (files["store"] / "calibrations" / "bench" / "v0002.json").is_file()


def test_calibrate_from_points_without_a_name_stores_nothing(
    files: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    assert (
        main(
            [
                "calibrate",
                "--points",
                str(files["pairs"]),
                "--image-size",
                "640",
                "480",
                "--store",
                str(files["store"]),
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "table homography from 5 points at 640 x 480 px" in out and "not stored" in out
    assert "robot frame: none" in out
    assert not (files["store"] / "calibrations").exists()


def test_cage_with_a_calibration_gives_robot_poses(
    files: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    store = str(files["store"])
    main(
        [
            "calibrate",
            str(files["image"]),
            "--markers",
            str(files["layout"]),
            "--robot",
            str(files["robot"]),
            "--name",
            "bench",
            "--store",
            store,
        ]
    )
    capsys.readouterr()
    px = CAMERA.project(POLYGON)
    (x0, y0), (x1, y1) = np.floor(px.min(axis=0)) - 25, np.ceil(px.max(axis=0)) + 25
    roi = [str(int(v)) for v in (x0, y0, x1 - x0, y1 - y0)]
    base = [
        "cage",
        str(files["image"]),
        "--calibration",
        "bench",
        "--store",
        store,
        "--roi",
        *roi,
        "--grid",
        "41",
        "41",
        "90",
    ]
    assert main([*base, "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["calibration"]["name"] == "bench" and doc["calibration"]["version"] == "v0001"
    assert doc["object"]["area_mm2"] == pytest.approx(60 * 30, rel=0.01)
    assert all("robot" in pc for pc in doc["pin_configurations"])
    assert main(base) == 0
    assert "gripper in the robot base frame (given) at (" in capsys.readouterr().out


def test_errors_are_one_line_and_exit_2(files: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    store = str(files["store"])
    assert main(["cage", str(files["image"]), "--calibration", "nope", "--store", store]) == 2
    assert "no calibration named 'nope'" in capsys.readouterr().err
    main(["calibrate", "--points", str(files["pairs"]), "--name", "pts", "--store", store])
    capsys.readouterr()
    assert (
        main(["cage", str(files["image"]), "--calibration", "pts", "--mm-per-px", "0.5", "--store", store])
        == 2
    )
    assert "give --calibration or --mm-per-px, not both" in capsys.readouterr().err
    line = files["pairs"].parent / "line.json"
    line.write_text(
        json.dumps({"pairs": [{"px": [10 * i, 5 * i], "table_mm": [20 * i, 10 * i]} for i in range(5)]})
    )
    assert main(["calibrate", "--points", str(line)]) == 2
    err = capsys.readouterr().err
    assert "collinear" in err and err.count("\n") == 1
    assert main(["calibrate", str(files["image"])]) == 2
    assert "--markers LAYOUT.json, or --points" in capsys.readouterr().err
    two = files["pairs"].parent / "two.json"
    two.write_text(json.dumps(layout_document() | {"markers": {"3": MARKERS[3], "40": [0, 0, 0]}}))
    assert main(["calibrate", str(files["image"]), "--markers", str(two)]) == 2
    assert "found 1 of the layout's 2 markers" in capsys.readouterr().err
