"""The compiled pieces of segmentation against the numpy and OpenCV calls they replace.

Each replaced a call that was a large share of ``segment``'s time (bench/bench_vision.py); each must
give what that call gave, to the bit where the replacement claims it (the percentile, Otsu's level,
the thinned pixel list, the masked median) and to rounding where the arithmetic is reordered (the
background fit).
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from app.core.vision.segment import (
    LUMINANCE_WEIGHT,
    _component_stats,
    _distance_kernel,
    _fill_holes,
    _fit_kernel,
    _gathered,
    _median_where,
    _meeting,
    _otsu_level,
    _percentile_near_top,
    _thinned_nonzero,
    compile_kernels,
)


def _values(seed: int, n: int, zeros: float, ties: bool) -> NDArray[np.float32]:
    """Non-negative float32 values like a colour distance: a skewed bulk, some exact zeros (pixels a
    known polarity clears), and optionally heavy ties."""
    rng = np.random.default_rng(seed)
    values = (rng.random(n) ** rng.uniform(0.2, 5.0) * rng.uniform(1.0, 80.0)).astype(np.float32)
    values[rng.random(n) < zeros] = 0.0
    if ties:
        values = np.round(values)
    return values


@settings(max_examples=300, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 40_000),
    zeros=st.sampled_from([0.0, 0.5, 0.99, 1.0]),
    ties=st.booleans(),
    q=st.sampled_from([99.9, 99.5, 99.0, 90.0, 50.0, 0.0, 100.0]),
)
def test_percentile_near_top_is_numpys_to_the_bit(
    seed: int, n: int, zeros: float, ties: bool, q: float
) -> None:
    values = _values(seed, n, zeros, ties)
    expected = float(np.percentile(values, q))
    assert np.float64(_percentile_near_top(values, q)).tobytes() == np.float64(expected).tobytes()


@settings(max_examples=300, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 40_000),
    zeros=st.sampled_from([0.0, 0.5, 0.99]),
    ties=st.booleans(),
    bimodal=st.booleans(),
)
def test_otsu_level_is_opencvs(seed: int, n: int, zeros: float, ties: bool, bimodal: bool) -> None:
    """The level cv2.threshold(THRESH_OTSU) picks on the values scaled to 8 bits, clipped at 255 (the
    top 0.1 % exceed the scale)."""
    values = _values(seed, n, zeros, ties)
    if bimodal:
        extra = np.random.default_rng(seed + 1).normal(30.0, 3.0, n).astype(np.float32)
        values = np.concatenate([values, np.abs(extra)])
    top = float(np.percentile(values, 99.9)) or 1.0
    scaled = np.clip(values * (255.0 / top), 0, 255).astype(np.uint8)
    expected, _ = cv2.threshold(scaled, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    assert _otsu_level(values, np.float32(255.0 / top)) == int(expected)


@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), density=st.floats(0.05, 0.9), seeds=st.floats(0.0, 0.05))
def test_meeting_is_the_bincount_of_the_labels_under_the_seeds(
    seed: int, density: float, seeds: float
) -> None:
    rng = np.random.default_rng(seed)
    h, w = rng.integers(1, 80, size=2)
    count, labels = cv2.connectedComponents((rng.random((h, w)) < density).astype(np.uint8), connectivity=8)
    under = rng.random((h, w)) < seeds
    attached = np.bincount(labels[under], minlength=count) > 0
    attached[0] = False
    np.testing.assert_array_equal(_meeting(labels, count, under), attached[labels])


@settings(max_examples=300, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 4_000),
    zeros=st.sampled_from([0.0, 0.5, 0.99, 1.0]),
    ties=st.booleans(),
    density=st.sampled_from([0.001, 0.3, 1.0]),
)
def test_median_where_is_numpys_to_the_bit(
    seed: int, n: int, zeros: float, ties: bool, density: float
) -> None:
    """np.median(values[where]) of float32 values (odd and even counts, ties, zeros)."""
    values = _values(seed, n, zeros, ties).reshape(1, -1)
    where = np.random.default_rng(seed + 2).random(values.shape) < density
    where[0, 0] = True
    expected = float(np.median(values[where]))
    assert np.float64(_median_where(values, where)).tobytes() == np.float64(expected).tobytes()


@settings(max_examples=200, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    h=st.integers(1, 90),
    w=st.integers(1, 120),
    density=st.floats(0.0, 1.0),
    target=st.sampled_from([1, 7, 1200]),
)
def test_thinned_nonzero_is_numpys_nonzero_strided(
    seed: int, h: int, w: int, density: float, target: int
) -> None:
    where = np.random.default_rng(seed).random((h, w)) < density
    count = int(where.sum())
    step = max(1, count // target)
    rows, cols = np.nonzero(where)
    got_rows, got_cols = _thinned_nonzero(where, count, target)
    np.testing.assert_array_equal(got_rows, rows[::step])
    np.testing.assert_array_equal(got_cols, cols[::step])


def _weighted(delta: NDArray[np.float32]) -> NDArray[np.float32]:
    """The colour distance of (..., 3) Lab differences, as numpy computed it before the fit kernel."""
    dl, da, db = delta[..., 0], delta[..., 1], delta[..., 2]
    out: NDArray[np.float32] = np.sqrt(LUMINANCE_WEIGHT * dl * dl + da * da + db * db).astype(np.float32)
    return out


def _fit_reference(
    lab: NDArray[np.float32], vv: NDArray[np.intp], uu: NDArray[np.intp]
) -> tuple[NDArray[np.float64], float]:
    """The background fit as the numpy calls it replaced (the normal equations through BLAS)."""
    h, w = lab.shape[:2]
    un = uu / max(w - 1, 1) * 2 - 1
    vn = vv / max(h - 1, 1) * 2 - 1
    A = np.stack([np.ones_like(un), un, vn, un * un, un * vn, vn * vn], axis=-1)
    samples = lab[vv, uu].astype(np.float64)
    spread = _weighted((samples - np.median(samples, axis=0)).astype(np.float32))
    keep = spread <= np.median(spread)
    coef = np.zeros((6, 3))
    sigma = 1.0
    for _ in range(3):
        Ak = A[keep]
        coef = np.linalg.solve(Ak.T @ Ak + 1e-9 * np.eye(6), Ak.T @ samples[keep])
        residual = _weighted((samples - A @ coef).astype(np.float32))
        sigma = max(1.4826 * float(np.median(residual[keep])), 0.5)
        keep = residual <= 3.0 * sigma + 1.0
        if keep.sum() < 12:
            keep[:] = True
    return coef, sigma


@settings(max_examples=80, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(20, 3000),
    noise=st.floats(0.2, 5.0),
    outliers=st.floats(0.0, 0.45),
)
def test_background_fit_matches_the_numpy_fit(seed: int, n: int, noise: float, outliers: float) -> None:
    """A quadratic colour surface with noise, and a share of outlying pixels (an object, tape) that the
    fit must drop: the same coefficients and noise scale as the numpy version, to rounding."""
    rng = np.random.default_rng(seed)
    h, w = 120, 160
    yy, xx = np.mgrid[0:h, 0:w]
    u, v = xx / (w - 1) * 2 - 1, yy / (h - 1) * 2 - 1
    true = rng.normal(0, 10, (6, 3)) + np.array([60.0, 0.0, 0.0])
    design = np.stack([np.ones_like(u), u, v, u * u, u * v, v * v], axis=-1)
    lab = (design @ true + rng.normal(0, noise, (h, w, 3))).astype(np.float32)
    vv, uu = rng.integers(0, h, n), rng.integers(0, w, n)
    bad = rng.random(n) < outliers
    lab[vv[bad], uu[bad]] += rng.normal(0, 40, (int(bad.sum()), 3)).astype(np.float32)
    expected_coef, expected_sigma = _fit_reference(lab, vv, uu)
    coef, sigma = _fit_kernel(lab, vv.astype(np.intp), uu.astype(np.intp), h, w)
    np.testing.assert_allclose(coef, expected_coef, rtol=1e-7, atol=1e-7)
    assert abs(sigma - expected_sigma) <= 1e-5 * expected_sigma
    if n >= 300 and outliers <= 0.3:  # and with enough clean samples, it found the surface
        np.testing.assert_allclose(coef[0], true[0], atol=1.0 + noise)


@settings(max_examples=150, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1), h=st.integers(1, 60), w=st.integers(1, 80), density=st.floats(0.0, 1.0)
)
def test_fill_holes_fills_what_the_outside_cannot_reach(seed: int, h: int, w: int, density: float) -> None:
    """Holes are the background components (4-connected) that do not reach the frame."""
    mask = np.random.default_rng(seed).random((h, w)) < density
    _, labels = cv2.connectedComponents((~mask).astype(np.uint8), connectivity=4)
    border = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    outside = np.isin(labels, border[border > 0]) & ~mask
    np.testing.assert_array_equal(_fill_holes(mask), ~outside)
    # a view into a larger array (an ROI) gives the same as a copy of it
    big = np.zeros((h + 4, w + 4), dtype=bool)
    big[2:-2, 2:-2] = mask
    np.testing.assert_array_equal(_fill_holes(big[2:-2, 2:-2]), ~outside)


def test_compile_kernels_compiles_what_a_board_photo_needs() -> None:
    """After compile_kernels every segmentation kernel has a compiled signature (numba's dispatchers
    list them), so the first image that reaches the support-surface search does not compile."""
    compile_kernels()
    kernels: dict[str, Any] = {
        "_fit_kernel": _fit_kernel,
        "_thinned_nonzero": _thinned_nonzero,
        "_otsu_level": _otsu_level,
        "_gathered": _gathered,
        "_meeting": _meeting,
        "_component_stats": _component_stats,
        "_distance_kernel": _distance_kernel,
    }
    for name, kernel in kernels.items():
        assert kernel.signatures, f"{name} is not compiled"
