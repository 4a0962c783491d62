"""Corner restoration: blur-rounded sharp corners come back, curves and real fillets stay as seen."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.special import ndtri

from app.core.vision.corners import edge_blur_px, restore_corners, sharp_corner_retreat
from app.core.vision.silhouette import _outer_contour
from tests.core.vision.synth import _coverage

SIZE = 200  # px, square images


def blurred(polygon_px: np.ndarray, sigma: float) -> np.ndarray:
    """The object's pixel coverage blurred by ``sigma`` px: what the segmentation's edge field is."""
    out = cv2.GaussianBlur(_coverage(polygon_px, SIZE, SIZE), (0, 0), sigma)
    return np.asarray(out)


def outline(field: np.ndarray) -> np.ndarray:
    rows, cols = np.flatnonzero((field > 0.5).any(axis=1)), np.flatnonzero((field > 0.5).any(axis=0))
    bbox = (int(cols[0]), int(rows[0]), int(cols[-1] - cols[0] + 1), int(rows[-1] - rows[0] + 1))
    return _outer_contour(field.astype(np.float32), 0.5, bbox)


def regular(n: int, radius: float, rotation: float) -> np.ndarray:
    a = rotation + 2 * np.pi * np.arange(n) / n
    return np.stack([100 + radius * np.cos(a), 100 + radius * np.sin(a)], axis=1)


def rounded(polygon_px: np.ndarray, radius: float) -> np.ndarray:
    p = shapely.Polygon(polygon_px).buffer(-radius).buffer(radius, quad_segs=32)
    return np.asarray(p.exterior.coords)[:-1]


def corner_gaps(ring: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """How far each true corner lies from the outline (px)."""
    line = shapely.Polygon(ring).exterior
    return np.array([line.distance(shapely.Point(c)) for c in corners])


T = np.linspace(0, 2 * np.pi, 400, endpoint=False)
L_SHAPE = np.array([[40.0, 40], [160, 40], [160, 80], [80, 80], [80, 160], [40, 160]]) + 0.3
SHARP = {
    "square": regular(4, 50, 0.3),
    "hexagon": regular(6, 45, 0.1),
    "triangle": regular(3, 60, 0.2),
    "L-shape": L_SHAPE,  # a concave corner: its outline bulges out instead of cutting in
}
SMOOTH = {
    "circle r 40": np.c_[100 + 40 * np.cos(T), 100 + 40 * np.sin(T)],
    "circle r 15": np.c_[100 + 15 * np.cos(T), 100 + 15 * np.sin(T)],
    "ellipse 70 x 25": np.c_[100 + 70 * np.cos(T), 100 + 25 * np.sin(T)],
    "square with 4 px fillets": rounded(regular(4, 50, 0.3), 4.0),
    "square with 8 px fillets": rounded(regular(4, 50, 0.3), 8.0),
}


def test_sharp_corner_retreat_is_where_a_blurred_wedge_covers_half() -> None:
    # a right angle: Phi(h)^2 = 1/2 with h = d sin 45 degrees (the two sides are independent)
    assert sharp_corner_retreat(math.pi / 2) == pytest.approx(ndtri(math.sqrt(0.5)) / math.sin(math.pi / 4))
    # a straight outline does not retreat; a concave corner bulges out by its convex complement's
    assert sharp_corner_retreat(1e-9) == pytest.approx(0.0, abs=1e-6)
    assert sharp_corner_retreat(-2.0) == sharp_corner_retreat(2.0)
    # any angle, against counting Gaussian samples inside the wedge at the predicted point
    rng = np.random.default_rng(0)
    samples = rng.normal(size=(2_000_000, 2))
    for turn in (math.radians(40), math.radians(60), math.radians(130)):
        half = 0.5 * (math.pi - turn)  # half the interior angle, bisector along +x
        p = samples + [sharp_corner_retreat(turn), 0.0]
        inside = np.abs(np.arctan2(p[:, 1], p[:, 0])) < half
        assert inside.mean() == pytest.approx(0.5, abs=2e-3)
    with pytest.raises(ValueError, match="turn_rad"):
        sharp_corner_retreat(0.0)


@pytest.mark.parametrize("sigma", [0.6, 1.0, 1.5])
@pytest.mark.parametrize("name", list(SHARP))
def test_blurred_sharp_corners_come_back(name: str, sigma: float) -> None:
    polygon = SHARP[name]
    field = blurred(polygon, sigma)
    ring = outline(field)
    before = corner_gaps(ring, polygon)
    after = corner_gaps(restore_corners(ring, field), polygon)
    assert before.max() > 0.3, f"the blur should round the corners: {before}"
    assert after.max() < 0.15, f"corners still {np.round(after, 3)} px off (were {np.round(before, 3)})"


@pytest.mark.parametrize("sigma", [0.6, 1.0, 1.5])
@pytest.mark.parametrize("name", list(SMOOTH))
def test_curves_and_real_fillets_are_left_as_seen(name: str, sigma: float) -> None:
    field = blurred(SMOOTH[name], sigma)
    ring = outline(field)
    assert restore_corners(ring, field) is ring


def test_a_fillet_is_told_from_a_sharp_corner_by_the_measured_blur() -> None:
    """A 2 px fillet retreats 0.83 px at a right angle, a sharp corner at sigma 0.67 px (0.6 px blur and
    the pixel's own box) 0.51 px: kept. At sigma 1.5 px the two cannot be told apart, and the rule
    restores the corner (documented, the error is the fillet's 0.41 r)."""
    square = regular(4, 50, 0.3)
    field = blurred(rounded(square, 2.0), 0.6)
    ring = outline(field)
    assert restore_corners(ring, field) is ring
    field = blurred(rounded(square, 2.0), 1.5)
    assert corner_gaps(restore_corners(outline(field), field), square).max() < 0.15


def test_noisy_sides_are_not_taken_for_straight_ones() -> None:
    square = regular(4, 50, 0.3)
    field = blurred(square, 0.8)
    ring = outline(field)
    rng = np.random.default_rng(3)
    noisy = ring + rng.normal(0, 0.15, ring.shape)
    assert restore_corners(noisy, field) is noisy


@pytest.mark.parametrize("sigma", [1.0, 1.5, 2.0])
def test_edge_blur_is_read_from_a_straight_edge(sigma: float) -> None:
    """Within 12 %, biased high by the bilinear reading between pixels (0.82 px for the 0.67 px of a
    0.6 px blur; the retreat rule's slack covers it)."""
    field = blurred(regular(4, 60, 0.2), sigma)
    ring = outline(field)
    normal = np.gradient(ring, axis=0)[:, ::-1] * [1, -1]
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    corners = regular(4, 60, 0.2)
    keep = np.linalg.norm(ring[:, None, :] - corners[None], axis=2).min(axis=1) > 8  # the sides only
    assert keep.sum() > 100
    effective = math.hypot(sigma, 1 / math.sqrt(12))  # the blur and the pixel's box
    assert edge_blur_px(field, ring[keep], normal[keep]) == pytest.approx(effective, rel=0.12)
    assert edge_blur_px(np.zeros((SIZE, SIZE)), ring[keep], normal[keep]) is None


@settings(max_examples=40, deadline=None)
@given(
    n=st.integers(3, 8),
    radius=st.floats(30, 70),
    rotation=st.floats(0, 2 * math.pi),
    jitter=st.lists(st.floats(-0.3, 0.3), min_size=8, max_size=8),
    sigma=st.floats(0.5, 1.8),
)
def test_restoring_never_moves_the_outline_away_from_the_polygon(
    n: int, radius: float, rotation: float, jitter: list[float], sigma: float
) -> None:
    """On any convex polygon: the restored outline is no further from the true one than the traced
    outline was (Hausdorff, to 0.05 px), and every point it adds lies within the blur's reach."""
    angles = rotation + 2 * np.pi * (np.arange(n) + np.asarray(jitter[:n])) / n
    polygon = np.c_[100 + radius * np.cos(angles), 100 + radius * np.sin(angles)]
    field = blurred(polygon, sigma)
    ring = outline(field)
    restored = restore_corners(ring, field)
    truth = shapely.Polygon(polygon).exterior
    before = shapely.hausdorff_distance(shapely.Polygon(ring).exterior, truth, densify=0.05)
    after = shapely.hausdorff_distance(shapely.Polygon(restored).exterior, truth, densify=0.05)
    assert after <= before + 0.05
    moved = shapely.hausdorff_distance(shapely.Polygon(restored).exterior, shapely.Polygon(ring).exterior)
    assert moved <= max(2.0, 3 * 1.15 * math.hypot(sigma, 1 / math.sqrt(12)))
