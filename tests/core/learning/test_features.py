"""Feature x, label y and the canonical frame mapping (SPEC §6)."""

from __future__ import annotations

import math
from functools import cache

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import Polygon

from app.core.caging import CagingResult, caging_set
from app.core.geometry import canonical_frame, polygon_area, rotation
from app.core.grasping import grasp_function
from app.core.learning.features import (
    DEFAULT_M_X,
    DEFAULT_M_Y,
    THETA_SCALE,
    canonical_polygon,
    decode_label,
    encode_caging,
    encode_label,
    feature_x,
    label_centre,
    label_radii,
    label_y0,
    radial_extent,
    ray_angles,
    section_to_input,
)
from app.errors import InvalidInputError
from tests import shapes
from tests.conftest import REFERENCE_SHAPES, reference_points

ASYMMETRIC_L = np.array([[0, 0], [40, 0], [40, 10], [10, 10], [10, 30], [0, 30]], float)

# IoU of decode(encode(section)) with the exact primary section (normalised plane, m_y = 16), measured
# on the golden shapes (canonical frame, default grid, radii about the centroid); the test allows
# 0.01 below. The losses are the 16-gon's chords on curved outlines and, for the mug, a wide section
# whose corners fall between rays.
ENCODING_IOU_FLOOR = {
    "L_connector": 0.969,
    "cup_side": 0.953,
    "ellipse_mouse": 0.953,
    "hexagon": 0.949,
    "mug_top": 0.939,
    "piston": 0.950,
    "rectangle": 0.983,
    "square": 0.994,
    "star5": 0.957,
    "triangle": 0.956,
}


def _iou_normalised(section_pieces: list[Polygon], decoded_mm: np.ndarray, scale: float) -> float:
    exact = shapely.union_all([shapely.make_valid(p) for p in section_pieces])
    decoded = shapely.make_valid(Polygon(np.c_[decoded_mm[:, 0] / scale, decoded_mm[:, 1]]))
    return float(exact.intersection(decoded).area / exact.union(decoded).area)


@cache
def _canonical_caging(name: str) -> CagingResult:
    canonical, _ = canonical_polygon(reference_points(name))
    return caging_set(canonical)


# ---------------------------------------------------------------------------------------------------
# feature x


def test_disc_feature_is_one_over_sqrt_pi() -> None:
    r = 20.0
    x = feature_x(shapes.disc(r, 720))
    # rho = r (up to the 720-gon's chords), l = sqrt(pi r^2)
    np.testing.assert_allclose(x, r / math.sqrt(math.pi * r * r), rtol=1e-4)
    assert x.shape == (DEFAULT_M_X,)


def test_rectangle_feature_along_the_axes() -> None:
    w, h = 60.0, 30.0
    x = feature_x(shapes.rectangle(w, h), m_x=8)
    scale = math.sqrt(w * h)
    phi = ray_angles(8)
    # the ray at phi meets the side x = w/2 or y = h/2, whichever comes first
    expected = np.minimum(
        w / 2 / np.maximum(np.abs(np.cos(phi)), 1e-300), h / 2 / np.maximum(np.abs(np.sin(phi)), 1e-300)
    )
    np.testing.assert_allclose(x, expected / scale, rtol=1e-12)


@settings(max_examples=40, deadline=None)
@given(
    angle=st.floats(-math.pi, math.pi),
    shift=st.tuples(st.floats(-500, 500), st.floats(-500, 500)),
    scale=st.floats(0.2, 20.0),
)
def test_feature_is_invariant_to_pose_and_size(
    angle: float, shift: tuple[float, float], scale: float
) -> None:
    moved = scale * ASYMMETRIC_L @ rotation(angle).T + np.asarray(shift)
    np.testing.assert_allclose(feature_x(moved), feature_x(ASYMMETRIC_L), atol=1e-9)


def test_outermost_crossing_and_missed_rays() -> None:
    # a C open to +x around the origin: the ray along +x leaves through the gap and misses it
    c_shape = np.array(
        [[-10, -10], [10, -10], [10, -6], [-6, -6], [-6, 6], [10, 6], [10, 10], [-10, 10]], float
    )
    rho = radial_extent(c_shape, np.array([0.0, math.pi, math.pi / 2]))
    np.testing.assert_allclose(rho, [0.0, 10.0, 10.0])
    # from outside a square, the ray through it reports its far side
    square = shapes.square(2.0)
    assert radial_extent(square, np.array([0.0]), (-5.0, 0.0))[0] == pytest.approx(6.0)


