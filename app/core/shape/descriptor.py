"""Contour sampling and log-polar shape-context histograms (SPEC §5; Belongie, Malik & Puzicha 2002).

A descriptor lives in a normalised frame: the sampled points' mean is the origin and their mean
pairwise distance is 1, so everything downstream is translation and scale free and the radial bins
(``r_inner``, ``r_outer``) are directly in units of the mean distance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from app.core.shape.settings import ShapeContextSettings
from app.errors import InvalidInputError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

__all__ = ["ShapeDescriptor", "describe", "histograms", "sample_contour", "tangent_angles"]

MAX_CONTOUR_POINTS = 1_000_000


@dataclass(frozen=True)
class ShapeDescriptor:
    """One contour, sampled and described once (e.g. per stored view).

    Attributes
    ----------
    points : (n, 2) float64, normalised frame
        Samples evenly spaced by arc length, counter-clockwise, centred on their mean and scaled so
        that the mean distance between two distinct samples is 1.
    tangents : (n,) float64, rad
        Direction of the contour at each sample (counter-clockwise travel), from its two neighbours.
    histograms : (n, n_radial * n_angular) float64
        Log-polar histograms, each normalised to sum 1; bin index = radial * n_angular + angular.
    sqrt_histograms : (n, n_radial * n_angular) float64
        Their square roots: the Hellinger embedding used by the cheap shortlist distance.
    mean_distance : float
        Mean pairwise distance of the samples in the contour's own units (the scale removed).
    centre : (2,) float64
        Mean of the samples in the contour's own units (the translation removed).
    key : tuple
        ``settings.descriptor_key()`` of the settings used: only descriptors with equal keys compare.
    counted : (n,) float64
        Points counted in each histogram (its normaliser): with ``edge_pairs``, what ``mirrored``
        needs to derive the reflection's histograms from these instead of binning again.
    edge_pairs : (k, 2) int64
        The pairs (i < j) binned by the exact path, within a margin of a bin edge (usually none or
        a few; a square has many).
    """

    points: FloatArray = field(repr=False)
    tangents: FloatArray = field(repr=False)
    histograms: FloatArray = field(repr=False)
    sqrt_histograms: FloatArray = field(repr=False)
    mean_distance: float
    centre: FloatArray = field(repr=False)
    key: tuple[object, ...]
    counted: FloatArray = field(repr=False, compare=False)
    edge_pairs: IntArray = field(repr=False, compare=False)

    @property
    def n_points(self) -> int:
        return int(self.points.shape[0])


def _as_contour(contour: ArrayLike, name: str) -> FloatArray:
    try:
        arr = np.asarray(contour, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{name} must be an (N, 2) array of numbers ({exc})") from None
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise InvalidInputError(f"{name} must have shape (N, 2), got {arr.shape}")
    if arr.shape[0] > MAX_CONTOUR_POINTS:
        raise InvalidInputError(f"{name} has {arr.shape[0]} points, more than the limit {MAX_CONTOUR_POINTS}")
    if not np.isfinite(arr).all():
        raise InvalidInputError(f"{name} has non-finite coordinates (NaN or inf)")
    arr = _without_repeats(arr)
    # a contour on one line has no interior, and the TPS's affine part would be undetermined; fewer
    # than 3 distinct points are on one line too, and are told apart only for the message (np.unique
    # costs more than the rest of the check)
    largest, smallest = _singular_values(arr) if len(arr) >= 3 else (0.0, 0.0)
    if smallest <= 1e-9 * largest:
        distinct = len(np.unique(arr, axis=0))
        if distinct < 3:
            raise InvalidInputError(f"{name} needs at least 3 distinct points, got {distinct}")
        raise InvalidInputError(f"{name} has zero area (all points on one line)")
    return arr


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _without_repeats(arr: FloatArray) -> FloatArray:
    """The vertices without consecutive repeats, and without a repeated closing vertex (it would be a
    zero-length edge)."""
    out = np.empty_like(arr)
    k = 0
    for i in range(arr.shape[0]):
        if i == 0 or arr[i, 0] != arr[i - 1, 0] or arr[i, 1] != arr[i - 1, 1]:
            out[k] = arr[i]
            k += 1
    if k > 1 and out[0, 0] == out[k - 1, 0] and out[0, 1] == out[k - 1, 1]:
        k -= 1
    return out[:k].copy()


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _singular_values(arr: FloatArray) -> tuple[float, float]:
    """Singular values (largest first) of the centred (N, 2) points by one Jacobi rotation of the two
    columns. The small one is measured on the rotated data, not derived from the 2 x 2 scatter
    matrix, so it resolves a ratio to the largest down to rounding (1e-16), as LAPACK's SVD does."""
    n = arr.shape[0]
    mx, my = 0.0, 0.0
    for i in range(n):
        mx += arr[i, 0]
        my += arr[i, 1]
    mx /= n
    my /= n
    a, b, c = 0.0, 0.0, 0.0
    for i in range(n):
        x, y = arr[i, 0] - mx, arr[i, 1] - my
        a += x * x
        b += y * y
        c += x * y
    cs, sn = 1.0, 0.0
    if c != 0.0:
        zeta = (b - a) / (2.0 * c)
        t = (1.0 if zeta >= 0.0 else -1.0) / (abs(zeta) + math.sqrt(1.0 + zeta * zeta))
        cs = 1.0 / math.sqrt(1.0 + t * t)
        sn = cs * t
    p, q = 0.0, 0.0
    for i in range(n):
        x, y = arr[i, 0] - mx, arr[i, 1] - my
        u, v = cs * x - sn * y, sn * x + cs * y
        p += u * u
        q += v * v
    return math.sqrt(max(p, q)), math.sqrt(min(p, q))


