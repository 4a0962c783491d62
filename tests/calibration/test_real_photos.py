"""The five gt_affkp photos (../shared/data/photos/gt_affkp): real oblique views of a black board with four
ArUco markers in its corners.

What is known and what is inferred (docs/calibration.md, "Real photos"):

- the dictionary: DICT_6X6_50, ids 3, 4, 5, 6 (the only predefined dictionary that decodes them);
- the layout in marker units, from one joint fit over the five photos (a homography per photo and the
  markers' positions shared): 3 at (0, 0), 4 at (6.25, 0), 5 at (6.25, -3.78), 6 at (0, -3.78), all
  at yaw 0 (the fit gives 0.27 degrees at most);
- the marker size: 3 inches (76.2 mm) makes the white sheet in the screwdriver photo a US Letter page,
  279 x 216 mm (at 3 in: 279.7 x 216.5 mm). Scale and sheet come from the same photo, so only the
  sheet's aspect ratio (independent of the scale) is a check of the rectification.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from app.core.calibration import (
    Calibration,
    MarkerLayout,
    calibrate_markers,
    detect_markers,
    robot_from_document,
)
from app.core.vision.decode import decode_image
from app.core.vision.pipeline import image_silhouette
from app.pipeline import CageRequest, run_cage

PHOTOS = Path(__file__).resolve().parents[3] / "shared" / "data" / "photos" / "gt_affkp"
NAMES = ["fork_02", "pen_05", "plate_03", "screwdriver_03", "spoon_12"]
INCH = 25.4
SIZE = 3 * INCH
LAYOUT = MarkerLayout.from_document(
    {
        "dictionary": "DICT_6X6_50",
        "marker_size_mm": SIZE,
        "markers": {
            "3": [0, 0, 0],
            "4": [6.25 * SIZE, 0, 0],
            "5": [6.25 * SIZE, -3.78 * SIZE, 0],
            "6": [0, -3.78 * SIZE, 0],
        },
    }
)

pytestmark = pytest.mark.skipif(
    not PHOTOS.is_dir(),
    reason=f"the real photos are not here ({PHOTOS}): shared data is not part of the repository",
)


def photo(name: str) -> bytes:
    return (PHOTOS / f"{name}_00000001_rgb.png").read_bytes()


@pytest.mark.parametrize("name", NAMES)
def test_markers_are_found_and_the_inferred_layout_fits(name: str) -> None:
    data = photo(name)
    grey = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
    assert grey is not None
    found = detect_markers(grey, "DICT_6X6_50")
    assert {k: len(v) for k, v in found.items()} == {3: 1, 4: 1, 5: 1, 6: 1}
    cal = calibrate_markers(decode_image(data).rgb, LAYOUT)
    # measured: RMS 0.33-0.40 px, max 0.53-0.72 px (no lens distortion model: part of the residual)
    assert cal.residuals.rms_px < 0.5 and cal.residuals.max_px < 1.0
    assert 1.3 < cal.mm_per_px_at((320.0, 240.0)) < 1.7


def test_the_sheet_is_rectified_to_a_letter_page() -> None:
    data = photo("screwdriver_03")
    cal = calibrate_markers(decode_image(data).rgb, LAYOUT)
    # the segmentation takes the white sheet for the object here (a limit of the segmentation: the
    # screwdriver lies on the sheet); that makes the sheet measurable
    sheet = cal.rectify(image_silhouette(data).silhouette.contour_px)
    (_, _), (w, h), _ = cv2.minAreaRect(sheet.astype(np.float32))
    long, short = max(w, h), min(w, h)
    assert long / short == pytest.approx(11 / 8.5, rel=0.01)
    assert (long, short) == pytest.approx((11 * INCH, 8.5 * INCH), rel=0.01)


@pytest.mark.parametrize("name", ["fork_02", "pen_05", "spoon_12"])
def test_calibrated_cage_of_a_real_photo(name: str) -> None:
    table = calibrate_markers(decode_image(photo(name)).rgb, LAYOUT)
    frame, mount = robot_from_document(
        {"table_to_base": {"x_mm": 300, "y_mm": 200, "z_mm": 0, "yaw_deg": 180}}
    )
    doc = run_cage(
        CageRequest(
            image=photo(name),
            calibration=Calibration(table, frame, mount, name="gt_affkp"),
            grid_shape=(41, 41, 90),
        )
    ).document
    assert doc["caging_set"]["analytic"]["status"] == "caged"
    assert [pc["robot"]["robot_frame"] for pc in doc["pin_configurations"]] == ["given", "given"]