@pytest.mark.parametrize("m", [0, 2, -1, 2.5, True])
def test_bad_counts_are_refused(m: object) -> None:
    with pytest.raises(InvalidInputError, match="m_x"):
        feature_x(shapes.square(), m_x=m)  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------------------------
# label y


def test_decode_then_encode_is_the_identity_on_regular_sections() -> None:
    # a decoded label whose area centroid is its centre (equal radii: a regular m_y-gon about it) encodes
    # back to itself; X0 may lie anywhere inside, off the centre
    rng = np.random.default_rng(5)
    scale = 37.0
    for _ in range(20):
        radius = rng.uniform(0.05, 0.4)
        offset = rng.uniform(-0.5, 0.5, 2) * radius
        y = np.concatenate(
            [[rng.uniform(-0.3, 0.3), rng.uniform(-0.7, 0.7)], offset, [0.1], np.full(DEFAULT_M_Y, radius)]
        )
        polygon = decode_label(y, scale)
        assert polygon.shape == (DEFAULT_M_Y, 2)
        x0, theta0 = label_centre(y, scale)
        again = encode_label(polygon, scale, (x0, theta0), y0_mm=label_y0(y, scale))
        np.testing.assert_allclose(again, y, atol=1e-12)


def test_decode_scales_x_by_l_and_theta_by_the_plane() -> None:
    m, scale = 4, 50.0
    du, dv = 0.05, -0.02
    y = np.array([0.1, 0.2, du, dv, 0.0, 0.3, 0.3, 0.3, 0.3])
    polygon = decode_label(y, scale)
    # about the centre (u, v) = (x0 / l + du, THETA_SCALE theta0 + dv): psi = 0 adds 0.3 to u, psi = pi/2
    # adds 0.3 to v; then x = l u and theta = v / THETA_SCALE
    assert polygon[0] == pytest.approx([scale * (0.1 + du + 0.3), 0.2 + dv / THETA_SCALE])
    assert polygon[1] == pytest.approx([scale * (0.1 + du), 0.2 + (dv + 0.3) / THETA_SCALE])
    assert len(polygon) == m


def test_negative_predicted_radii_are_clipped() -> None:
    y = np.array([0.0, 0.0, 0.0, 0.0, 0.0, -0.1, 0.2, 0.2, -0.3])
    np.testing.assert_array_equal(label_radii(y), [0.0, 0.2, 0.2, 0.0])
    assert decode_label(y, 10.0)[0] == pytest.approx([0.0, 0.0])


@pytest.mark.parametrize("bad", [np.zeros(7), np.zeros((2, 8)), np.array([0, 0, 0, 0, 0, 1, 1, np.nan])])
def test_malformed_labels_are_refused(bad: np.ndarray) -> None:
    with pytest.raises(InvalidInputError, match="y must be"):
        decode_label(bad, 10.0)


def test_bad_scale_is_refused() -> None:
    with pytest.raises(InvalidInputError, match="scale_mm"):
        decode_label(np.ones(9), 0.0)


def test_non_star_section_is_replaced_by_its_radial_hull() -> None:
    # a U in the scaled plane around X0 = (0, 0), which lies in the U's bay (outside it), as does the U's
    # centroid: the radii are then taken about X0, and the outermost crossing fills the bay
    u_shape = np.array([[-2, -2], [2, -2], [2, 2], [1, 2], [1, -1], [-1, -1], [-1, 2], [-2, 2]], float)
    ring = np.c_[u_shape[:, 0], u_shape[:, 1] / THETA_SCALE]  # (x mm with l = 1, theta)
    y = encode_label(ring, 1.0, (0.0, 0.0), m_y=4)
    np.testing.assert_allclose(y[2:4], [0.0, 0.0])  # the centroid (0, -1/7) is not inside: no offset
    np.testing.assert_allclose(y[5:], [2.0, 0.0, 2.0, 2.0])  # the ray into the bay misses: 0 there