def sample_contour(contour: ArrayLike, n_points: int, *, name: str = "contour") -> FloatArray:
    """Resample a closed contour at ``n_points`` positions evenly spaced by arc length.

    Parameters
    ----------
    contour : (N, 2) array-like, any length unit
        Vertices in order around the outline, either orientation, without or with a repeated
        closing vertex; at least 3 distinct points.
    n_points : int
        Samples to return.

    Returns
    -------
    (n_points, 2) float64, same unit
        Counter-clockwise (positive shoelace area), starting at the first vertex.
    """
    return _resample_closed(_as_contour(contour, name), n_points)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _resample_closed(arr: FloatArray, n_points: int) -> FloatArray:
    # np.interp's arithmetic on the arc lengths of the closed polygon (reversed, from the same first
    # vertex, when clockwise); its vertices are distinct in order, so the lengths strictly increase
    n = arr.shape[0]
    area2 = 0.0
    for k in range(n):
        q = k + 1 if k + 1 < n else 0
        area2 += arr[k, 0] * arr[q, 1] - arr[q, 0] * arr[k, 1]
    reverse = area2 < 0.0
    closed = np.empty((n + 1, 2))
    closed[0] = arr[0]
    for k in range(1, n):
        closed[k] = arr[n - k] if reverse else arr[k]
    closed[n] = arr[0]
    s = np.empty(n + 1)
    s[0] = 0.0
    for k in range(n):
        dx, dy = closed[k + 1, 0] - closed[k, 0], closed[k + 1, 1] - closed[k, 1]
        s[k + 1] = s[k] + math.sqrt(dx * dx + dy * dy)
    perimeter = s[n]
    out = np.empty((n_points, 2))
    seg = 0
    for k in range(n_points):
        target = perimeter * k / n_points
        while seg < n - 1 and s[seg + 1] <= target:
            seg += 1
        for c in range(2):
            if target == s[seg]:
                out[k, c] = closed[seg, c]
            else:
                slope = (closed[seg + 1, c] - closed[seg, c]) / (s[seg + 1] - s[seg])
                out[k, c] = slope * (target - s[seg]) + closed[seg, c]
    return out


def tangent_angles(points: FloatArray) -> FloatArray:
    """Tangent direction at each point of a closed sampled contour, rad, from its two neighbours.

    The central difference p[i+1] - p[i-1] is exact for points on a straight edge and symmetric, so
    reversing the contour turns every tangent by exactly pi.
    """
    return _tangents(np.ascontiguousarray(points, dtype=np.float64))


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _tangents(points: FloatArray) -> FloatArray:
    n = points.shape[0]
    out = np.empty(n)
    for i in range(n):
        after = points[i + 1] if i + 1 < n else points[0]
        before = points[i - 1]  # i = 0: the last point
        out[i] = math.atan2(after[1] - before[1], after[0] - before[0])
    return out


