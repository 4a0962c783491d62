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
    """

    points: FloatArray = field(repr=False)
    tangents: FloatArray = field(repr=False)
    histograms: FloatArray = field(repr=False)
    sqrt_histograms: FloatArray = field(repr=False)
    mean_distance: float
    centre: FloatArray = field(repr=False)
    key: tuple[object, ...]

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
    keep = np.ones(len(arr), dtype=bool)
    keep[1:] = np.any(arr[1:] != arr[:-1], axis=1)
    arr = arr[keep]
    if len(arr) > 1 and np.all(arr[0] == arr[-1]):
        arr = arr[:-1]  # a repeated closing point would be a zero-length edge
    distinct = len(np.unique(arr, axis=0))
    if distinct < 3:
        raise InvalidInputError(f"{name} needs at least 3 distinct points, got {distinct}")
    # a contour on one line has no interior, and the TPS's affine part would be undetermined
    spread = np.linalg.svd(arr - arr.mean(axis=0), compute_uv=False)
    if spread[1] <= 1e-9 * spread[0]:
        raise InvalidInputError(f"{name} has zero area (all points on one line)")
    return arr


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
    arr = _as_contour(contour, name)
    x, y = arr[:, 0], arr[:, 1]
    area2 = float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))
    if area2 < 0:
        arr = np.concatenate([arr[:1], arr[:0:-1]])  # reversed, same first vertex
    closed = np.vstack([arr, arr[:1]])
    seg = np.sqrt((np.diff(closed, axis=0) ** 2).sum(axis=1))
    s = np.concatenate([[0.0], np.cumsum(seg)])
    perimeter = s[-1]
    targets = perimeter * np.arange(n_points) / n_points
    samples: FloatArray = np.stack(
        [np.interp(targets, s, closed[:, 0]), np.interp(targets, s, closed[:, 1])], axis=1
    )
    return samples


def tangent_angles(points: FloatArray) -> FloatArray:
    """Tangent direction at each point of a closed sampled contour, rad, from its two neighbours.

    The central difference p[i+1] - p[i-1] is exact for points on a straight edge and symmetric, so
    reversing the contour turns every tangent by exactly pi.
    """
    d = np.empty_like(points)
    d[1:-1] = points[2:] - points[:-2]
    d[0] = points[1] - points[-1]
    d[-1] = points[0] - points[-2]
    angles: FloatArray = np.arctan2(d[:, 1], d[:, 0])
    return angles


@numba.njit(cache=True, nogil=True)
def _angle_bin(t: float, bin_width: float, n_angular: int, snap: float) -> int:
    u = t / bin_width
    u -= n_angular * math.floor(u / n_angular)
    u = round(u * snap) / snap
    if u >= n_angular:
        u -= n_angular
    return min(int(u), n_angular - 1)


@numba.njit(cache=True, nogil=True)
def _histograms_kernel(
    points: FloatArray,
    tangents: FloatArray,
    use_tangents: bool,
    n_radial: int,
    n_angular: int,
    r_inner: float,
    r_outer: float,
) -> FloatArray:
    n = points.shape[0]
    out = np.zeros((n, n_radial * n_angular))
    # radial edges logspace(r_inner, r_outer, n_radial), compared squared (no sqrt, no log): bin 0
    # is [0, r_inner), bin k is [edge_{k-1}, edge_k), beyond r_outer nothing is counted
    edges2 = np.empty(n_radial)
    for k in range(n_radial):
        e = r_inner * (r_outer / r_inner) ** (k / (n_radial - 1)) if n_radial > 1 else r_outer
        edges2[k] = e * e
    outer2 = r_outer * r_outer
    two_pi = 2.0 * math.pi
    # Angles (in bin widths) and squared radii are snapped to a fine grid before binning. A pair
    # lying exactly on a bin edge (the points along the edges of a square seen at 45 degrees) would
    # otherwise be binned by its rounding noise, which translating or scaling the shape changes;
    # snapped, values equal up to rounding bin alike. The grid (1e-9 bin, 1e-12 in r^2) is far finer
    # than any bin, and the full turn n_angular is on it, so the wrap-around snaps alike too.
    snap_angle, snap_r2 = 1e9, 1e12
    bin_width = two_pi / n_angular
    # bins centred on the reference direction: neighbours along a straight edge (angle 0 or pi)
    # sit mid-bin instead of on a bin edge, where rounding noise would flip them
    half = 0.5 * bin_width
    for i in range(n):
        xi, yi = points[i, 0], points[i, 1]
        ref_i = tangents[i] if use_tangents else 0.0
        for j in range(i + 1, n):
            dx, dy = points[j, 0] - xi, points[j, 1] - yi
            r2 = round((dx * dx + dy * dy) * snap_r2) / snap_r2
            if r2 >= outer2 or r2 == 0.0:
                continue
            kr = 0
            if n_radial > 1:
                while kr < n_radial - 1 and r2 >= edges2[kr]:
                    kr += 1
            angle = math.atan2(dy, dx)
            # the pair enters both histograms: seen from j the direction is angle + pi
            ka = _angle_bin(angle - ref_i + half, bin_width, n_angular, snap_angle)
            out[i, kr * n_angular + ka] += 1.0
            ref_j = tangents[j] if use_tangents else 0.0
            ka = _angle_bin(angle + math.pi - ref_j + half, bin_width, n_angular, snap_angle)
            out[j, kr * n_angular + ka] += 1.0
    for i in range(n):
        total = 0.0
        for k in range(n_radial * n_angular):
            total += out[i, k]
        if total > 0.0:
            for k in range(n_radial * n_angular):
                out[i, k] /= total
    return out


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
    return _histograms_kernel(
        np.ascontiguousarray(points, dtype=np.float64),
        np.ascontiguousarray(tangents, dtype=np.float64),
        settings.rotation_invariant,
        settings.n_radial,
        settings.n_angular,
        float(settings.r_inner),
        float(settings.r_outer),
    )


def mean_pair_distance(points: FloatArray) -> float:
    """Mean distance between two distinct points (the diagonal's zeros are not averaged in)."""
    n = points.shape[0]
    diff = points[:, None, :] - points[None, :, :]
    return float(np.sqrt((diff**2).sum(axis=2)).sum() / (n * (n - 1)))


def _make(
    points: FloatArray, settings: ShapeContextSettings, scale: float, centre: FloatArray
) -> ShapeDescriptor:
    tangents = tangent_angles(points)
    hist = histograms(points, tangents, settings)
    arrays = (points, tangents, hist, np.sqrt(hist), centre)
    for arr in arrays:
        arr.setflags(write=False)  # shared by every match against this view
    return ShapeDescriptor(*arrays[:4], mean_distance=scale, centre=centre, key=settings.descriptor_key())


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
    samples = sample_contour(contour, settings.n_points)
    centre = samples.mean(axis=0)
    centred = samples - centre
    scale = mean_pair_distance(centred)
    return _make(centred / scale, settings, scale, centre)


def mirrored(descriptor: ShapeDescriptor, settings: ShapeContextSettings) -> ShapeDescriptor:
    """The descriptor of the contour's reflection x -> -x, counter-clockwise from the same start.

    Sample k of the result is the reflection of sample (n - k) mod n of ``descriptor``.
    """
    flip = np.array([-1.0, 1.0])
    pts = descriptor.points * flip
    pts = np.concatenate([pts[:1], pts[:0:-1]])
    return _make(pts, settings, descriptor.mean_distance, descriptor.centre * flip)