def test_radii_are_taken_about_the_centroid_when_x0_is_at_the_edge() -> None:
    # a square section [0, 2] x [-1, 1] (scaled plane) with X0 on its left edge: about X0 the rays to the
    # left would see nothing; about the centroid (1, 0) every ray meets the far side
    square = np.array([[0, -1], [2, -1], [2, 1], [0, 1]], float)
    ring = np.c_[square[:, 0], square[:, 1] / THETA_SCALE]
    y = encode_label(ring, 1.0, (0.0, 0.0), m_y=4)
    np.testing.assert_allclose(y[:5], [0.0, 0.0, 1.0, 0.0, 0.0])
    np.testing.assert_allclose(y[5:], [1.0, 1.0, 1.0, 1.0])
    np.testing.assert_allclose(decode_label(y, 1.0)[:, 0], [2.0, 1.0, 0.0, 1.0])


def test_encode_picks_the_piece_that_holds_x0() -> None:
    result = _canonical_caging("cup_side")
    assert result.section is not None and result.primary is not None
    x0, _, theta0 = result.primary.X0
    y = encode_caging(result)
    assert y is not None and y.shape == (5 + DEFAULT_M_Y,)
    assert label_centre(y, result.scale_mm) == pytest.approx((x0, theta0))
    assert label_y0(y, result.scale_mm) == pytest.approx(result.primary.X0[1])
    assert np.all(y[5:] > 0)  # the centre lies inside the encoded piece: every ray meets its boundary


def test_no_cage_has_no_label() -> None:
    canonical, _ = canonical_polygon(reference_points("knife"))
    assert encode_caging(caging_set(canonical)) is None


@pytest.mark.parametrize("name", sorted(ENCODING_IOU_FLOOR))
def test_encoding_loss_on_the_golden_shapes(name: str) -> None:
    result = _canonical_caging(name)
    assert result.section is not None
    scale = result.scale_mm
    pieces = [
        Polygon(
            np.c_[p.exterior[:, 0] / scale, p.exterior[:, 1]],
            [np.c_[h[:, 0] / scale, h[:, 1]] for h in p.holes],
        )
        for p in result.section.pieces
    ]
    y = encode_caging(result)
    assert y is not None
    assert _iou_normalised(pieces, decode_label(y, scale), scale) >= ENCODING_IOU_FLOOR[name] - 0.01


def test_golden_floor_table_covers_every_caged_reference_shape() -> None:
    assert set(ENCODING_IOU_FLOOR) == set(REFERENCE_SHAPES) - {"knife"}


# ---------------------------------------------------------------------------------------------------
# frames


def test_canonical_polygon_is_centred_and_principal() -> None:
    moved = ASYMMETRIC_L @ rotation(0.8).T + [100.0, -40.0]
    canonical, frame = canonical_polygon(moved)
    again = canonical_frame(canonical)
    np.testing.assert_allclose(again.centroid, [0.0, 0.0], atol=1e-9)
    assert again.alpha == pytest.approx(0.0, abs=1e-9)
    assert again.area == pytest.approx(frame.area) == pytest.approx(polygon_area(ASYMMETRIC_L))


@settings(max_examples=30, deadline=None)
@given(
    angle=st.floats(-math.pi, math.pi),
    X=st.tuples(st.floats(-15, 15), st.floats(-15, 15), st.floats(-math.pi, math.pi)),
)
def test_theta_image_is_theta_canonical_minus_alpha(angle: float, X: tuple[float, float, float]) -> None:
    image = ASYMMETRIC_L @ rotation(angle).T + [30.0, 12.0]
    canonical, frame = canonical_polygon(image)
    x, y, theta_c = X
    section = section_to_input(np.array([[x, theta_c]]), frame.alpha)
    theta_i = float(section[0, 1])
    assert -math.pi <= theta_i < math.pi
    centred = image - frame.centroid
    g_image = grasp_function(centred, np.array([[x, y, theta_i]]))
    g_canonical = grasp_function(canonical, np.array([[x, y, theta_c]]))
    np.testing.assert_allclose(g_image, g_canonical, rtol=1e-9, atol=1e-9)


def test_section_to_input_keeps_the_polygon_in_one_piece() -> None:
    ring = np.array([[0.0, 3.0], [1.0, 3.1], [1.0, 3.3], [0.0, 3.2]])
    out = section_to_input(ring, -0.5)  # theta about 3.7: shifted by one turn, not torn
    np.testing.assert_allclose(np.diff(out[:, 1]), np.diff(ring[:, 1]))
    np.testing.assert_allclose(out[:, 0], ring[:, 0])
    assert -math.pi <= out[:, 1].mean() < math.pi
