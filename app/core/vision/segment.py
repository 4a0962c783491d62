"""Segmentation of one object from a plain background, without parameters to tune.

1. Background model: a quadratic colour surface (CIELAB, per channel) fitted robustly to a band along
   the border of the image or region of interest. A plane or quadric absorbs uneven, gradient light;
   the reweighting drops tape, board edges and the like from the fit.
2. Foreground: the colour distance from that surface, with luminance down-weighted (shadows change
   mostly L), thresholded at max(Otsu, 4 x the border's noise). Polarity, when known, keeps only
   darker or lighter pixels.
3. Morphology (open, close), connected components, holes filled. Outcomes that are not one clean
   object raise a distinct SegmentationError subclass.
4. The object's edge is re-located at half its contrast (the mean of its own colour distance and the
   background's): a blurred edge then lands where the true edge is, not at the low Otsu level.
5. Optionally, GrabCut refines the mask from that initialisation.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum
from functools import lru_cache, partial
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import NDArray

from app.errors import (
    ImageError,
    InvalidInputError,
    NoObjectError,
    ObjectCutError,
    ObjectTooSmallError,
    SegmentationError,
    SeveralObjectsError,
)

__all__ = ["Polarity", "Segmentation", "mask_edge_field", "segment", "select_object"]

BoolArray = NDArray[np.bool_]
FloatImage = NDArray[np.float32]

# the colour distance weighs luminance down (shadows change mostly L); a lower weight for darkening
# only, against cast shadows, was measured: it lost dark objects on the real photos and gained nothing
# on the synthetic shadow cases (docs/method.md)
LUMINANCE_WEIGHT = 0.5
MIN_OBJECT_PX = 400
MIN_OBJECT_SIDE_PX = 12
MIN_IMAGE_SIDE_PX = MIN_OBJECT_SIDE_PX + 2  # the object and a pixel of background either side
COMPARABLE_RATIO = 0.25
SURFACE_FRACTION = 0.3
LARGE_FRACTION = 0.15
DETECTION_BLUR_PX = 1.0
WORKING_SIDE_PX = 400
EDGE_BLUR_PX = 0.6
CLEAN_KERNEL_PX = 3  # the opening and closing of the detected foreground (working px)


class Polarity(Enum):
    AUTO = "auto"
    DARK = "dark"  # the object is darker than the background
    LIGHT = "light"


@dataclass(frozen=True)
class Segmentation:
    """The object's mask in full-image pixels (H, W), holes filled, with where it came from.

    ``edge_field`` and ``edge_level``: a float field whose ``edge_level`` crossing is the object's
    outline at sub-pixel precision (the colour distance at half contrast, or a smoothed mask).
    """

    mask: BoolArray = field(repr=False)
    bbox_px: tuple[int, int, int, int]
    area_px: int
    method: str
    edge_field: FloatImage = field(repr=False)
    edge_level: float
    timings_ms: dict[str, float]


def _blurred_lab(rgb: NDArray[np.uint8], sigma_px: float) -> FloatImage:
    """CIELAB (float32) of ``rgb``, Gaussian-blurred by ``sigma_px``, in one buffer: the conversion and
    the blur run in place. Each fresh image-sized temporary can be handed back to the system when
    freed and faulted in again on the next call, depending on the heap's state (``rgb.astype`` then a
    division, then a converted copy, then a blurred one: up to 1.9 against 0.77 ms on a 320 x 240
    image). The values are those of the out-of-place calls, to the bit."""
    import cv2

    lab: FloatImage = np.divide(rgb, np.float32(255.0), dtype=np.float32)
    cv2.cvtColor(lab, cv2.COLOR_RGB2Lab, dst=lab)
    cv2.GaussianBlur(lab, (0, 0), sigma_px, dst=lab)
    return lab


@dataclass(frozen=True)
class _Surface:
    """A robust quadratic colour model: coefficients over normalised (u, v) in [-1, 1], and noise."""

    coef: NDArray[np.float64]
    sigma: float

    def distance(
        self,
        lab: FloatImage,
        polarity: Polarity,
        h: int,
        w: int,
        origin: tuple[int, int] = (0, 0),
    ) -> FloatImage:
        """Colour distance (luminance weighed by ``LUMINANCE_WEIGHT``) of ``lab`` (H', W', 3) from the
        modelled colour, where ``lab`` holds the pixels of an h x w image from row, column ``origin``
        on. With a known polarity, pixels changed the other way (lighter than the background when the
        object is dark) count as background whatever their hue."""
        sign = 1 if polarity is Polarity.DARK else -1 if polarity is Polarity.LIGHT else 0
        out: FloatImage = _distance_kernel(
            np.ascontiguousarray(lab, dtype=np.float32), self.coef, h, w, origin[0], origin[1], sign
        )
        return out


@njit(cache=True, nogil=True)
def _distance_kernel(
    lab: FloatImage, coef: NDArray[np.float64], h: int, w: int, r0: int, c0: int, sign: int
) -> FloatImage:  # pragma: no cover - compiled
    # one fused pass: evaluating the quadric, subtracting and taking the norm as separate numpy steps
    # made four full-size temporaries and cost about a third of the detection
    rows, cols = lab.shape[0], lab.shape[1]
    out = np.empty((rows, cols), dtype=np.float32)
    sv = 2.0 / max(h - 1, 1)
    su = 2.0 / max(w - 1, 1)
    lw = LUMINANCE_WEIGHT
    # what depends on the column alone, once per column, in the same operations as per pixel so that
    # every value is the same to the bit
    us = np.empty(cols)
    uu = np.empty((cols, 3))
    for j in range(cols):
        u = (c0 + j) * su - 1.0
        us[j] = u
        for c in range(3):
            uu[j, c] = coef[3, c] * u * u
    for i in range(rows):
        v = (r0 + i) * sv - 1.0
        base_l = coef[0, 0] + coef[2, 0] * v + coef[5, 0] * v * v
        base_a = coef[0, 1] + coef[2, 1] * v + coef[5, 1] * v * v
        base_b = coef[0, 2] + coef[2, 2] * v + coef[5, 2] * v * v
        lin_l = coef[1, 0] + coef[4, 0] * v
        lin_a = coef[1, 1] + coef[4, 1] * v
        lin_b = coef[1, 2] + coef[4, 2] * v
        for j in range(cols):
            u = us[j]
            dl = lab[i, j, 0] - (base_l + lin_l * u + uu[j, 0])
            if (sign > 0 and dl >= 0.0) or (sign < 0 and dl <= 0.0):
                out[i, j] = 0.0
                continue
            da = lab[i, j, 1] - (base_a + lin_a * u + uu[j, 1])
            db = lab[i, j, 2] - (base_b + lin_b * u + uu[j, 2])
            out[i, j] = np.sqrt(lw * dl * dl + da * da + db * db)
    return out


FIT_SAMPLES = 1200  # about this many pixels, evenly spaced in scan order, enter a background fit


def _fit_surface(lab: FloatImage, vv: NDArray[np.intp], uu: NDArray[np.intp]) -> _Surface:
    """Fit the colour at pixels (vv, uu), iteratively dropping outliers (tape, edges, objects)."""
    h, w = lab.shape[:2]
    step = max(1, len(uu) // FIT_SAMPLES)
    coef, sigma = _fit_kernel(
        np.ascontiguousarray(lab, dtype=np.float32),
        np.ascontiguousarray(vv[::step], dtype=np.intp),
        np.ascontiguousarray(uu[::step], dtype=np.intp),
        h,
        w,
    )
    return _Surface(coef, sigma)


def _fit_surface_where(lab: FloatImage, where: BoolArray) -> _Surface:
    """``_fit_surface`` at the pixels of a mask: the same samples as ``np.nonzero(where)``, thinned
    alike, without listing every pixel first (np.nonzero took longer than the fit)."""
    vv, uu = _thinned_nonzero(np.ascontiguousarray(where), int(np.count_nonzero(where)), FIT_SAMPLES)
    h, w = lab.shape[:2]
    coef, sigma = _fit_kernel(np.ascontiguousarray(lab, dtype=np.float32), vv, uu, h, w)
    return _Surface(coef, sigma)


@njit(cache=True, nogil=True)
def _thinned_nonzero(
    where: BoolArray, count: int, target: int
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:  # pragma: no cover - compiled
    step = max(1, count // target)
    n = (count + step - 1) // step
    vv = np.empty(n, dtype=np.intp)
    uu = np.empty(n, dtype=np.intp)
    seen = 0
    taken = 0
    for i in range(where.shape[0]):
        for j in range(where.shape[1]):
            if where[i, j]:
                if seen % step == 0:
                    vv[taken] = i
                    uu[taken] = j
                    taken += 1
                seen += 1
    return vv, uu


@njit(cache=True, nogil=True)
def _middle_pair(values: NDArray[np.float32]) -> tuple[np.float32, np.float32]:  # pragma: no cover
    """The two middle order statistics of ``values`` (the same one twice for an odd count), by
    selection: a full sort was most of a background fit's time."""
    n = len(values)
    ordered = np.partition(values, n // 2)
    high = ordered[n // 2]
    if n % 2:
        return high, high
    return ordered[: n // 2].max(), high


@njit(cache=True, nogil=True)
def _median32(values: NDArray[np.float32]) -> float:  # pragma: no cover - compiled
    """``np.median`` of float32 values: the middle pair's mean in float32."""
    lo, hi = _middle_pair(values)
    return float((lo + hi) / np.float32(2.0)) if lo != hi else float(lo)


@njit(cache=True, nogil=True)
def _meeting(labels: NDArray[np.int32], count: int, seeds: BoolArray) -> BoolArray:  # pragma: no cover
    """The pixels of the components (label > 0) that have a pixel in ``seeds``: two passes over the
    labels instead of a bincount of ``labels[seeds]`` and a gather by label (0.5 ms on a 600 x 400
    crop)."""
    hit = np.zeros(count, dtype=np.bool_)
    for i in range(labels.shape[0]):
        for j in range(labels.shape[1]):
            if seeds[i, j]:
                hit[labels[i, j]] = True
    hit[0] = False
    out = np.empty(labels.shape, dtype=np.bool_)
    for i in range(labels.shape[0]):
        for j in range(labels.shape[1]):
            out[i, j] = hit[labels[i, j]]
    return out


def _median_where(values: FloatImage, where: BoolArray) -> float:
    """``float(np.median(values[where]))`` for float32 ``values``: the pixels gathered by a compiled
    loop (a boolean-indexed copy and np.median took 1.3 ms on a 600 x 400 crop), their middle pair
    selected by numpy's own partition (numba's took 1.4 ms for 96,000 values, numpy's 0.08)."""
    picked = _gathered(np.ascontiguousarray(values, dtype=np.float32), np.ascontiguousarray(where))
    n = picked.size
    if n == 0:
        return math.nan
    part = np.partition(picked, n // 2)
    high = part[n // 2]
    low = part[: n // 2].max() if n % 2 == 0 else high
    # np.median's mean of the pair, in float32
    return float((low + high) / np.float32(2.0)) if low != high else float(low)


@njit(cache=True, nogil=True)
def _gathered(values: FloatImage, where: BoolArray) -> FloatImage:  # pragma: no cover - compiled
    picked = np.empty(values.size, dtype=np.float32)
    count = 0
    for i in range(values.shape[0]):
        for j in range(values.shape[1]):
            if where[i, j]:
                picked[count] = values[i, j]
                count += 1
    return picked[:count]


@njit(cache=True, nogil=True)
def _weighted_rows(delta: NDArray[np.float64]) -> NDArray[np.float32]:  # pragma: no cover - compiled
    # the colour distance of (n, 3) Lab differences, in float32 as the image's distance kernel has it
    out = np.empty(delta.shape[0], dtype=np.float32)
    lw = np.float32(LUMINANCE_WEIGHT)
    for k in range(delta.shape[0]):
        dl, da, db = np.float32(delta[k, 0]), np.float32(delta[k, 1]), np.float32(delta[k, 2])
        out[k] = np.sqrt(lw * dl * dl + da * da + db * db)
    return out


@njit(cache=True, nogil=True)
def _solve_spd(M: NDArray[np.float64], B: NDArray[np.float64]) -> NDArray[np.float64]:  # pragma: no cover
    """M X = B for a small symmetric positive definite M (Cholesky): the normal equations' solve,
    without LAPACK, whose binding took most of the kernel's 15 s compilation."""
    n = M.shape[0]
    L = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1):
            acc = M[i, j]
            for k in range(j):
                acc -= L[i, k] * L[j, k]
            L[i, j] = np.sqrt(acc) if i == j else acc / L[j, j]
    X = np.empty_like(B)
    y = np.empty(n)
    for c in range(B.shape[1]):
        for i in range(n):
            acc = B[i, c]
            for k in range(i):
                acc -= L[i, k] * y[k]
            y[i] = acc / L[i, i]
        for i in range(n - 1, -1, -1):
            acc = y[i]
            for k in range(i + 1, n):
                acc -= L[k, i] * X[k, c]
            X[i, c] = acc / L[i, i]
    return X


@njit(cache=True, nogil=True)
def _fit_kernel(
    lab: FloatImage, vv: NDArray[np.intp], uu: NDArray[np.intp], h: int, w: int
) -> tuple[NDArray[np.float64], float]:  # pragma: no cover - compiled
    # compiled: as numpy calls on ~1,200 samples this was about 0.6-0.9 ms a fit, nearly all of it call
    # overhead, and segment fits twice when the object lies on a board. Plain loops (no LAPACK, no
    # array expressions) keep numba's first compilation at a few seconds.
    n = len(uu)
    A = np.empty((n, 6))
    samples = np.empty((n, 3))
    column = np.empty(n, dtype=np.float32)
    centre = np.empty(3)
    for k in range(n):
        un = uu[k] / max(w - 1, 1) * 2 - 1
        vn = vv[k] / max(h - 1, 1) * 2 - 1
        A[k, 0], A[k, 1], A[k, 2], A[k, 3], A[k, 4], A[k, 5] = 1.0, un, vn, un * un, un * vn, vn * vn
        for c in range(3):
            samples[k, c] = lab[vv[k], uu[k], c]
    # start from the half of the samples nearest the median colour: the fit then locks onto the dominant
    # surface even when an object or a second surface covers much of the band
    for c in range(3):
        for k in range(n):
            column[k] = lab[vv[k], uu[k], c]
        lo, hi = _middle_pair(column)  # float32 values: np.median's float64 mean of them is exact
        centre[c] = (np.float64(lo) + np.float64(hi)) / 2.0
    delta = np.empty((n, 3))
    for k in range(n):
        for c in range(3):
            delta[k, c] = samples[k, c] - centre[c]
    spread = _weighted_rows(delta)
    keep = spread <= _median32(spread)
    coef = np.zeros((6, 3))
    sigma = 1.0
    kept = np.empty(n, dtype=np.float32)
    for _ in range(3):
        # normal equations: 6 x 6, far cheaper than a general least-squares solve on thousands of rows
        normal = np.zeros((6, 6))
        for a in range(6):
            normal[a, a] = 1e-9
        rhs = np.zeros((6, 3))
        for k in range(n):
            if not keep[k]:
                continue
            # the lower triangle, all the Cholesky solve reads
            for a in range(6):
                for b in range(a + 1):
                    normal[a, b] += A[k, a] * A[k, b]
                for c in range(3):
                    rhs[a, c] += A[k, a] * samples[k, c]
        coef = _solve_spd(normal, rhs)
        for k in range(n):
            for c in range(3):
                fitted = 0.0
                for a in range(6):
                    fitted += A[k, a] * coef[a, c]
                delta[k, c] = samples[k, c] - fitted
        residual = _weighted_rows(delta)
        m = 0
        for k in range(n):
            if keep[k]:
                kept[m] = residual[k]
                m += 1
        # a robust scale of the residual norm: for Gaussian noise it is about 2.3 per-channel sigmas
        # (the median of a 3-channel norm is 1.54 sigma); the true per-channel value was tried and
        # measured no better (docs/method.md), so the thresholds below keep this scale
        sigma = max(1.4826 * _median32(kept[:m]), 0.5)
        count = 0
        for k in range(n):
            keep[k] = residual[k] <= 3.0 * sigma + 1.0
            count += keep[k]
        if count < 12:
            keep[:] = True
    return coef, sigma


@lru_cache(maxsize=16)
def _border_pixels(h: int, w: int) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """(rows, cols) of the band along the border (3 % of the smaller side), cached per image size."""
    band = max(2, round(0.03 * min(h, w)))
    rows = np.r_[0:band, h - band : h]
    cols = np.r_[0:band, w - band : w]
    inner_rows = np.arange(band, h - band)
    vv = np.concatenate([np.repeat(rows, w), np.repeat(inner_rows, len(cols))])
    uu = np.concatenate([np.tile(np.arange(w), len(rows)), np.tile(cols, len(inner_rows))])
    vv.setflags(write=False)
    uu.setflags(write=False)
    return vv, uu


def _percentile_near_top(sample: FloatImage, q: float) -> float:
    """``np.percentile(sample, q)`` (its default, linear method), to the bit, for q near 100: it reads
    only the values near the top instead of partitioning them all (0.02 against 0.3 ms on 76,800).

    The percentile interpolates between the order statistics ``lo = floor(v)`` and ``lo + 1``, with
    ``v = (n - 1) q / 100``. Those two are found among the values at or above a level that a strided
    subsample puts just below them, and ``_numpy_lerp`` interpolates them as numpy does."""
    flat = np.ravel(sample)
    n = flat.size
    virtual = (n - 1) * (q / 100)
    lo = int(np.floor(virtual))
    hi = min(lo + 1, n - 1)
    above = n - lo  # how many values rank at or above the lower order statistic
    stride = 16
    sub = flat[::stride]
    rank = min(sub.size, above // stride + 8)
    if rank < sub.size:
        level = np.partition(sub, sub.size - rank)[sub.size - rank]
        top = flat[flat >= level]
        if top.size >= above:
            top.sort()
            return _numpy_lerp(top[top.size - above], top[top.size - above + (hi - lo)], virtual - lo)
    ordered = np.partition(flat, [lo, hi])
    return _numpy_lerp(ordered[lo], ordered[hi], virtual - lo)


def _numpy_lerp(a: np.floating[Any], b: np.floating[Any], t: float) -> float:
    """numpy's quantile interpolation between two values of an array (``_lerp`` in numpy/lib/
    _function_base_impl.py), in their dtype: the weight is a Python float, which numpy casts to the
    values' type, and from t = 0.5 on it counts back from ``b``. ``np.quantile`` on the pair took
    0.18 ms of Python for these few operations."""
    kind = type(a)
    diff = b - a
    if t >= 0.5:
        return float(b - diff * kind(1.0 - t))
    return float(a + diff * kind(t))


def _otsu(values: FloatImage) -> float:
    """Otsu's threshold of ``values`` (>= 0), over 256 levels up to their 99.9th percentile: the level
    ``cv2.threshold(..., THRESH_OTSU)`` picks on them scaled to 8 bits, without the 8-bit image."""
    sample = values.ravel()[:: max(1, values.size // 50_000)]
    top = _percentile_near_top(sample, 99.9)
    if top <= 0:
        return 0.0
    level = _otsu_level(np.ascontiguousarray(values, dtype=np.float32).ravel(), np.float32(255.0 / top))
    return float(level) / 255.0 * top


@njit(cache=True, nogil=True, inline="always")
def _otsu_bin(value: np.float32, scale: np.float32) -> int:  # pragma: no cover - compiled
    return int(min(max(value * scale, np.float32(0.0)), np.float32(255.0)))


@njit(cache=True, nogil=True)
def _otsu_level(values: NDArray[np.float32], scale: np.float32) -> int:  # pragma: no cover - compiled
    # the histogram of clip(values * scale, 0, 255) truncated to integers, and OpenCV's Otsu search over
    # it (imgproc/src/thresh.cpp, getThreshVal_Otsu), in its order of operations so that the level is
    # the same: the scaled image and cv2's pass over it were two thirds of a threshold's time.
    # Four interleaved histograms: most values fall in a few background bins, and one histogram's
    # increments of the same bin wait on each other (0.17 against 0.10 ms on 76,800 values).
    parts = np.zeros((4, 256), dtype=np.int64)
    n = values.size
    whole = n - n % 4
    for k in range(0, whole, 4):
        for p in range(4):
            parts[p, _otsu_bin(values[k + p], scale)] += 1
    for k in range(whole, n):
        parts[0, _otsu_bin(values[k], scale)] += 1
    hist = np.zeros(256, dtype=np.int64)
    for p in range(4):
        for i in range(256):
            hist[i] += parts[p, i]
    weight = 1.0 / values.size
    mu = 0.0
    for i in range(256):
        mu += i * float(hist[i])
    mu *= weight
    mu1 = 0.0
    q1 = 0.0
    max_sigma = 0.0
    max_val = 0
    eps = 1.1920928955078125e-07  # FLT_EPSILON
    for i in range(256):
        p_i = hist[i] * weight
        mu1 *= q1
        q1 += p_i
        q2 = 1.0 - q1
        if min(q1, q2) < eps or max(q1, q2) > 1.0 - eps:
            continue
        mu1 = (mu1 + i * p_i) / q1
        mu2 = (mu - q1 * mu1) / q2
        sigma = q1 * q2 * (mu1 - mu2) * (mu1 - mu2)
        if sigma > max_sigma:
            max_sigma = sigma
            max_val = i
    return max_val


def _fill_holes(mask: BoolArray) -> BoolArray:
    import cv2

    # a background frame around the mask joins everything outside the object into one region
    bits = np.asarray(mask, dtype=bool).view(np.uint8)
    outside = cv2.copyMakeBorder(bits, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
    cv2.floodFill(outside, None, (0, 0), 2)
    filled: BoolArray = outside[1:-1, 1:-1] != 2
    return filled


def _bbox(mask: BoolArray) -> tuple[int, int, int, int]:
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    return int(cols[0]), int(rows[0]), int(cols[-1] - cols[0] + 1), int(rows[-1] - rows[0] + 1)


@dataclass(frozen=True)
class _Component:
    label: int
    area: int
    bbox: tuple[int, int, int, int]
    touches_border: bool
    meets_ignore: bool = False  # has a pixel in ``_components``' ``ignore`` mask


@njit(cache=True, nogil=True)
def _component_stats(
    labels: NDArray[np.int32], count: int, ignore: BoolArray
) -> NDArray[np.int64]:  # pragma: no cover - compiled
    # areas and boxes in one pass over the labels: cv2.connectedComponentsWithStats computes them about
    # five times as slowly as its labels alone (0.35 against 0.07 ms on a 320 x 240 working image, one
    # thread), and bincount plus ndimage.find_objects took 0.33 ms; the labels meeting ``ignore`` (an
    # empty array for none) in the same pass, where bincount of labels[ignore] took 0.26 ms
    stats = np.empty((count, 6), dtype=np.int64)  # x0, y0, x1, y1 (inclusive), area, meets ignore
    for k in range(count):
        stats[k, 0] = labels.shape[1]
        stats[k, 1] = labels.shape[0]
        stats[k, 2] = -1
        stats[k, 3] = -1
        stats[k, 4] = 0
        stats[k, 5] = 0
    check = ignore.shape == labels.shape
    for i in range(labels.shape[0]):
        for j in range(labels.shape[1]):
            k = labels[i, j]
            if k == 0:
                continue
            if check and ignore[i, j]:
                stats[k, 5] = 1
            if j < stats[k, 0]:
                stats[k, 0] = j
            if j > stats[k, 2]:
                stats[k, 2] = j
            if i < stats[k, 1]:
                stats[k, 1] = i
            stats[k, 3] = i
            stats[k, 4] += 1
    return stats


def _components(
    candidate: BoolArray, ignore: BoolArray | None = None
) -> tuple[NDArray[np.int32], list[_Component]]:
    """The 8-connected components, largest first: the labels of ``cv2.connectedComponentsWithStats``
    with its areas and boxes, and whether each meets ``ignore``."""
    import cv2

    h, w = candidate.shape
    count, labels = cv2.connectedComponents(np.asarray(candidate, dtype=bool).view(np.uint8), connectivity=8)
    none = np.zeros((0, 0), dtype=bool)
    stats = _component_stats(labels, count, none if ignore is None else np.ascontiguousarray(ignore, bool))
    comps = []
    for k in range(1, count):
        x, y, x1, y1, area, meets = (int(v) for v in stats[k])
        cw, ch = x1 - x + 1, y1 - y + 1
        touches = x == 0 or y == 0 or x1 == w - 1 or y1 == h - 1
        comps.append(_Component(k, area, (x, y, cw, ch), touches, bool(meets)))
    comps.sort(key=lambda c: -c.area)
    return labels, comps


@dataclass(frozen=True)
class _Pick:
    """What a foreground holds: the object (or why there is no clean one), and the largest support
    surface (board, sheet) when there is one."""

    obj: BoolArray | None
    surface: BoolArray | None
    error: SegmentationError | None = None
    surface_filled: BoolArray | None = None  # the surface with its holes (objects, markers) filled


def _pick(
    candidate: BoolArray,
    *,
    min_object_px: int,
    comparable_ratio: float,
    where: str,
    offset: tuple[int, int],
    scale: int,
    ignore: BoolArray | None = None,
) -> _Pick:
    """The one object among the foreground's components, at ``scale`` px per working pixel.

    A component touching the border with more than 30 % of the area (holes filled) is a support surface,
    not an object; components meeting ``ignore`` (a surface's own edge) are surface features.
    """
    h, w = candidate.shape
    labels, comps = _components(candidate, ignore)
    noise = max(4, int(2e-4 * h * w))
    surface: BoolArray | None = None
    surface_filled: BoolArray | None = None
    objects: list[_Component] = []
    for c in comps:
        if c.area < noise or c.meets_ignore:
            continue
        if c.touches_border and c.bbox[2] * c.bbox[3] > SURFACE_FRACTION * h * w:
            region = labels == c.label
            filled = _fill_holes(region)
            if np.count_nonzero(filled) > SURFACE_FRACTION * h * w:
                if surface is None:
                    surface, surface_filled = region, filled
                continue
        objects.append(c)
    if not objects:
        return _Pick(None, surface, surface_filled=surface_filled)

    def full_px(b: tuple[int, int, int, int]) -> tuple[int, int, int, int]:
        return b[0] * scale + offset[0], b[1] * scale + offset[1], b[2] * scale, b[3] * scale

    main = objects[0]
    rivals = [c for c in objects[1:] if c.area >= comparable_ratio * main.area]
    if rivals:
        boxes = [full_px(c.bbox) for c in [main, *rivals]]
        return _Pick(
            None,
            surface,
            surface_filled=surface_filled,
            error=SeveralObjectsError(
                f"{len(boxes)} comparable objects in the {where} (bounding boxes x, y, w, h px: "
                + ", ".join(str(b) for b in boxes)
                + "): give a region of interest around one",
                boxes,
            ),
        )
    if main.touches_border:
        return _Pick(
            None,
            surface,
            surface_filled=surface_filled,
            error=ObjectCutError(
                f"the object touches the {where} border (bounding box {full_px(main.bbox)} px): its "
                "outline is incomplete; move the camera or widen the region of interest"
            ),
        )
    _, _, cw, ch = full_px(main.bbox)
    area = main.area * scale * scale
    if area < min_object_px or min(cw, ch) < MIN_OBJECT_SIDE_PX:
        return _Pick(
            None,
            surface,
            surface_filled=surface_filled,
            error=ObjectTooSmallError(
                f"the object covers {area} px ({cw} x {ch}), fewer than {min_object_px} px or "
                f"{MIN_OBJECT_SIDE_PX} px across: too small for a trustworthy contour; move the camera closer"
            ),
        )
    return _Pick(_fill_holes(labels == main.label), surface, surface_filled=surface_filled)


def select_object(
    candidate: BoolArray,
    *,
    min_object_px: int = MIN_OBJECT_PX,
    comparable_ratio: float = COMPARABLE_RATIO,
    where: str = "image",
    offset: tuple[int, int] = (0, 0),
) -> BoolArray:
    """The one object in a binary foreground (a supplied mask): its component, holes filled.

    Raises NoObjectError, SeveralObjectsError (a second component at least ``comparable_ratio`` of the
    first), ObjectCutError (it touches the ``where`` border) or ObjectTooSmallError.
    """
    pick = _pick(
        candidate,
        min_object_px=min_object_px,
        comparable_ratio=comparable_ratio,
        where=where,
        offset=offset,
        scale=1,
    )
    if pick.obj is None:
        raise NoObjectError(f"no object found in the {where}")
    return pick.obj


def _grabcut(rgb: NDArray[np.uint8], mask: BoolArray, iterations: int = 3) -> BoolArray:
    import cv2

    h, w = mask.shape
    x, y, bw, bh = _bbox(mask)
    margin = max(8, int(0.15 * max(bw, bh)))
    x0, y0 = max(0, x - margin), max(0, y - margin)
    x1, y1 = min(w, x + bw + margin), min(h, y + bh + margin)
    crop = mask[y0:y1, x0:x1].astype(np.uint8)
    k = max(3, int(0.02 * max(bw, bh)) | 1)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
    sure_fg = cv2.erode(crop, kernel)
    maybe = cv2.dilate(crop, kernel)
    gc = np.full(crop.shape, cv2.GC_BGD, dtype=np.uint8)
    gc[maybe > 0] = cv2.GC_PR_BGD
    gc[crop > 0] = cv2.GC_PR_FGD
    gc[sure_fg > 0] = cv2.GC_FGD
    bgd, fgd = np.zeros((1, 65)), np.zeros((1, 65))
    image = np.ascontiguousarray(rgb[y0:y1, x0:x1, ::-1])
    cv2.grabCut(image, gc, None, bgd, fgd, iterations, cv2.GC_INIT_WITH_MASK)
    refined = np.zeros_like(mask)
    refined[y0:y1, x0:x1] = (gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)
    return refined


def mask_edge_field(mask: BoolArray) -> tuple[FloatImage, float]:
    """A smoothed mask and its 0.5 level: the sub-pixel outline of a binary mask."""
    import cv2

    field_: FloatImage = cv2.GaussianBlur(mask.astype(np.float32), (0, 0), 0.8)
    return field_, 0.5


def _check_roi(roi: tuple[int, int, int, int] | None, w: int, h: int) -> tuple[int, int, int, int]:
    if roi is None:
        return 0, 0, w, h
    x, y, rw, rh = (int(v) for v in roi)
    if rw <= 0 or rh <= 0 or x < 0 or y < 0 or x + rw > w or y + rh > h:
        raise InvalidInputError(f"roi (x, y, w, h) = {tuple(roi)} px must lie inside the {w} x {h} image")
    return x, y, rw, rh


def _clean(raw: BoolArray, k: int) -> BoolArray:
    import cv2

    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
    opened = cv2.morphologyEx(raw.astype(np.uint8), cv2.MORPH_OPEN, kernel)
    closed: BoolArray = cv2.morphologyEx(opened, cv2.MORPH_CLOSE, kernel) > 0
    return closed


def _search_surface(
    lab: FloatImage,
    surface: BoolArray,
    board: BoolArray,
    polarity: Polarity,
    pick_in: Callable[..., _Pick],
    fallback: tuple[_Surface, float],
) -> tuple[_Pick, _Surface, float]:
    """Search again inside a support surface (``board``: the surface with its holes filled), with the
    surface's own colour as background; the pick, the surface's model and its threshold (``fallback``
    when the surface shows too little of itself to fit)."""
    import cv2

    h, w = surface.shape
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
    inner = cv2.erode(board.view(np.uint8), kernel, iterations=2) > 0
    own = surface & inner
    if np.count_nonzero(own) < 12:
        return _Pick(None, None), *fallback
    model = _fit_surface_where(lab, own)
    dist = model.distance(lab, polarity, h, w)
    level = max(_otsu(dist[inner]), 4.0 * model.sigma, 2.0)
    edge_of_board = cv2.dilate((~inner).view(np.uint8), kernel) > 0
    found = pick_in(
        _clean((dist > level) & inner, CLEAN_KERNEL_PX), where="support surface", ignore=edge_of_board
    )
    return found, model, level


def compile_kernels() -> None:
    """Compile (or load from numba's cache) every kernel ``segment`` may call, on tiny inputs, so
    that the first image does not pay for it. An image of an object on plain ground does not reach
    the support-surface kernels, which a photo of an object on a board does."""
    lab = np.zeros((4, 4, 3), dtype=np.float32)
    where = np.ones((4, 4), dtype=bool)
    _fit_surface_where(lab, where).distance(lab, Polarity.AUTO, 4, 4)
    _otsu_level(np.zeros(4, dtype=np.float32), np.float32(1.0))
    _gathered(np.zeros((4, 4), dtype=np.float32), where)
    _meeting(np.zeros((4, 4), dtype=np.int32), 1, where)
    _component_stats(np.zeros((4, 4), dtype=np.int32), 1, np.zeros((4, 4), dtype=bool))


def segment(
    rgb: NDArray[np.uint8],
    *,
    roi: tuple[int, int, int, int] | None = None,
    mask: BoolArray | None = None,
    polarity: Polarity = Polarity.AUTO,
    grabcut: bool = False,
    min_object_px: int = MIN_OBJECT_PX,
    comparable_ratio: float = COMPARABLE_RATIO,
) -> Segmentation:
    """Segment the one object of an image.

    Parameters
    ----------
    rgb : (H, W, 3) uint8
    roi : (x, y, w, h) px or None
        Look only inside this rectangle; its border then counts as the image border.
    mask : (H, W) bool or None
        A supplied object mask (or an alpha channel): segmentation is skipped, the checks are not.
    polarity : Polarity
        DARK or LIGHT when the object is known to be darker or lighter than the background.
    grabcut : bool
        Refine the mask with GrabCut (slower; see bench/bench_vision.py).

    The object is found at a working resolution of at most 400 px (a 640 x 480 frame is halved) and its
    edge then re-located at full resolution in a band around it. When the frame's border shows another
    surface than the one the object lies on (a table around a board), the board is found as the large
    foreground region touching the border, and the search repeats inside it with the board's colour as
    the background; features touching the board's edge (markers, the board's side) are ignored.
    """
    import cv2

    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise InvalidInputError(f"rgb must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
    h, w = rgb.shape[:2]
    x, y, rw, rh = _check_roi(roi, w, h)
    where = "region of interest" if roi is not None else "image"
    view = rgb[y : y + rh, x : x + rw]
    # an object must be MIN_OBJECT_SIDE_PX across and clear of the border: a narrower image cannot hold
    # one, and the border band of the background fit would not even fit inside it
    if min(rw, rh) < MIN_IMAGE_SIDE_PX:
        raise ObjectTooSmallError(
            f"the {where} is {rw} x {rh} px: an object at least {MIN_OBJECT_SIDE_PX} px across, clear of "
            f"the border, needs {MIN_IMAGE_SIDE_PX} px in each direction"
        )

    if mask is not None:
        if mask.shape != (h, w):
            got = f"{mask.shape[1]} x {mask.shape[0]}"
            raise InvalidInputError(f"mask must be {w} x {h} like the image, got {got}")
        obj = select_object(
            np.asarray(mask, bool)[y : y + rh, x : x + rw],
            min_object_px=min_object_px,
            comparable_ratio=comparable_ratio,
            where=where,
            offset=(x, y),
        )
        edge, level = mask_edge_field(obj)
        method = "supplied mask"
        timings["select"] = 1e3 * (time.perf_counter() - t0)
    else:
        f = max(1, -(-max(rw, rh) // WORKING_SIDE_PX))
        # a long thin strip shrunk by its long side would vanish across (zero rows): its short side stays
        # wide enough to hold an object, within the working pixels of a square image, or it is refused
        # (at full resolution a 2,000,000 x 20 px strip took 1.3 GB)
        f = min(f, min(rw, rh) // MIN_IMAGE_SIDE_PX)
        if (rw // f) * (rh // f) > WORKING_SIDE_PX**2:
            raise ImageError(
                f"the {where} is {rw} x {rh} px: too long and thin to search for an object; crop it or "
                "give a region of interest"
            )
        small = view if f == 1 else cv2.resize(view, (rw // f, rh // f), interpolation=cv2.INTER_AREA)
        hs, ws = small.shape[:2]
        # detection on a lightly smoothed image: pixel noise averages out before the threshold, which
        # can then sit at 4 sigma of the smoothed noise instead of the raw one
        lab_s = _blurred_lab(np.ascontiguousarray(small), DETECTION_BLUR_PX)
        model = _fit_surface(lab_s, *_border_pixels(hs, ws))
        dist_s = model.distance(lab_s, polarity, hs, ws)
        threshold = max(_otsu(dist_s), 4.0 * model.sigma, 2.0)
        pick_in = partial(
            _pick, min_object_px=min_object_px, comparable_ratio=comparable_ratio, offset=(x, y), scale=f
        )
        first = pick_in(_clean(dist_s > threshold, CLEAN_KERNEL_PX), where=where)

        pick, method = first, "colour distance"
        # an object lies on its support: a board the border model sees as foreground is searched first,
        # and so is a found "object" too large to be one (a board that does not reach the border)
        boards = [
            (b, filled)
            for b, filled in ((first.surface, first.surface_filled), (first.obj, first.obj))
            if b is not None and filled is not None and np.count_nonzero(b) > LARGE_FRACTION * hs * ws
        ]
        for board, filled in boards:
            inner_pick, inner_model, inner_level = _search_surface(
                lab_s, board, filled, polarity, pick_in, (model, threshold)
            )
            if inner_pick.obj is not None or (inner_pick.error is not None and board is first.surface):
                pick, model, threshold = inner_pick, inner_model, inner_level
                method = "colour distance on the support surface"
                break
        if pick.error is not None:
            raise pick.error
        if pick.obj is None:
            raise NoObjectError(f"no object found in the {where}: nothing stands out from the background")
        timings["detect"] = 1e3 * (time.perf_counter() - t0)

        # full resolution, in a band around the object: the edge at half contrast
        t1 = time.perf_counter()
        bx, by, bw, bh = _bbox(pick.obj)
        pad = 4 + 3 * f
        r0, r1 = max(0, (by - pad) * f), min(rh, (by + bh + pad) * f)
        c0, c1 = max(0, (bx - pad) * f), min(rw, (bx + bw + pad) * f)
        # a touch of smoothing steadies the half-contrast crossing against pixel and JPEG noise
        # (sigma 0.6 px: 74.7 % -> 75.7 % of synthetic cases at the bar; 1.0 px rounds corners)
        lab_c = _blurred_lab(np.ascontiguousarray(view[r0:r1, c0:c1]), EDGE_BLUR_PX)
        dist_c = model.distance(lab_c, polarity, rh, rw, (r0, c0))
        # the coarse mask's pixels repeated f times each way, only where the crop is (r0, c0 are
        # multiples of f); rows and columns past hs * f, ws * f stay background
        coarse = pick.obj[r0 // f : -(-r1 // f), c0 // f : -(-c1 // f)]
        if f > 1:
            coarse = np.repeat(np.repeat(coarse, f, axis=0), f, axis=1)
        obj_c = np.zeros((r1 - r0, c1 - c0), dtype=bool)
        part = coarse[: r1 - r0, : c1 - c0]
        obj_c[: part.shape[0], : part.shape[1]] = part
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
        core = cv2.erode(obj_c.astype(np.uint8), kernel, iterations=1 + f) > 0
        inside = _median_where(dist_c, core) if core.any() else _median_where(dist_c, obj_c)
        level = max(threshold, 0.5 * inside)
        # hysteresis: what clears the half-contrast level and connects to the core, within reach of the
        # coarse mask; thin parts (spikes, handles) the coarse detection cut off grow back this way
        band = cv2.dilate(obj_c.astype(np.uint8), kernel, iterations=2 + 3 * f) > 0
        count, labels = cv2.connectedComponents(
            ((dist_c > level) & band | core).astype(np.uint8), connectivity=8
        )
        relocated = _fill_holes(_meeting(labels, count, np.ascontiguousarray(core)))
        if not relocated.any():
            relocated = core
        near = (cv2.dilate(relocated.astype(np.uint8), kernel, iterations=2) > 0) & ~(
            cv2.erode(relocated.astype(np.uint8), kernel, iterations=2) > 0
        )
        # in float32 from the start: nested np.where in float64 and a cast made three crop-sized arrays
        edge_c = np.where(relocated, np.float32(2 * level + 1), np.float32(0.0))
        np.copyto(edge_c, dist_c, where=near)
        obj = np.zeros((rh, rw), dtype=bool)
        obj[r0:r1, c0:c1] = relocated
        edge = np.zeros((rh, rw), dtype=np.float32)
        edge[r0:r1, c0:c1] = edge_c
        timings["edge"] = 1e3 * (time.perf_counter() - t1)
        if grabcut:
            t1 = time.perf_counter()
            obj = select_object(_grabcut(view, obj), min_object_px=min_object_px, where=where, offset=(x, y))
            edge, level = mask_edge_field(obj)
            method += " + GrabCut"
            timings["grabcut"] = 1e3 * (time.perf_counter() - t1)

    full, full_edge = obj, edge
    if (rw, rh) != (w, h):
        full = np.zeros((h, w), dtype=bool)
        full[y : y + rh, x : x + rw] = obj
        full_edge = np.zeros((h, w), dtype=np.float32)
        full_edge[y : y + rh, x : x + rw] = edge
    bx, by, bw, bh = _bbox(full)
    timings["total"] = 1e3 * (time.perf_counter() - t0)
    return Segmentation(
        full, (bx, by, bw, bh), int(np.count_nonzero(full)), method, full_edge, float(level), timings
    )