# Fast-path margins. Snapping moves a squared radius by at most half its grid step (5e-13) and an
# angle by half of 1e-9 bin, plus rounding, and the polynomial arctangent below is off by at most
# 1.2e-8 rad (2.2e-8 bin): a value farther than these margins from every bin edge falls in the same
# bin snapped or not, with the library's atan2 or the polynomial. Closer values (a few in a million,
# and every pair lying exactly on an edge) take the exact, snapped path.
_R2_MARGIN = 1e-10
_ANGLE_MARGIN = 1e-6  # in bins
# atan(z) ~ z P(z^2) on [0, 1], P a degree-8 Chebyshev fit of atan(sqrt s) / sqrt s on [0, 1]; the
# error bound is checked in tests/core/shape/test_kernels.py
_ATAN_COEFFICIENTS = (
    0.9999999842426361,
    -0.33333066780690956,
    0.1999248357849255,
    -0.14202570511641785,
    0.1063675409792515,
    -0.07495445442953425,
    0.042587607461513854,
    -0.01600503050144294,
    0.0028340642985427637,
)
ATAN_MAX_ERROR = 1.2e-8
_A0, _A1, _A2, _A3, _A4, _A5, _A6, _A7, _A8 = _ATAN_COEFFICIENTS


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _angle_bin(t: float, bin_width: float, n_angular: int, snap: float) -> int:
    u = t / bin_width
    u -= n_angular * math.floor(u / n_angular)
    u = round(u * snap) / snap
    if u >= n_angular:
        u -= n_angular
    return min(int(u), n_angular - 1)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _radial_bin(r2: float, edges2: FloatArray, n_radial: int, outer2: float, snap: float) -> int:
    """Radial bin of a squared distance, snapped; -1 for a pair not counted (coincident or too far)."""
    r2 = round(r2 * snap) / snap
    if r2 >= outer2 or r2 == 0.0:
        return -1
    kr = 0
    while kr < n_radial - 1 and r2 >= edges2[kr]:
        kr += 1
    return kr


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _fast_atan2(dy: float, dx: float) -> float:
    # branch-free (selects), so that the loop over a row of pairs is vectorised
    ax, ay = abs(dx), abs(dy)
    big, small = max(ax, ay), min(ax, ay)
    z = small / (big if big > 0.0 else 1.0)
    z2 = z * z
    p = _A8
    p = p * z2 + _A7
    p = p * z2 + _A6
    p = p * z2 + _A5
    p = p * z2 + _A4
    p = p * z2 + _A3
    p = p * z2 + _A2
    p = p * z2 + _A1
    p = (p * z2 + _A0) * z
    p = 0.5 * math.pi - p if ay > ax else p
    p = math.pi - p if dx < 0.0 else p
    return -p if dy < 0.0 else p


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _row_geometry(xs: FloatArray, ys: FloatArray, i: int, r2: FloatArray, angle: FloatArray) -> None:
    for j in range(i + 1, xs.shape[0]):
        dx, dy = xs[j] - xs[i], ys[j] - ys[i]
        r2[j] = dx * dx + dy * dy
        angle[j] = _fast_atan2(dy, dx)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _bin_edges(n_radial: int, r_inner: float, r_outer: float) -> tuple[FloatArray, FloatArray]:
    # radial edges logspace(r_inner, r_outer, n_radial), compared squared (no sqrt, no log): bin 0
    # is [0, r_inner), bin k is [edge_{k-1}, edge_k), beyond r_outer nothing is counted; ``bounds``
    # holds the same thresholds in one row: 0, the inner edges, r_outer^2
    edges2 = np.empty(n_radial)
    for k in range(n_radial):
        e = r_inner * (r_outer / r_inner) ** (k / (n_radial - 1)) if n_radial > 1 else r_outer
        edges2[k] = e * e
    bounds = np.empty(n_radial + 1)
    bounds[0] = 0.0
    bounds[1:n_radial] = edges2[: n_radial - 1]
    bounds[n_radial] = r_outer * r_outer
    return edges2, bounds


