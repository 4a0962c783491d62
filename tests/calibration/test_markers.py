"""ArUco marker calibration on rendered scenes: accuracy at up to 35 degrees of tilt, and the refusals."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from app.core.calibration import MarkerLayout, calibrate_markers, detect_markers
from app.errors import DuplicateMarkerError, InvalidInputError, MissingMarkersError
from tests.calibration.synthetic import MARKER_SIZE_MM, MARKERS, Camera, layout_document, render

LAYOUT = MarkerLayout.from_document(layout_document())
CAMERAS = [
    Camera(),
    Camera(tilt_deg=20, azimuth_deg=30),
    Camera(tilt_deg=35, azimuth_deg=0),
    Camera(tilt_deg=35, azimuth_deg=90, roll_deg=10),
    Camera(tilt_deg=35, azimuth_deg=200),
]
WORK_AREA = np.stack(np.meshgrid(np.linspace(-150, 150, 7), np.linspace(-110, 110, 5)), axis=-1).reshape(
    -1, 2
)


def rgb(image: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(image[..., ::-1])


@pytest.mark.parametrize("camera", CAMERAS, ids=lambda c: f"tilt{c.tilt_deg:g}-az{c.azimuth_deg:g}")
def test_markers_give_the_true_camera_within_a_tenth_of_a_pixel(camera: Camera) -> None:
    image = render(camera, None, MARKERS, marker_size_mm=MARKER_SIZE_MM)
    cal = calibrate_markers(rgb(image), LAYOUT)
    assert cal.source == "markers" and cal.image_size == (640, 480)
    assert cal.markers is not None and cal.markers["found"] == [3, 4, 5, 6] and cal.markers["missing"] == []
    assert len(cal.pixels) == 16  # all four corners of every marker
    # measured on this renderer: RMS 0.05-0.08 px with the edge-line corners (OpenCV's own: 0.2-0.4 px)
    assert cal.residuals.rms_px < 0.15
    err = np.linalg.norm(cal.to_pixel(WORK_AREA) - camera.project(WORK_AREA), axis=1)
    assert err.max() < 0.1


def test_detected_corners_follow_opencv_order_and_the_layout_yaws() -> None:
    camera = Camera(tilt_deg=15)
    image = render(camera, None, MARKERS, marker_size_mm=MARKER_SIZE_MM, noise=0)
    found = detect_markers(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), "DICT_6X6_50")
    for marker_id in MARKERS:
        (quad,) = found[marker_id]
        assert np.abs(quad - camera.project(LAYOUT.corners(marker_id))).max() < 0.2


def test_a_hidden_marker_is_reported_and_too_few_are_refused() -> None:
    camera = Camera(tilt_deg=25)
    three = {k: v for k, v in MARKERS.items() if k != 5}
    cal = calibrate_markers(rgb(render(camera, None, three, marker_size_mm=MARKER_SIZE_MM)), LAYOUT)
    assert cal.markers is not None and cal.markers["missing"] == [5] and len(cal.pixels) == 12
    two = {k: v for k, v in MARKERS.items() if k in (3, 4)}
    with pytest.raises(
        MissingMarkersError, match=r"found 2 of the layout's 4 markers .*missing \[5, 6\].*at least 3"
    ) as info:
        calibrate_markers(rgb(render(camera, None, two, marker_size_mm=MARKER_SIZE_MM)), LAYOUT)
    assert info.value.numbers["found"] == [3, 4] and info.value.numbers["needed"] == 3
    assert calibrate_markers(
        rgb(render(camera, None, two, marker_size_mm=MARKER_SIZE_MM)), LAYOUT, min_markers=2
    )


def test_no_marker_of_the_layout_names_what_was_seen() -> None:
    other = {10: (0.0, 0.0, 0.0), 11: (100.0, 0.0, 0.0)}
    image = rgb(render(Camera(), None, other, marker_size_mm=MARKER_SIZE_MM))
    with pytest.raises(MissingMarkersError, match=r"detected DICT_6X6_50 ids: \[10, 11\]"):
        calibrate_markers(image, LAYOUT)
    blank = rgb(render(Camera(), None, {}, marker_size_mm=MARKER_SIZE_MM))
    with pytest.raises(MissingMarkersError, match="no DICT_6X6_50 marker detected at all"):
        calibrate_markers(blank, LAYOUT)
    layout_4x4 = MarkerLayout.from_document(layout_document() | {"dictionary": "4X4_50"})
    with pytest.raises(MissingMarkersError, match="wrong dictionary"):
        calibrate_markers(rgb(render(Camera(), None, MARKERS, marker_size_mm=MARKER_SIZE_MM)), layout_4x4)


def test_a_marker_printed_twice_is_refused() -> None:
    twice = dict(MARKERS) | {3: (-140.0, 100.0, 0.0)}
    image = render(Camera(), None, twice, marker_size_mm=MARKER_SIZE_MM)
    # draw a second copy of marker 3 in the middle of the table
    copy = render(Camera(), None, {3: (0.0, 0.0, 0.0)}, marker_size_mm=MARKER_SIZE_MM)
    grey = np.abs(copy.astype(int) - 200).sum(axis=2) > 30
    image[grey] = copy[grey]
    with pytest.raises(DuplicateMarkerError, match=r"marker id\(s\) \[3\] appear \[2\] times"):
        calibrate_markers(rgb(image), LAYOUT)


def test_layout_errors() -> None:
    doc = layout_document()
    text = json.dumps(doc)
    duplicated = text.replace('"4":', '"3":')
    with pytest.raises(DuplicateMarkerError, match="lists marker id"):
        MarkerLayout.from_json(duplicated)
    with pytest.raises(DuplicateMarkerError, match="marker id 3 twice"):
        MarkerLayout.from_document(doc | {"markers": {"3": [0, 0], " 3": [100, 0]}})
    with pytest.raises(InvalidInputError, match="unknown ArUco dictionary 'DICT_9X9_1'"):
        MarkerLayout.from_document(doc | {"dictionary": "DICT_9X9_1"})
    with pytest.raises(InvalidInputError, match="has ids 0 to 49"):
        MarkerLayout.from_document(doc | {"markers": {"77": [0, 0, 0]}})
    with pytest.raises(InvalidInputError, match="overlap"):
        MarkerLayout.from_document(doc | {"markers": {"1": [0, 0], "2": [10, 0]}})
    with pytest.raises(InvalidInputError, match="marker_size_mm"):
        MarkerLayout.from_document(doc | {"marker_size_mm": -3})
    with pytest.raises(InvalidInputError, match=r"expected \[x_mm, y_mm"):
        MarkerLayout.from_document(doc | {"markers": {"1": [0, "a"]}})
    with pytest.raises(InvalidInputError, match="not JSON"):
        MarkerLayout.from_json("{")
    assert MarkerLayout.from_json(text).document() == LAYOUT.document()
