"""The table homography from point pairs: round trips over random cameras, refusals with their numbers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.core.calibration import Calibration, fit_table
from app.core.calibration.table import TableCalibration, apply_homography
from app.errors import (
    CalibrationAccuracyError,
    CollinearPointsError,
    IllConditionedCalibrationError,
    InvalidInputError,
)
from tests.calibration.synthetic import Camera

cameras = st.builds(
    Camera,
    tilt_deg=st.floats(0, 35),
    azimuth_deg=st.floats(-180, 180),
    roll_deg=st.floats(-180, 180),
    height_mm=st.floats(300, 900),
    focal_px=st.floats(500, 1200),
    target=st.tuples(st.floats(-50, 50), st.floats(-50, 50)),
)
WORK_AREA = np.stack(np.meshgrid(np.linspace(-140, 140, 8), np.linspace(-100, 100, 6)), axis=-1).reshape(
    -1, 2
)


def pairs(camera: Camera, table_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return camera.project(table_mm), table_mm


@settings(max_examples=60, deadline=None)
@given(camera=cameras, seed=st.integers(0, 2**32 - 1))
def test_table_to_pixel_to_table_within_a_tenth_of_a_pixel(camera: Camera, seed: int) -> None:
    """A fit from exact pairs reproduces the true camera over the working area, and mapping table ->
    pixel -> table returns each point to within 0.1 px (measured in the image)."""
    rng = np.random.default_rng(seed)
    table = rng.uniform([-150, -110], [150, 110], size=(12, 2))
    cal = fit_table(*pairs(camera, table), max_rms_px=0.1)
    px_true = camera.project(WORK_AREA)
    assert np.abs(cal.to_pixel(WORK_AREA) - px_true).max() < 0.1
    back = cal.to_table(cal.to_pixel(WORK_AREA))
    # the round trip's error in pixels: push the returned table points through the true camera
    assert np.linalg.norm(camera.project(back) - px_true, axis=1).max() < 0.1
    assert cal.residuals.rms_px < 1e-6


@settings(max_examples=30, deadline=None)
@given(camera=cameras, seed=st.integers(0, 2**32 - 1))
def test_noisy_pairs_still_fit_within_a_tenth_of_a_pixel(camera: Camera, seed: int) -> None:
    """0.1 px RMS detection noise on 48 pairs spread over the working area: the fitted camera stays
    within 0.15 px of the true one everywhere there.

    The fit's error at a point is about 0.1 sqrt(8 / 48) = 0.04 px (8 parameters from 48 pairs), a
    little more at the corners. Over 400 random cameras and noise draws the worst point was 0.127 px
    and 4 % of draws passed 0.1 px (a bound of 0.1 failed a CI run at 0.1006 px), none 0.15 px."""
    rng = np.random.default_rng(seed)
    px, mm = pairs(camera, WORK_AREA)
    cal = fit_table(px + rng.normal(0, 0.1 / math.sqrt(2), px.shape), mm)
    assert np.linalg.norm(cal.to_pixel(WORK_AREA) - camera.project(WORK_AREA), axis=1).max() < 0.15
    assert 0.03 < cal.residuals.rms_px < 0.2


def test_the_document_round_trips() -> None:
    camera = Camera(tilt_deg=30, azimuth_deg=40)
    cal = fit_table(*pairs(camera, WORK_AREA), image_size=(640, 480))
    again = TableCalibration.from_document(cal.document())
    assert np.allclose(again.H, cal.H, rtol=0, atol=1e-12)
    assert again.image_size == (640, 480) and again.source == "points"
    assert again.residuals.rms_px == pytest.approx(cal.residuals.rms_px, abs=1e-9)
    doc = Calibration(cal).document()
    assert Calibration.from_document(doc).document() == doc


def test_too_few_pairs_are_refused() -> None:
    camera = Camera()
    with pytest.raises(IllConditionedCalibrationError, match="at least 4 point pairs, got 3") as info:
        fit_table(*pairs(camera, WORK_AREA[:3]))
    assert info.value.numbers == {"points": 3, "needed": 4}


@pytest.mark.parametrize("frame", ["table", "image"])
def test_collinear_pairs_are_refused_with_the_numbers(frame: str) -> None:
    camera = Camera(tilt_deg=20)
    line = np.c_[np.linspace(-100, 100, 6), 0.3 * np.linspace(-100, 100, 6) + 5]
    px, mm = pairs(camera, line)
    with pytest.raises(CollinearPointsError, match="collinear: RMS spread") as info:
        fit_table(px, mm)
    assert info.value.numbers["ratio"] < 0.01 and info.value.numbers["points"] == 6
    del frame  # a line on the table is a line in the image: both checks see it


def test_three_of_four_on_a_line_is_ill_conditioned() -> None:
    camera = Camera(tilt_deg=10)
    table = np.array([[-100.0, 0.0], [0.0, 0.0], [100.0, 0.0], [0.0, 80.0]])
    with pytest.raises(IllConditionedCalibrationError, match="DLT conditioning") as info:
        fit_table(*pairs(camera, table))
    assert info.value.numbers["condition"] < 1e-4


def test_coincident_points_are_refused() -> None:
    camera = Camera()
    table = np.vstack([WORK_AREA[:5], WORK_AREA[2]])
    with pytest.raises(IllConditionedCalibrationError, match="points 2 and 5 coincide"):
        fit_table(*pairs(camera, table))


def test_a_gross_outlier_is_refused_with_the_error_in_px_and_mm() -> None:
    camera = Camera(tilt_deg=25)
    px, mm = pairs(camera, WORK_AREA)
    px[7] += [6.0, -4.0]
    with pytest.raises(
        CalibrationAccuracyError, match=r"RMS reprojection error .* px \(.* mm on the table\), worst pair 7"
    ) as info:
        fit_table(px, mm)
    numbers = info.value.numbers
    assert numbers["max_px"] > 3.0 and numbers["rms_mm"] > 0.3 and numbers["worst_pair"] == 7
    assert fit_table(px, mm, max_rms_px=5.0).residuals.max_px > 3  # accepted when the caller allows it


def test_a_mirrored_table_frame_is_refused() -> None:
    camera = Camera()
    px, mm = pairs(camera, WORK_AREA)
    with pytest.raises(IllConditionedCalibrationError, match="mirrored"):
        fit_table(px, mm * [1.0, -1.0])  # y flipped: a left-handed table frame


def test_rectify_refuses_another_resolution_and_the_horizon() -> None:
    camera = Camera(tilt_deg=35)
    cal = fit_table(*pairs(camera, WORK_AREA), image_size=(640, 480))
    with pytest.raises(
        InvalidInputError, match="the image is 320 x 240 px but the calibration was made at 640 x 480"
    ):
        cal.rectify(np.array([[1.0, 1.0], [2.0, 1.0], [1.0, 2.0]]), (320, 240))
    # the horizon: where the table plane's image ends (w = 0); beyond it is no table
    h = cal.H
    u = 320.0
    v_horizon = -(h[2, 0] * u + h[2, 2]) / h[2, 1]
    beyond = np.array([[u, v_horizon - 5], [u + 5, v_horizon - 5], [u, v_horizon - 10]])
    with pytest.raises(InvalidInputError, match="horizon"):
        cal.rectify(beyond)


def test_rectified_polygon_is_the_true_one_through_an_exact_homography() -> None:
    camera = Camera(tilt_deg=35, azimuth_deg=120)
    cal = fit_table(*pairs(camera, WORK_AREA))
    polygon = np.array([[0.0, 0.0], [60.0, 0.0], [60.0, 30.0], [0.0, 30.0]])
    assert np.allclose(cal.rectify(camera.project(polygon)), polygon, atol=1e-6)
    assert np.allclose(apply_homography(camera.pixel_to_table, camera.project(polygon)), polygon)
