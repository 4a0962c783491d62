"""Exact squared distance transforms and disc openings, against scipy; the thinnest part they size
grids with, on shapes whose answer is known."""

from __future__ import annotations

import math

import numpy as np
import scipy.ndimage as ndi
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from app.core.distance_transform import opening_area, squared_distances
from app.core.geometry import thinnest_part
from tests import shapes

BoolImage = NDArray[np.bool_]


def reference_squared_distances(feature: BoolImage) -> NDArray[np.int64]:
    """scipy's exact transform, squared from the nearest feature's indices (no float rounding);
    without a feature pixel, (h + w)^2 everywhere (scipy leaves that case undefined)."""
    if not feature.any():
        return np.full(feature.shape, sum(feature.shape) ** 2, dtype=np.int64)
    _, nearest = ndi.distance_transform_edt(~feature, return_indices=True)
    rows, cols = np.indices(feature.shape)
    return ((nearest[0] - rows) ** 2 + (nearest[1] - cols) ** 2).astype(np.int64)  # type: ignore[no-any-return]


@st.composite
def masks(draw: st.DrawFn) -> BoolImage:
    """Random masks from 1 x 1 to 90 x 90: sparse speckle, dense speckle, or smooth blobs."""
    h, w = draw(st.integers(1, 90)), draw(st.integers(1, 90))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    if draw(st.booleans()):
        return rng.random((h, w)) < draw(st.floats(0.0, 0.6))
    smooth = ndi.gaussian_filter(rng.normal(size=(h, w)), draw(st.floats(0.5, 6.0)))
    return smooth > draw(st.floats(-0.1, 0.1))  # type: ignore[no-any-return]


@settings(max_examples=300, deadline=None)
@given(feature=masks())
def test_squared_distances_are_scipys(feature: BoolImage) -> None:
    if not feature.any():
        h, w = feature.shape
        assert (squared_distances(feature) >= (h + w) ** 2).all()
    else:
        np.testing.assert_array_equal(squared_distances(feature), reference_squared_distances(feature))


def reference_opening_area(inside: BoolImage, depth2: NDArray[np.int64], radius2: float) -> int:
    """Every pixel of ``inside`` within the radius of a pixel at least the radius deep."""
    centres = inside & (depth2 >= radius2)
    if not centres.any():
        return 0
    return int((inside & (reference_squared_distances(centres) <= radius2)).sum())


@settings(max_examples=300, deadline=None)
@given(inside=masks(), radius=st.floats(0.0, 12.0))
def test_opening_area_is_the_reference(inside: BoolImage, radius: float) -> None:
    depth2 = squared_distances(~inside)
    assert opening_area(inside, depth2, radius**2) == reference_opening_area(inside, depth2, radius**2)


def test_opening_keeps_a_disc_and_drops_a_thin_line() -> None:
    rows, cols = np.indices((61, 61))
    disc = (rows - 30) ** 2 + (cols - 30) ** 2 <= 20**2
    line = np.zeros((61, 61), dtype=bool)
    line[30, 2:59] = True
    depth2 = squared_distances(~(disc | line))
    # a disc of radius 10 fits the big disc everywhere, never the one-pixel line
    assert opening_area(disc | line, depth2, 10.0**2) == disc.sum()
    assert opening_area(line, squared_distances(~line), 2.0**2) == 0


# ---------------------------------------------------------------------------------------------------
# thinnest part
#
# The rasterisation (``pixels`` = 256 across) measures widths up to three pixels wide of
# the truth: the filled polygon keeps the pixels its edges touch, and a disc's depth is counted to
# the centre of the first pixel outside. The grid sizing takes that margin as it is.


def assert_width(measured: float, expected: float, size_mm: float) -> None:
    pixel = size_mm / 255
    assert expected - 0.5 * pixel <= measured <= expected + 3 * pixel, (measured, expected, pixel)


def test_thinnest_part_of_a_bar_is_its_width() -> None:
    assert_width(thinnest_part(shapes.rectangle(100.0, 3.0)), 3.0, 100.0)


def test_thinnest_part_of_a_square_loses_five_percent_at_its_corners() -> None:
    """Opening a square of side a with a disc of radius r rounds its four corners, losing (4 - pi) r^2:
    5 % of the area at r = a sqrt(0.05 / (4 - pi)), a width of 19.3 mm for a = 40 mm."""
    a = 40.0
    assert_width(thinnest_part(shapes.square(a)), 2 * a * math.sqrt(0.05 / (4 - math.pi)), a)


def test_thinnest_part_finds_the_arm_not_the_block() -> None:
    """A 40 mm block with a 6 mm arm that holds a fifth of the area: the arm sets the width."""
    arm = 0.25 * 1600 / 6  # its length: 6 x 66.7 mm is a fifth of the whole area
    ell = np.array([[0, 0], [40, 0], [40, 6], [40 + arm, 6], [40 + arm, 12], [40, 12], [40, 40], [0, 40]])
    assert_width(thinnest_part(ell), 6.0, 40 + arm)