# Angles (in bin widths) and squared radii are snapped to a fine grid before binning. A pair lying
# exactly on a bin edge (the points along the edges of a square seen at 45 degrees) would otherwise
# be binned by its rounding noise, which translating or scaling the shape changes; snapped, values
# equal up to rounding bin alike. The grid (1e-9 bin, 1e-12 in r^2) is far finer than any bin, and
# the full turn n_angular is on it, so the wrap-around snaps alike too.
_SNAP_ANGLE = 1e9
_SNAP_R2 = 1e12


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _exact_pair(
    xs: FloatArray,
    ys: FloatArray,
    refs: FloatArray,
    i: int,
    j: int,
    r2: float,
    edges2: FloatArray,
    n_radial: int,
    n_angular: int,
    outer2: float,
) -> tuple[int, int, int]:
    """(radial bin, angular bin seen from i, from j) of the pair i < j by the snapped rule with the
    library's atan2; radial bin -1 when the pair is not counted."""
    kr = _radial_bin(r2, edges2, n_radial, outer2, _SNAP_R2)
    if kr < 0:
        return -1, 0, 0
    bin_width = 2.0 * math.pi / n_angular
    # bins centred on the reference direction: neighbours along a straight edge (angle 0 or pi)
    # sit mid-bin instead of on a bin edge, where rounding noise would flip them
    half = 0.5 * bin_width
    angle = math.atan2(ys[j] - ys[i], xs[j] - xs[i])
    # seen from j the direction is angle + pi
    ka_i = _angle_bin(angle - refs[i] + half, bin_width, n_angular, _SNAP_ANGLE)
    ka_j = _angle_bin(angle + math.pi - refs[j] + half, bin_width, n_angular, _SNAP_ANGLE)
    return kr, ka_i, ka_j


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _histogram_counts(
    points: FloatArray,
    tangents: FloatArray,
    use_tangents: bool,
    n_radial: int,
    n_angular: int,
    r_inner: float,
    r_outer: float,
) -> tuple[FloatArray, IntArray]:
    """Unnormalised histograms (counts as floats), and the pairs binned by the exact path."""
    n = points.shape[0]
    out = np.zeros((n, n_radial * n_angular))
    edges2, bounds = _bin_edges(n_radial, r_inner, r_outer)
    outer2 = r_outer * r_outer
    bin_width = 2.0 * math.pi / n_angular
    per_radian = n_angular / (2.0 * math.pi)
    turns = float(n_angular)
    half = 0.5 * bin_width
    xs = np.ascontiguousarray(points[:, 0])
    ys = np.ascontiguousarray(points[:, 1])
    refs = np.zeros(n)
    if use_tangents:
        refs[:] = tangents
    r2_row = np.empty(n)
    angle_row = np.empty(n)
    edge_pairs = np.empty((max(n * (n - 1) // 2, 1), 2), dtype=np.int64)
    n_edge = 0
    offset_j = np.empty(n)
    for j in range(n):
        offset_j[j] = (math.pi + half - refs[j]) * per_radian
    for i in range(n):
        offset_i = (half - refs[i]) * per_radian
        _row_geometry(xs, ys, i, r2_row, angle_row)
        for j in range(i + 1, n):
            r2 = r2_row[j]
            if r2 >= outer2 + _R2_MARGIN:
                continue
            kr = 0
            for q in range(1, n_radial + 1):
                kr += r2 >= bounds[q]
            near = r2 - bounds[kr] < _R2_MARGIN or (kr < n_radial and bounds[kr + 1] - r2 < _R2_MARGIN)
            if not near:
                # the pair enters both histograms: seen from j the direction is angle + pi. In bin
                # widths from the bin edge below each reference (angle - ref + half); angles and
                # tangents are in [-pi, pi], so one wrap brings it into [0, n_angular], where either
                # end is an edge and takes the exact path. This order of operations rounds
                # differently from the exact path's, far inside the margin.
                a = angle_row[j] * per_radian
                u = a + offset_i
                u = u + turns if u < 0.0 else (u - turns if u >= turns else u)
                ka_i = int(u)
                w = a + offset_j[j]
                w = w + turns if w < 0.0 else (w - turns if w >= turns else w)
                ka_j = int(w)
                f, g = u - ka_i, w - ka_j
                inside = _ANGLE_MARGIN < f < 1.0 - _ANGLE_MARGIN and _ANGLE_MARGIN < g < 1.0 - _ANGLE_MARGIN
                near = not inside
            if near:
                kr, ka_i, ka_j = _exact_pair(xs, ys, refs, i, j, r2, edges2, n_radial, n_angular, outer2)
                edge_pairs[n_edge, 0] = i
                edge_pairs[n_edge, 1] = j
                n_edge += 1
                if kr < 0:
                    continue
            out[i, kr * n_angular + int(ka_i)] += 1.0
            out[j, kr * n_angular + int(ka_j)] += 1.0
    return out, edge_pairs[:n_edge].copy()


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _normalised_rows(counts: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(rows divided by their sums, 0 where a row is empty; their square roots; the sums)."""
    n, k = counts.shape
    out = counts.copy()
    roots = np.empty_like(counts)
    totals = np.zeros(n)
    for i in range(n):
        total = 0.0
        for q in range(k):
            total += counts[i, q]
        totals[i] = total
        if total > 0.0:
            for q in range(k):
                out[i, q] /= total
        for q in range(k):
            roots[i, q] = math.sqrt(out[i, q])
    return out, roots, totals


def histograms(points: FloatArray, tangents: FloatArray, settings: ShapeContextSettings) -> FloatArray:
    """Normalised log-polar histograms of every point against all others.

    Parameters
    ----------
    points : (n, 2) float64, normalised frame (mean pairwise distance 1)
    tangents : (n,) float64, rad; the angular reference when ``settings.rotation_invariant``

    Returns
    -------
    (n, n_radial * n_angular) float64, rows summing to 1 (0 for a point with no neighbour in range).
    """
    counts, _ = _counts(points, tangents, settings)
    return _normalised_rows(counts)[0]


def _counts(
    points: FloatArray, tangents: FloatArray, settings: ShapeContextSettings
) -> tuple[FloatArray, IntArray]:
    return _histogram_counts(
        np.ascontiguousarray(points, dtype=np.float64),
        np.ascontiguousarray(tangents, dtype=np.float64),
        settings.rotation_invariant,
        settings.n_radial,
        settings.n_angular,
        float(settings.r_inner),
        float(settings.r_outer),
    )


@numba.njit(cache=True, nogil=True, error_model="numpy")
def mean_pair_distance(points: FloatArray) -> float:
    """Mean distance between two distinct points (the diagonal's zeros are not averaged in)."""
    n = points.shape[0]
    row = np.empty(n)
    total: float = 0.0
    for i in range(n):
        # a row's square roots first, in a loop that vectorises; then their sum
        for j in range(i + 1, n):
            dx, dy = points[i, 0] - points[j, 0], points[i, 1] - points[j, 1]
            row[j] = math.sqrt(dx * dx + dy * dy)
        for j in range(i + 1, n):
            total += row[j]
    mean: float = 2.0 * total / (n * (n - 1))
    return mean


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _normalised(samples: FloatArray) -> tuple[FloatArray, FloatArray, float]:
    """(points centred on their mean and scaled to unit mean pair distance, the mean, the scale)."""
    n = samples.shape[0]
    centre = np.zeros(2)
    for i in range(n):
        centre[0] += samples[i, 0]
        centre[1] += samples[i, 1]
    centre /= n
    centred = samples - centre
    scale = mean_pair_distance(centred)
    return centred / scale, centre, scale


def _make(
    points: FloatArray, settings: ShapeContextSettings, scale: float, centre: FloatArray
) -> ShapeDescriptor:
    tangents = _tangents(points)
    counts, edge_pairs = _counts(points, tangents, settings)
    hist, roots, counted = _normalised_rows(counts)
    return _frozen(points, tangents, hist, roots, scale, centre, settings, counted, edge_pairs)


def _frozen(
    points: FloatArray,
    tangents: FloatArray,
    hist: FloatArray,
    roots: FloatArray,
    scale: float,
    centre: FloatArray,
    settings: ShapeContextSettings,
    counted: FloatArray,
    edge_pairs: IntArray,
) -> ShapeDescriptor:
    arrays = (points, tangents, hist, roots, centre, counted, edge_pairs)
    for arr in arrays:
        arr.setflags(write=False)  # shared by every match against this view
    return ShapeDescriptor(
        *arrays[:4],
        mean_distance=scale,
        centre=centre,
        key=settings.descriptor_key(),
        counted=counted,
        edge_pairs=edge_pairs,
    )


def describe(contour: ArrayLike, settings: ShapeContextSettings | None = None) -> ShapeDescriptor:
    """Shape-context descriptor of a closed contour (SPEC §5).

    Parameters
    ----------
    contour : (N, 2) array-like, any length unit (px or mm)
        The outline in order, either orientation, at least 3 distinct points. Only its shape
        matters afterwards: the descriptor removes translation and scale.
    settings : ShapeContextSettings, optional
        Defaults to ``ShapeContextSettings()``.

    Returns
    -------
    ShapeDescriptor

    Raises
    ------
    InvalidInputError
        ``contour`` is not (N, 2), has NaN or inf, fewer than 3 distinct points, or all its points
        on one line (zero area).
    """
    settings = ShapeContextSettings() if settings is None else settings
    points, centre, scale = _normalised(sample_contour(contour, settings.n_points))
    return _make(points, settings, scale, centre)


def mirrored(descriptor: ShapeDescriptor, settings: ShapeContextSettings) -> ShapeDescriptor:
    """The descriptor of the contour's reflection x -> -x, counter-clockwise from the same start.

    Sample k of the result is the reflection of sample (n - k) mod n of ``descriptor``.

    The reflection's tangents are the negated ones, and with an even ``n_angular`` its histograms are
    this descriptor's with rows and angular bins permuted (a relative angle phi becomes pi - phi, bin
    k becomes n_angular / 2 - k), except for the pairs binned by the exact path, which are binned
    again in the reflection: the result is bit for bit the reflection described from scratch, at a
    tenth of the cost (a query's reflection is made once per request, a pair's once per match).
    """
    flip = np.array([-1.0, 1.0])
    pts = descriptor.points * flip
    pts = np.concatenate([pts[:1], pts[:0:-1]])
    if settings.n_angular % 2:
        return _make(pts, settings, descriptor.mean_distance, descriptor.centre * flip)
    tangents = _tangents(pts)
    counts, edge_pairs = _mirror_counts(
        descriptor.histograms,
        descriptor.counted,
        descriptor.edge_pairs,
        descriptor.points,
        descriptor.tangents,
        pts,
        tangents,
        settings.rotation_invariant,
        settings.n_radial,
        settings.n_angular,
        float(settings.r_inner),
        float(settings.r_outer),
    )
    hist, roots, counted = _normalised_rows(counts)
    return _frozen(
        pts,
        tangents,
        hist,
        roots,
        descriptor.mean_distance,
        descriptor.centre * flip,
        settings,
        counted,
        edge_pairs,
    )


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _mirror_counts(
    hist: FloatArray,
    counted: FloatArray,
    edge_pairs: IntArray,
    points: FloatArray,
    tangents: FloatArray,
    mirror_points: FloatArray,
    mirror_tangents: FloatArray,
    use_tangents: bool,
    n_radial: int,
    n_angular: int,
    r_inner: float,
    r_outer: float,
) -> tuple[FloatArray, IntArray]:
    n = hist.shape[0]
    nb = n_radial * n_angular
    quarter = n_angular // 2
    counts = np.empty((n, nb))
    for r in range(n):
        src = (n - r) % n
        for kr in range(n_radial):
            for ka in range(n_angular):
                mirror_ka = (quarter - ka) % n_angular
                # counts were integers before the division: the rounding gives them back exactly
                counts[r, kr * n_angular + mirror_ka] = round(hist[src, kr * n_angular + ka] * counted[src])
    edges2, _ = _bin_edges(n_radial, r_inner, r_outer)
    outer2 = r_outer * r_outer
    xs, ys = np.ascontiguousarray(points[:, 0]), np.ascontiguousarray(points[:, 1])
    mxs, mys = np.ascontiguousarray(mirror_points[:, 0]), np.ascontiguousarray(mirror_points[:, 1])
    refs, mirror_refs = np.zeros(n), np.zeros(n)
    if use_tangents:
        refs[:] = tangents
        mirror_refs[:] = mirror_tangents
    mirror_edges = np.empty_like(edge_pairs)
    for e in range(edge_pairs.shape[0]):
        i, j = edge_pairs[e, 0], edge_pairs[e, 1]
        dx, dy = xs[j] - xs[i], ys[j] - ys[i]
        r2 = dx * dx + dy * dy
        kr, ka_i, ka_j = _exact_pair(xs, ys, refs, i, j, r2, edges2, n_radial, n_angular, outer2)
        mi, mj = (n - i) % n, (n - j) % n
        lo, hi = min(mi, mj), max(mi, mj)
        mirror_edges[e, 0], mirror_edges[e, 1] = lo, hi
        if kr < 0:
            continue  # not counted here, nor in the reflection (same squared distance)
        # what the permutation put in the reflection for this pair, replaced by its own binning
        counts[mi, kr * n_angular + (quarter - ka_i) % n_angular] -= 1.0
        counts[mj, kr * n_angular + (quarter - ka_j) % n_angular] -= 1.0
        mdx, mdy = mxs[hi] - mxs[lo], mys[hi] - mys[lo]
        mkr, ka_lo, ka_hi = _exact_pair(
            mxs, mys, mirror_refs, lo, hi, mdx * mdx + mdy * mdy, edges2, n_radial, n_angular, outer2
        )
        counts[lo, mkr * n_angular + ka_lo] += 1.0
        counts[hi, mkr * n_angular + ka_hi] += 1.0
    return counts, mirror_edges
