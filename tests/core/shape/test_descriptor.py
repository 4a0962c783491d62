from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.core.shape import ShapeContextSettings, describe
from app.core.shape.descriptor import mean_pair_distance, sample_contour
from app.errors import InvalidInputError
from tests import shapes
from tests.core.shape.contours import random_contours, rotate, star_shaped


def test_samples_are_evenly_spaced_along_the_outline() -> None:
    side, n = 40.0, 64
    samples = sample_contour(shapes.square(side), n)
    steps = np.sqrt((np.diff(np.vstack([samples, samples[:1]]), axis=0) ** 2).sum(axis=1))
    # on a square every step along the boundary is a straight chord, except where one turns a corner
    straight = np.isclose(steps, 4 * side / n)
    assert straight.sum() >= n - 4
    np.testing.assert_allclose(samples[0], shapes.square(side)[0])


def test_samples_turn_counter_clockwise_whatever_the_input_orientation() -> None:
    clockwise = shapes.l_shape()[::-1]
    samples = sample_contour(clockwise, 50)
    x, y = samples[:, 0], samples[:, 1]
    assert np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y) > 0
    np.testing.assert_allclose(samples[0], clockwise[0])  # same start point


def test_descriptor_frame_is_centred_and_unit_mean_distance() -> None:
    d = describe(shapes.ellipse(80.0, 20.0) + [300.0, -40.0])
    np.testing.assert_allclose(d.points.mean(axis=0), 0.0, atol=1e-12)
    assert mean_pair_distance(d.points) == pytest.approx(1.0)
    assert d.points.shape == (100, 2) and d.histograms.shape == (100, 60)
    np.testing.assert_allclose(d.histograms.sum(axis=1), 1.0)
    np.testing.assert_allclose(d.sqrt_histograms**2, d.histograms, atol=1e-15)


def test_radial_bins_follow_the_log_spaced_edges() -> None:
    # two points of a tiny triangle far from a third: the histogram of the far point puts both
    # near ones in the outermost radial bin iff they lie beyond the fourth edge
    s = ShapeContextSettings(n_points=8, n_radial=5, n_angular=4)
    d = describe(shapes.regular_polygon(8, 10.0), s)
    edges = s.r_inner * (s.r_outer / s.r_inner) ** (np.arange(s.n_radial) / (s.n_radial - 1))
    r = np.sqrt(((d.points[1:] - d.points[0]) ** 2).sum(axis=1))
    expected = np.bincount(np.searchsorted(edges, r[r < s.r_outer], side="right"), minlength=s.n_radial)
    counted = d.histograms[0].reshape(s.n_radial, s.n_angular).sum(axis=1) * np.count_nonzero(r < s.r_outer)
    np.testing.assert_allclose(counted, expected)


@settings(max_examples=40, deadline=None)
@given(contour=random_contours, theta=st.floats(-math.pi, math.pi))
def test_tangent_relative_histograms_do_not_see_rotation(contour: np.ndarray, theta: float) -> None:
    s = ShapeContextSettings(rotation_invariant=True)
    a, b = describe(contour, s), describe(rotate(contour, theta), s)
    # same samples (the start is the first vertex), rotated; the histograms agree exactly, since
    # angles are snapped before binning
    np.testing.assert_allclose(b.points, rotate(a.points, theta), atol=1e-9)
    np.testing.assert_array_equal(a.histograms, b.histograms)


def test_bin_edge_pairs_bin_alike_after_translation_and_scaling() -> None:
    # the sides of this square run at 45 degrees: a bin edge of the fixed frame, where every pair of
    # points along a side would otherwise be binned by its rounding noise
    s = ShapeContextSettings(rotation_invariant=False)
    diamond = shapes.regular_polygon(4, 20.0)
    a = describe(diamond, s)
    for scale, shift in ((1e-2, 1e3), (7.0, -3.0), (1e3, 0.5)):
        np.testing.assert_array_equal(describe(diamond * scale + shift, s).histograms, a.histograms)


def test_reflection_permutes_the_angular_bins() -> None:
    # bins centred on the tangent: a reflection maps relative angle t to pi - t, bin k to
    # n_angular / 2 - k, so the reflected shape's histograms are a permutation of the original's
    # (but for pairs exactly on a bin edge, which the half-open bins send the same way: a generic
    # shape has none)
    s = ShapeContextSettings()
    generic = star_shaped([0.9, 0.5, 1.0, 0.4, 0.8, 0.6, 0.7])
    a = describe(generic, s)
    b = describe(generic * np.array([-1.0, 1.0]), s)
    perm = (s.n_angular // 2 - np.arange(s.n_angular)) % s.n_angular
    hist_a = a.histograms.reshape(-1, s.n_radial, s.n_angular)[:, :, perm].reshape(a.histograms.shape)
    # b's samples run the other way round from the same start: b[k] mirrors a[-k]
    np.testing.assert_allclose(b.histograms[(-np.arange(s.n_points)) % s.n_points], hist_a, atol=1e-12)


@pytest.mark.parametrize(
    ("contour", "message"),
    [
        ([[0, 0], [1, 1]], "at least 3 distinct"),
        ([[0, 0], [1, 1], [0, 0], [1, 1]], "at least 3 distinct"),
        ([[0, 0], [1, 0], [2, 0]], "zero area"),
        ([[0, 0], [1, float("nan")], [2, 1]], "non-finite"),
        ([0, 1, 2, 3], r"shape \(N, 2\)"),
        ([["a", "b"], ["c", "d"], ["e", "f"]], "numbers"),
    ],
)
def test_bad_contours_are_refused_with_the_parameter_named(contour: object, message: str) -> None:
    with pytest.raises(InvalidInputError, match=message) as info:
        describe(contour)  # type: ignore[arg-type]
    assert "contour" in str(info.value)
