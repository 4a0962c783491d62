from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.core.shape import ShapeContextSettings, describe, match, shape_context_distance, similarity
from app.core.shape.matching import chi2_costs
from app.core.shape.tps import fit_tps
from app.errors import InvalidInputError
from tests import shapes
from tests.core.shape.contours import ASYMMETRIC_L, MPEG7_DIR, mpeg7_contour, random_contours, rotate

DEFAULT = ShapeContextSettings()
HUNGARIAN = ShapeContextSettings(matching="hungarian", rotation_invariant=False, mirror=False)
FIXED_FRAME = ShapeContextSettings(rotation_invariant=False)
# Translating, scaling or (tangent-relative) rotating a contour changes its normalised samples by
# rounding only, and the histograms snap angles and radii to a grid far finer than a bin before
# binning them, so even pairs exactly on a bin edge (a square's sides at 45 degrees) bin alike:
# the distance is 0 up to floating-point noise in the spline.
INVARIANCE_TOL = 1e-9


@settings(max_examples=25, deadline=None)
@given(contour=random_contours)
@pytest.mark.parametrize("s", [DEFAULT, HUNGARIAN, FIXED_FRAME], ids=["default", "hungarian", "fixed-frame"])
def test_a_shape_is_at_distance_zero_from_itself_and_fully_similar(s: ShapeContextSettings, contour) -> None:
    d = describe(contour, s)
    m = match(d, d, s)
    assert m.distance == pytest.approx(0.0, abs=1e-12)
    assert m.n_left == 0 and m.mean_cosine == pytest.approx(1.0)
    assert similarity(m, d_thd=0.5) == pytest.approx(1.0)


@settings(max_examples=25, deadline=None)
@given(
    contour=random_contours,
    shift=st.tuples(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3)),
    scale=st.floats(1e-2, 1e3),
)
def test_translation_and_scale_do_not_change_the_distance(contour, shift, scale: float) -> None:
    moved = contour * scale + np.array(shift)
    assert shape_context_distance(contour, moved, FIXED_FRAME) <= INVARIANCE_TOL
    assert shape_context_distance(moved, contour, DEFAULT) <= INVARIANCE_TOL


@settings(max_examples=25, deadline=None)
@given(contour=random_contours, theta=st.floats(-math.pi, math.pi))
def test_rotation_does_not_change_the_distance_when_rotation_invariant(contour, theta: float) -> None:
    turned = rotate(contour, theta)
    m = match(describe(contour), describe(turned))
    assert m.distance <= INVARIANCE_TOL
    assert similarity(m, d_thd=0.5) == pytest.approx(1.0, abs=INVARIANCE_TOL)


@pytest.mark.parametrize("sides", [3, 4, 6, 8, 12])
def test_regular_polygons_are_invariant_too(sides: int) -> None:
    # whole families of their point pairs lie exactly on bin edges (directions at multiples of
    # 360 / sides degrees): without the snapping, rounding moved some across (d_p up to 0.03)
    polygon = shapes.regular_polygon(sides, 20.0)
    for s in (DEFAULT, FIXED_FRAME):
        for scale in (1e-2, 3.0, 1e3):
            assert shape_context_distance(polygon, polygon * scale + [1e3, -2.0], s) <= INVARIANCE_TOL
    assert shape_context_distance(polygon, rotate(polygon, 0.7), DEFAULT) <= INVARIANCE_TOL


def test_rotation_matters_in_the_fixed_frame() -> None:
    assert shape_context_distance(ASYMMETRIC_L, rotate(ASYMMETRIC_L, 2.0), FIXED_FRAME) > 0.1


# Without a warp d_p is symmetric: the cyclic order-preserving matchings of a to b are
# those of b to a, and the reflection of a against b is b's reflection against a (the angular bins
# are centred, so reflecting maps bins onto bins). Only the TPS step breaks the symmetry: d(a, b)
# warps a onto b, d(b, a) b onto a, and the regularised splines and re-computed histograms differ.
# With the default settings, on 2,000 random pairs of these shapes (d_p up to 0.23):
# |d_ab - d_ba| <= 0.039, and <= 0.02 + 0.113 max(d_ab, d_ba); half of the pairs were exactly
# symmetric (the warp did not lower d_p and was undone). The bound below leaves a margin.
SYMMETRY_ABS, SYMMETRY_REL = 0.02, 0.2


@settings(max_examples=40, deadline=None)
@given(a=random_contours, b=random_contours)
def test_distance_is_nearly_symmetric(a, b) -> None:
    da, db = describe(a), describe(b)
    d_ab, d_ba = match(da, db).distance, match(db, da).distance
    assert abs(d_ab - d_ba) <= SYMMETRY_ABS + SYMMETRY_REL * max(d_ab, d_ba)


@settings(max_examples=40, deadline=None)
@given(
    contour=random_contours,
    linear=st.tuples(*[st.floats(-2, 2)] * 4).filter(lambda m: abs(m[0] * m[3] - m[1] * m[2]) > 0.2),
    offset=st.tuples(st.floats(-5, 5), st.floats(-5, 5)),
    regularisation=st.sampled_from([0.0, 0.1, 1.0, 10.0]),
)
def test_tps_of_an_affine_map_has_no_bending(contour, linear, offset, regularisation: float) -> None:
    source = describe(contour).points
    A = np.array(linear).reshape(2, 2)
    target = source @ A.T + np.array(offset)
    tps = fit_tps(source, target, regularisation)
    assert abs(tps.bending_energy) <= 1e-9
    np.testing.assert_allclose(tps(source), target, atol=1e-9)


