from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.core.geometry import (
    as_polygon,
    canonical_frame,
    min_width,
    polygon_area,
    polygon_centroid,
    rotation,
    symmetry,
)
from app.errors import InvalidPolygonError
from tests import shapes

ASYMMETRIC_L = np.array([[0, 0], [40, 0], [40, 10], [10, 10], [10, 30], [0, 30]], float)


def test_square_area_centroid_and_orientation() -> None:
    a = 40.0
    clockwise = shapes.square(a)[::-1]
    poly = as_polygon(clockwise)
    assert polygon_area(poly) == pytest.approx(a * a)  # made counter-clockwise
    np.testing.assert_allclose(polygon_centroid(poly + [3.0, -7.0]), [3.0, -7.0], atol=1e-12)


def test_closing_vertex_and_duplicates_are_dropped() -> None:
    sq = shapes.square().tolist()
    poly = as_polygon([sq[0], sq[0], *sq[1:], sq[0]])
    assert len(poly) == 4


@pytest.mark.parametrize(("case", "points"), list(shapes.INVALID.items()))
def test_invalid_polygons_are_refused_with_reason(case: str, points: list[list[float]]) -> None:
    keyword = {
        "too few points": "at least 3",
        "collinear (zero area)": "zero area",
        "bow tie (self-intersecting)": "self-intersecting",
        "NaN": "non-finite",
        "not pairs": "shape (N, 2)",
    }[case]
    with pytest.raises(InvalidPolygonError, match=re_escape(keyword)):
        as_polygon(points)


def re_escape(text: str) -> str:
    import re

    return re.escape(text)


def test_touching_vertex_is_not_simple() -> None:
    # a vertex touching a non-adjacent edge: the outline pinches to a point
    pinched = [[0, 0], [10, 0], [10, 10], [5, 0], [0, 10]]
    with pytest.raises(InvalidPolygonError, match="self-intersecting"):
        as_polygon(pinched)


def test_min_width_of_rectangle_and_triangle() -> None:
    assert min_width(shapes.rectangle(60, 30)) == pytest.approx(30)
    side = 50.0
    assert min_width(shapes.triangle(side)) == pytest.approx(side * math.sqrt(3) / 2)


@settings(max_examples=50, deadline=None)
@given(
    alpha=st.floats(-math.pi, math.pi),
    shift=st.tuples(st.floats(-100, 100), st.floats(-100, 100)),
)
def test_canonical_frame_follows_rotation_and_translation(alpha: float, shift: tuple[float, float]) -> None:
    # an asymmetric shape has a well-defined principal axis and third-moment sign (a mirror-symmetric
    # one can have zero third moment along its principal axis, and then the sign is arbitrary)
    base = as_polygon(ASYMMETRIC_L)
    base = base - polygon_centroid(base)
    ref = canonical_frame(base)
    moved = base @ rotation(alpha).T + np.array(shift)
    frame = canonical_frame(as_polygon(moved))
    np.testing.assert_allclose(frame.centroid, shift, atol=1e-9)
    assert math.remainder(frame.alpha - (ref.alpha + alpha), 2 * math.pi) == pytest.approx(0, abs=1e-9)
    assert frame.scale_mm == pytest.approx(math.sqrt(polygon_area(base)))


GEAR = np.array(
    [
        (r * math.cos(2 * math.pi * (k + f) / 16), r * math.sin(2 * math.pi * (k + f) / 16))
        for k in range(16)
        for f, r in ((0.0, 17.5), (0.2, 17.5), (0.3, 20.0), (0.7, 20.0), (0.8, 17.5))
    ]
)


@settings(max_examples=40, deadline=None)
@given(
    shape=st.sampled_from(
        [("square", shapes.square(), 4), ("hexagon", shapes.hexagon(), 6), ("triangle", shapes.triangle(), 3)]
        + [("star5", shapes.star(), 5), ("gear16", GEAR, 16)]
    ),
    alpha=st.floats(-math.pi, math.pi),
)
def test_canonical_frame_of_isotropic_shapes_turns_with_them(
    shape: tuple[str, np.ndarray, int], alpha: float
) -> None:
    # equal second moments in every direction: the principal axis is noise, the harmonic axis is not
    _, points, order = shape
    ref = canonical_frame(as_polygon(points))
    frame = canonical_frame(as_polygon(points @ rotation(alpha).T))
    period = 2 * math.pi / order
    assert math.remainder(frame.alpha - ref.alpha - alpha, period) == pytest.approx(0, abs=1e-6)


def test_canonical_axis_of_rectangle_is_its_long_side() -> None:
    frame = canonical_frame(as_polygon(shapes.rectangle(60, 30) @ rotation(0.3).T))
    assert math.remainder(frame.alpha - 0.3, math.pi) == pytest.approx(0, abs=1e-9)


@pytest.mark.parametrize(
    ("make", "order", "mirrored"),
    [
        (shapes.square, 4, True),
        (shapes.rectangle, 2, True),
        (shapes.triangle, 3, True),
        (shapes.hexagon, 6, True),
        (shapes.star, 5, True),
        (shapes.l_shape, 1, True),  # mirror about the diagonal
        (lambda: ASYMMETRIC_L, 1, False),
    ],
)
def test_symmetry_detection(make, order: int, mirrored: bool) -> None:
    poly = as_polygon(make())
    poly = poly - polygon_centroid(poly)
    sym = symmetry(poly)
    assert sym.rotation_order == order
    assert (sym.mirror_angle is not None) == mirrored
