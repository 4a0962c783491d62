"""The compiled shape-context kernels against plain statements of the same rules (tests/twins.py).

Each fast path here (a polynomial arctangent with margins, a compiled np.interp, bounded pruning of
the cyclic DP, a closed-form 2 x 2 SVD) claims to give what the plain rule gives: bit for bit where it
skips work, to rounding where it reorders sums.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from app.core.shape import ShapeContextSettings, ShapeDescriptor, describe
from app.core.shape.descriptor import (
    ATAN_MAX_ERROR,
    _fast_atan2,
    _singular_values,
    _without_repeats,
    histograms,
    mean_pair_distance,
    mirrored,
    sample_contour,
    tangent_angles,
)
from app.core.shape.matching import _cyclic_dp, _matched_terms, _mean_cosine, chi2_costs
from app.core.shape.tps import _kernel, affine_cost, tps_kernel
from tests import shapes
from tests.core.shape.contours import random_contours, rotate
from tests.twins import brute_force_cyclic_dp, numpy_histograms, numpy_resample


def test_the_polynomial_arctangent_is_within_its_stated_error() -> None:
    rng = np.random.default_rng(0)
    z = np.linspace(0.0, 1.0, 50_001)
    # every octant, the axes, signed zeros, and random directions at random scales
    dx = np.concatenate([np.ones_like(z), z, -z, -np.ones_like(z), [0.0, -0.0, 1.0, -1.0, 0.0]])
    dy = np.concatenate([z, np.ones_like(z), -np.ones_like(z), -z, [1.0, 1.0, 0.0, -0.0, -0.0]])
    scale = 10.0 ** rng.uniform(-6, 6, 50_000)
    dx = np.concatenate([dx, rng.normal(size=50_000) * scale])
    dy = np.concatenate([dy, rng.normal(size=50_000) * scale])
    approx = np.array([_fast_atan2(y, x) for y, x in zip(dy.tolist(), dx.tolist(), strict=True)])
    exact = np.arctan2(dy, dx)
    # the two sides of the cut at +-pi are the same direction
    error = np.abs((approx - exact + math.pi) % (2 * math.pi) - math.pi)
    assert error.max() <= ATAN_MAX_ERROR
    # and the bound is not loose by orders of magnitude (it sizes the fast path's margin)
    assert error.max() > ATAN_MAX_ERROR / 10


def _edge_heavy_outlines() -> list[np.ndarray]:
    # squares and regular polygons at multiples of 15 degrees put many point pairs exactly on bin
    # edges (45 degrees, equal distances): the exact path of the kernel
    out = [
        rotate(shapes.regular_polygon(sides, 25.0), k * math.pi / 12)
        for sides in (3, 4, 6, 8)
        for k in range(0, 24, 3)
    ]
    return [*out, shapes.square(40.0) * 3.0 + [17.0, -4.0], shapes.l_shape()]


@pytest.mark.parametrize(
    "s",
    [
        ShapeContextSettings(),
        ShapeContextSettings(rotation_invariant=False),
        ShapeContextSettings(n_points=37, n_radial=3, n_angular=7, r_inner=0.2, r_outer=1.5),
        ShapeContextSettings(n_points=24, n_radial=1, n_angular=1),
    ],
    ids=["default", "fixed-frame", "odd-bins", "one-bin"],
)
def test_histograms_bin_exactly_as_the_plain_rule_on_edge_heavy_shapes(s: ShapeContextSettings) -> None:
    for outline in _edge_heavy_outlines():
        d = describe(outline, s)
        args = (d.points, d.tangents, s.rotation_invariant, s.n_radial, s.n_angular, s.r_inner, s.r_outer)
        np.testing.assert_array_equal(histograms(d.points, d.tangents, s), numpy_histograms(*args))
        np.testing.assert_array_equal(d.histograms, numpy_histograms(*args))


@settings(max_examples=60, deadline=None)
@given(
    contour=random_contours,
    theta=st.floats(-math.pi, math.pi),
    scale=st.floats(1e-3, 1e3),
    rotation_invariant=st.booleans(),
)
def test_histograms_bin_exactly_as_the_plain_rule(
    contour: np.ndarray, theta: float, scale: float, rotation_invariant: bool
) -> None:
    s = ShapeContextSettings(rotation_invariant=rotation_invariant)
    d = describe(rotate(contour, theta) * scale, s)
    # the warped shapes of a match are not in the unit frame: bin those too
    for points in (d.points, d.points * 1.37 + 0.2):
        tangents = tangent_angles(points)
        args = (points, tangents, rotation_invariant, s.n_radial, s.n_angular, s.r_inner, s.r_outer)
        np.testing.assert_array_equal(histograms(points, tangents, s), numpy_histograms(*args))


@settings(max_examples=60, deadline=None)
@given(
    contour=random_contours,
    reverse=st.booleans(),
    n=st.integers(3, 300),
    shift=st.tuples(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3)),
)
def test_resampling_is_np_interp_bit_for_bit(contour: np.ndarray, reverse: bool, n: int, shift) -> None:
    outline = (contour[::-1] if reverse else contour) * 37.0 + np.asarray(shift)
    np.testing.assert_array_equal(sample_contour(outline, n), numpy_resample(outline, n))


def test_mean_pair_distance_averages_distinct_pairs() -> None:
    points = np.random.default_rng(3).normal(size=(57, 2))
    diff = points[:, None, :] - points[None, :, :]
    expected = np.sqrt((diff**2).sum(axis=2)).sum() / (57 * 56)
    assert mean_pair_distance(points) == pytest.approx(expected, rel=1e-13)


def _cost_matrices(draw: st.DrawFn) -> np.ndarray:
    n = draw(st.integers(2, 24))
    m = draw(st.integers(2, 24))
    kind = draw(st.sampled_from(["uniform", "ties", "banded"]))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    if kind == "uniform":
        return rng.uniform(0.0, 1.0, (n, m))
    if kind == "ties":  # few distinct values: many equal-cost paths and shifts
        return rng.integers(0, 3, (n, m)) / 8.0
    # a good diagonal at one shift, as real shapes give: the pruning's case
    shift = int(rng.integers(0, m))
    C = rng.uniform(0.3, 1.0, (n, m))
    for i in range(n):
        C[i, (shift + (i * m) // n) % m] = rng.uniform(0.0, 0.05)
    return C


cost_matrices = st.composite(_cost_matrices)()


@settings(max_examples=150, deadline=None)
@given(C=cost_matrices, skip=st.sampled_from([0.05, 0.125, 0.3, 1.0 / 3.0]))
def test_pruned_cyclic_dp_is_the_full_divide_and_conquer_exactly(C: np.ndarray, skip: float) -> None:
    assert _cyclic_dp(C, skip, True) == _cyclic_dp(C, skip, False)


@settings(max_examples=60, deadline=None)
@given(C=cost_matrices, skip=st.sampled_from([0.05, 0.125, 0.3]))
def test_cyclic_dp_finds_the_cheapest_shift_of_all(C: np.ndarray, skip: float) -> None:
    costs = brute_force_cyclic_dp(C, skip)
    shift, cost = _cyclic_dp(C, skip)
    assert cost == pytest.approx(costs.min(), abs=1e-12)
    assert costs[shift] == pytest.approx(costs.min(), abs=1e-12)


@settings(max_examples=150, deadline=None)
@given(
    C=cost_matrices,
    skip=st.sampled_from([0.05, 0.125, 1.0 / 3.0]),
    where=st.sampled_from([-0.2, -1e-3, 0.0, 1e-12, 1e-3, 0.2, math.inf]),
)
@example(C=np.array([[0.25, 0.0], [0.0, 0.0]]), skip=0.05, where=math.inf)  # a zero-cost match, no ceiling
def test_a_ceiling_changes_nothing_below_it_and_only_says_more_above(
    C: np.ndarray, skip: float, where: float
) -> None:
    exact = _cyclic_dp(C, skip, True)
    # ``where`` inf is no ceiling at all (and 0 x inf would be NaN for a match that costs nothing)
    ceiling = math.inf if math.isinf(where) else exact[1] * (1.0 + where)
    shift, cost = _cyclic_dp(C, skip, True, ceiling)
    if cost <= ceiling + 1e-9 * (1.0 + abs(ceiling)):  # the caller takes this as the answer
        assert (shift, cost) == exact
    else:  # the caller takes it as "costs more than the ceiling"
        assert exact[1] > ceiling
        assert where < 0.0


def test_pruned_cyclic_dp_on_real_shape_costs() -> None:
    outlines = [shapes.l_shape(), shapes.square(30.0), shapes.ellipse(40.0, 15.0)]
    outlines += [rotate(shapes.regular_polygon(5, 20.0), 0.3), shapes.regular_polygon(12, 9.0)]
    ds = [describe(o) for o in outlines]
    for a in ds:
        for b in ds:
            C = chi2_costs(a.histograms, b.histograms)
            assert _cyclic_dp(C, 0.125, True) == _cyclic_dp(C, 0.125, False)


@settings(max_examples=200, deadline=None)
@given(entries=st.lists(st.floats(-1e3, 1e3), min_size=4, max_size=4))
def test_affine_cost_is_the_log_ratio_of_singular_values(entries: list[float]) -> None:
    affine = np.vstack([[0.0, 0.0], np.reshape(entries, (2, 2))])
    s = np.linalg.svd(affine[1:], compute_uv=False)
    if s[1] <= 1e-9 * s[0]:
        return  # near-singular: both are huge or inf, with no digits in common to compare
    # det's rounding is relative to s_1^2: it shows as cond x 1e-16 in the logarithm
    tolerance = 1e-9 if s[1] > 1e-6 * s[0] else 1e-6
    assert affine_cost(affine) == pytest.approx(math.log(s[0] / s[1]), rel=tolerance, abs=1e-12)


def test_affine_cost_of_singular_and_similarity_maps() -> None:
    assert affine_cost(np.array([[0.0, 0.0], [1.0, 2.0], [2.0, 4.0]])) == math.inf
    assert affine_cost(np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]])) == math.inf
    c, s = math.cos(0.7), math.sin(0.7)
    assert affine_cost(np.array([[5.0, 1.0], [3 * c, 3 * s], [-3 * s, 3 * c]])) == pytest.approx(
        0.0, abs=1e-12
    )


def test_the_symmetric_kernel_is_the_kernel() -> None:
    points = np.random.default_rng(5).normal(size=(40, 2))
    points[7] = points[3]  # a repeated point: U(0) = 0
    np.testing.assert_array_equal(tps_kernel(points, points), _kernel(points, points.copy()))


@settings(max_examples=30, deadline=None)
@given(a=random_contours, b=random_contours, is_warped=st.booleans())
def test_matched_terms_are_the_numpy_sums(a: np.ndarray, b: np.ndarray, is_warped: bool) -> None:
    da, db = describe(a), describe(b)
    C = chi2_costs(da.histograms, db.histograms)
    rng = np.random.default_rng(len(a) * 31 + len(b))
    k = int(rng.integers(0, 100))
    pairs = np.stack([np.sort(rng.choice(100, k, replace=False)), rng.choice(100, k, replace=False)], axis=1)
    ia, ib = pairs[:, 0], pairs[:, 1]
    total, rotation, appearance = _matched_terms(
        C, pairs, da.points, db.points, da.tangents, db.tangents, True, is_warped
    )
    pa, pb = da.points[ia], db.points[ib]
    expected_rotation = math.atan2(
        float(np.sum(pa[:, 0] * pb[:, 1] - pa[:, 1] * pb[:, 0])),
        float(np.sum(pa[:, 0] * pb[:, 0] + pa[:, 1] * pb[:, 1])),
    )
    assert total == pytest.approx(float(C[ia, ib].sum()), abs=1e-12)
    assert rotation == pytest.approx(expected_rotation, abs=1e-12)
    if k:
        turn = 0.0 if is_warped else expected_rotation
        expected = float(np.mean(0.5 * (1.0 - np.cos(da.tangents[ia] + turn - db.tangents[ib]))))
        assert appearance == pytest.approx(expected, abs=1e-12)
    else:
        assert appearance == 1.0
    # s_v: cosines between p_k - p_0 (turned) and q_k - q_0; 0 under two pairs
    expected_cosine = 0.0
    if k >= 2:
        c, s = math.cos(rotation), math.sin(rotation)
        turned = pa @ np.array([[c, s], [-s, c]])
        u, v = turned[1:] - turned[0], pb[1:] - pb[0]
        norms = np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1)
        cosines = np.where(norms > 0, (u * v).sum(axis=1) / np.where(norms > 0, norms, 1.0), 0.0)
        expected_cosine = float(cosines.mean())
    assert _mean_cosine(da.points, db.points, pairs, rotation) == pytest.approx(expected_cosine, abs=1e-12)


@settings(max_examples=100, deadline=None)
@given(
    n=st.integers(3, 60),
    thinness=st.sampled_from([1.0, 1e-3, 1e-6, 1e-9, 1e-12, 0.0]),
    theta=st.floats(-math.pi, math.pi),
    seed=st.integers(0, 2**32 - 1),
    offset=st.floats(-1e4, 1e4),
)
def test_singular_values_resolve_thin_outlines_as_lapack_does(
    n: int, thinness: float, theta: float, seed: int, offset: float
) -> None:
    rng = np.random.default_rng(seed)
    points = rotate(np.column_stack([rng.normal(size=n) * 50.0, rng.normal(size=n) * 50.0 * thinness]), theta)
    points += offset
    largest, smallest = _singular_values(points)
    expected = np.linalg.svd(points - points.mean(axis=0), compute_uv=False)
    assert largest == pytest.approx(expected[0], rel=1e-9)
    # the small one to rounding of the large one: what the 1e-9 line check needs
    assert abs(smallest - expected[1]) <= 1e-12 * expected[0] + 1e-9 * expected[1]


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 3), st.integers(0, 3)), min_size=1, max_size=30))
def test_repeats_are_dropped_as_consecutive_and_closing_duplicates(vertices: list[tuple[int, int]]) -> None:
    arr = np.asarray(vertices, dtype=np.float64)
    keep = np.ones(len(arr), dtype=bool)
    keep[1:] = np.any(arr[1:] != arr[:-1], axis=1)
    expected = arr[keep]
    if len(expected) > 1 and np.all(expected[0] == expected[-1]):
        expected = expected[:-1]
    np.testing.assert_array_equal(_without_repeats(arr), expected)


def _mirrored_from_scratch(d: ShapeDescriptor, s: ShapeContextSettings) -> np.ndarray:
    flipped = d.points * [-1.0, 1.0]
    flipped = np.concatenate([flipped[:1], flipped[:0:-1]])
    args = (
        flipped,
        tangent_angles(flipped),
        s.rotation_invariant,
        s.n_radial,
        s.n_angular,
        s.r_inner,
        s.r_outer,
    )
    return numpy_histograms(*args)


@pytest.mark.parametrize(
    "s",
    [
        ShapeContextSettings(),
        ShapeContextSettings(rotation_invariant=False),
        ShapeContextSettings(n_points=40, n_radial=3, n_angular=8),
        ShapeContextSettings(n_points=37, n_angular=7),  # odd: described again, no permutation
    ],
    ids=["default", "fixed-frame", "eight-bins", "odd-bins"],
)
def test_the_reflection_derived_from_the_histograms_is_the_reflection_described(
    s: ShapeContextSettings,
) -> None:
    for outline in _edge_heavy_outlines():
        d = describe(outline, s)
        m = mirrored(d, s)
        np.testing.assert_array_equal(m.histograms, _mirrored_from_scratch(d, s))
        # and back: the reflection of the reflection is the descriptor itself
        np.testing.assert_array_equal(mirrored(m, s).histograms, d.histograms)


@settings(max_examples=60, deadline=None)
@given(contour=random_contours, theta=st.floats(-math.pi, math.pi), rotation_invariant=st.booleans())
def test_the_reflection_derived_is_the_reflection_described(
    contour: np.ndarray, theta: float, rotation_invariant: bool
) -> None:
    s = ShapeContextSettings(rotation_invariant=rotation_invariant)
    d = describe(rotate(contour, theta), s)
    m = mirrored(d, s)
    np.testing.assert_array_equal(m.histograms, _mirrored_from_scratch(d, s))
    np.testing.assert_array_equal(m.tangents, tangent_angles(m.points))