def test_tps_bends_for_a_non_affine_map() -> None:
    source = describe(shapes.ellipse()).points
    target = source + 0.1 * np.stack([np.sin(3 * source[:, 1]), np.zeros(len(source))], axis=1)
    assert fit_tps(source, target, 0.0).bending_energy > 1e-4


def test_chi2_costs_are_belongie_formula() -> None:
    rng = np.random.default_rng(0)
    ha = rng.random((7, 12)) * (rng.random((7, 12)) < 0.5)
    hb = rng.random((5, 12)) * (rng.random((5, 12)) < 0.5)
    ha[0] = 0.0  # a point with no neighbour in range
    ha /= np.maximum(ha.sum(axis=1, keepdims=True), 1e-300)
    hb /= hb.sum(axis=1, keepdims=True)
    num = (ha[:, None, :] - hb[None, :, :]) ** 2
    den = ha[:, None, :] + hb[None, :, :]
    expected = 0.5 * np.where(den > 0, num / np.where(den > 0, den, 1), 0).sum(axis=2)
    np.testing.assert_allclose(chi2_costs(ha, hb), expected, atol=1e-12)


def test_dp_correspondences_keep_the_contour_order() -> None:
    a, b = describe(shapes.star()), describe(rotate(shapes.star(6, 30, 15), 0.3))
    m = match(a, b)
    assert np.all(np.diff(m.pairs[:, 0]) > 0)
    # cyclically increasing on b: one wrap at most
    assert np.count_nonzero(np.diff(m.pairs[:, 1]) < 0) <= 1


def test_circle_is_closer_to_an_ellipse_than_to_a_star() -> None:
    for s in (DEFAULT, HUNGARIAN):
        circle = describe(shapes.disc(), s)
        ellipse, star = describe(shapes.ellipse(60, 40), s), describe(shapes.star(), s)
        assert match(circle, ellipse, s).distance < match(circle, star, s).distance
        assert match(ellipse, circle, s).distance < match(star, circle, s).distance


def test_mirror_matching_finds_the_reflection() -> None:
    reflected = ASYMMETRIC_L * np.array([-1.0, 1.0])
    s = ShapeContextSettings(mirror=True)
    m = match(describe(reflected, s), describe(ASYMMETRIC_L, s), s)
    assert m.mirrored and m.distance <= INVARIANCE_TOL
    # the pairs refer to the reflected shape's own samples: each lands on its mirror image
    warped_back = m.warped[m.pairs[:, 0]]
    np.testing.assert_allclose(warped_back, describe(ASYMMETRIC_L, s).points[m.pairs[:, 1]], atol=1e-6)
    plain = ShapeContextSettings(mirror=False)
    assert shape_context_distance(reflected, ASYMMETRIC_L, plain) > 0.05


def test_descriptors_from_other_settings_are_refused() -> None:
    a = describe(shapes.star(), ShapeContextSettings(n_points=50))
    with pytest.raises(InvalidInputError, match="other settings"):
        match(a, describe(shapes.star()))


MPEG7_CLASSES = ["Heart", "bell", "fork", "hammer", "key"]


@pytest.mark.skipif(not (MPEG7_DIR / "png").is_dir(), reason=f"MPEG-7 silhouettes not found in {MPEG7_DIR}")
def test_mpeg7_shapes_are_closest_to_their_own_class() -> None:
    queries = {c: describe(mpeg7_contour(f"{c}-1")) for c in MPEG7_CLASSES}
    mates = {c: describe(mpeg7_contour(f"{c}-2")) for c in MPEG7_CLASSES}
    for c in MPEG7_CLASSES:
        same = match(queries[c], mates[c]).distance
        others = [match(queries[c], mates[o]).distance for o in MPEG7_CLASSES if o != c]
        assert same < min(others), c


@settings(max_examples=15, deadline=None)
@given(random_contours, random_contours)
def test_a_supplied_mirror_image_gives_the_same_match(a, b) -> None:
    from app.core.shape.descriptor import mirrored

    s = ShapeContextSettings()
    da, db = describe(a, s), describe(b, s)
    plain = match(da, db, s)
    supplied = match(da, db, s, a_mirrored=mirrored(da, s))
    assert supplied.distance == plain.distance and supplied.mirrored == plain.mirrored
    assert np.array_equal(supplied.pairs, plain.pairs)


@settings(max_examples=40, deadline=None)
@given(a=random_contours, b=random_contours)
def test_the_assignment_ceiling_changes_no_match(a, b) -> None:
    """The reflection's and the warp's assignments stop once they cannot beat the d_p they must beat;
    the match is the one computed without that ceiling, to the bit."""
    from app.core.shape import matching

    da, db = describe(a), describe(b)
    fast = match(da, db)
    with pytest.MonkeyPatch.context() as patched:
        patched.setattr(matching, "_dp_ceiling", lambda *args: math.inf)
        full = match(da, db)
    assert fast.distance == full.distance
    assert fast.mirrored == full.mirrored
    np.testing.assert_array_equal(fast.pairs, full.pairs)
    np.testing.assert_array_equal(fast.warped, full.warped)
