"""Planar polygons: validation, area, centroid, canonical frame (SPEC §1).

Every polygon here is an (N, 2) float64 array of vertices in mm, counter-clockwise, without a repeated
closing vertex.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from app.core.distance_transform import opening_area, squared_distances
from app.errors import InvalidPolygonError

FloatArray = NDArray[np.float64]

__all__ = [
    "CanonicalFrame",
    "Symmetry",
    "as_polygon",
    "canonical_frame",
    "max_radius",
    "min_width",
    "polygon_area",
    "polygon_centroid",
    "resample_outline",
    "rotation",
    "symmetry",
    "thinnest_part",
]


def rotation(theta: float) -> FloatArray:
    """R(theta), the 2x2 counter-clockwise rotation matrix."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def polygon_area(polygon: FloatArray) -> float:
    """Signed shoelace area, positive for counter-clockwise vertices (mm^2)."""
    x, y = polygon[:, 0], polygon[:, 1]
    # slices rather than np.roll: this runs in loops (outline simplification) where roll's copies and
    # axis normalisation cost more than the arithmetic
    wrap = x[-1] * y[0] - x[0] * y[-1]
    return 0.5 * float(np.dot(x[:-1], y[1:]) - np.dot(x[1:], y[:-1]) + wrap)


def polygon_centroid(polygon: FloatArray) -> FloatArray:
    """Area centroid (mm), the origin of the object frame."""
    x, y = polygon[:, 0], polygon[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    area = 0.5 * cross.sum()
    moments = np.array([((x + xn) * cross).sum(), ((y + yn) * cross).sum()], dtype=np.float64)
    centroid: FloatArray = moments / (6.0 * area)
    return centroid


@numba.njit(cache=True, nogil=True)
def _orient(ax: float, ay: float, bx: float, by: float, px: float, py: float) -> float:
    return (bx - ax) * (py - ay) - (by - ay) * (px - ax)


@numba.njit(cache=True, nogil=True)
def _on_segment(ax: float, ay: float, bx: float, by: float, px: float, py: float) -> bool:
    return min(ax, bx) <= px <= max(ax, bx) and min(ay, by) <= py <= max(ay, by)


@numba.njit(cache=True, nogil=True)
def _first_crossing(poly: NDArray[np.float64], eps: float) -> tuple[int, int]:
    """First pair of non-adjacent edges that cross or touch, else (-1, -1).

    All pairs with a bounding-box reject: O(N^2) time, O(1) memory (a 20,000-vertex outline is
    2e8 cheap rejects, not 4e8 floats of temporaries). ``eps`` is the orientation tolerance, mm^2.
    """
    n = poly.shape[0]
    for i in range(n):
        i2 = i + 1 if i + 1 < n else 0
        ax, ay, bx, by = poly[i, 0], poly[i, 1], poly[i2, 0], poly[i2, 1]
        for j in range(i + 2, n):
            if i == 0 and j == n - 1:
                continue  # the closing edge is adjacent to the first
            j2 = j + 1 if j + 1 < n else 0
            cx, cy, dx, dy = poly[j, 0], poly[j, 1], poly[j2, 0], poly[j2, 1]
            if max(cx, dx) < min(ax, bx) or min(cx, dx) > max(ax, bx):
                continue
            if max(cy, dy) < min(ay, by) or min(cy, dy) > max(ay, by):
                continue
            o1 = _orient(ax, ay, bx, by, cx, cy)
            o2 = _orient(ax, ay, bx, by, dx, dy)
            o3 = _orient(cx, cy, dx, dy, ax, ay)
            o4 = _orient(cx, cy, dx, dy, bx, by)
            if ((o1 > eps and o2 < -eps) or (o1 < -eps and o2 > eps)) and (
                (o3 > eps and o4 < -eps) or (o3 < -eps and o4 > eps)
            ):
                return i, j
            # touching: an endpoint of one edge on the other (a pinched outline is not simple either)
            if (
                (abs(o1) <= eps and _on_segment(ax, ay, bx, by, cx, cy))
                or (abs(o2) <= eps and _on_segment(ax, ay, bx, by, dx, dy))
                or (abs(o3) <= eps and _on_segment(cx, cy, dx, dy, ax, ay))
                or (abs(o4) <= eps and _on_segment(cx, cy, dx, dy, bx, by))
            ):
                return i, j
    return -1, -1


def _segments_cross(polygon: FloatArray) -> tuple[int, int] | None:
    centred = np.ascontiguousarray(polygon - polygon.mean(axis=0))
    extent = float(np.abs(centred).max())
    i, j = _first_crossing(centred, 1e-12 * extent * extent)
    return None if i < 0 else (int(i), int(j))


MAX_COORDINATE_MM = 1e6
MIN_EXTENT_MM = 1e-3
DEFAULT_MAX_VERTICES = 20_000


def as_polygon(
    points: ArrayLike, *, name: str = "polygon", max_vertices: int = DEFAULT_MAX_VERTICES
) -> FloatArray:
    """Validate and normalise a simple polygon.

    Parameters
    ----------
    points : (N, 2) array-like, mm
        Vertices in order, either orientation; a repeated closing vertex and consecutive duplicates
        are dropped.

    Returns
    -------
    (M, 2) float64, mm, counter-clockwise, M >= 3.

    Raises
    ------
    InvalidPolygonError
        Fewer than 3 distinct points or more than ``max_vertices``, non-numeric or non-finite
        coordinates, coordinates beyond +-1e6 mm or a span under 1e-3 mm (wrong units), zero area,
        self-intersection.
    """
    try:
        raw = np.asarray(points)
    except (TypeError, ValueError) as exc:
        raise InvalidPolygonError(f"{name} must be a list of [x, y] pairs of numbers ({exc})") from None
    if raw.dtype.kind not in "iuf":  # strings, booleans and mixed objects are not coordinates
        raise InvalidPolygonError(f"{name} must be a list of [x, y] pairs of numbers, got {raw.dtype} values")
    arr = raw.astype(np.float64)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise InvalidPolygonError(f"{name} must have shape (N, 2), got {arr.shape}")
    if len(arr) > max_vertices:
        raise InvalidPolygonError(f"{name} has {len(arr)} vertices, more than the limit {max_vertices}")
    if not np.isfinite(arr).all():
        raise InvalidPolygonError(f"{name} has non-finite coordinates (NaN or inf)")
    if np.abs(arr).max() > MAX_COORDINATE_MM:
        raise InvalidPolygonError(
            f"{name} has coordinates beyond +-{MAX_COORDINATE_MM:g} mm (got {np.abs(arr).max():.3g} mm)"
        )
    keep = np.ones(len(arr), dtype=bool)
    if len(arr) > 1:
        keep[1:] = np.any(arr[1:] != arr[:-1], axis=1)
    arr = arr[keep]
    if len(arr) > 1 and np.all(arr[0] == arr[-1]):
        arr = arr[:-1]
    if len(arr) < 3:
        raise InvalidPolygonError(f"{name} needs at least 3 distinct points, got {len(arr)}")
    extent = float(np.ptp(arr, axis=0).max())
    thinness = np.linalg.svd(arr - arr.mean(axis=0), compute_uv=False)[-1]
    if extent == 0.0 or thinness <= 1e-12 * extent:  # all points on one line
        raise InvalidPolygonError(f"{name} has zero area")
    if extent < MIN_EXTENT_MM:
        raise InvalidPolygonError(
            f"{name} spans {extent:.3g} mm, less than {MIN_EXTENT_MM:g} mm: check the units"
        )
    crossing = _segments_cross(arr)
    if crossing is not None:
        i, j = crossing
        raise InvalidPolygonError(f"{name} is self-intersecting (edges {i} and {j} cross or touch)")
    area = polygon_area(arr)
    if abs(area) <= 1e-12 * extent * extent:
        raise InvalidPolygonError(f"{name} has zero area")
    if area < 0:
        arr = arr[::-1].copy()
    return arr


def max_radius(polygon: FloatArray, origin: FloatArray) -> float:
    """Largest vertex distance from ``origin`` (mm): the half-width R of the configuration domain."""
    return float(np.sqrt(((polygon - origin) ** 2).sum(axis=1)).max())


def _convex_hull(polygon: FloatArray) -> FloatArray:
    """Andrew's monotone chain; counter-clockwise hull vertices."""
    pts = np.unique(polygon, axis=0)
    if len(pts) < 3:
        return pts

    def half(points: FloatArray) -> list[FloatArray]:
        chain: list[FloatArray] = []
        for p in points:
            while len(chain) >= 2:
                o, a = chain[-2], chain[-1]
                if (a[0] - o[0]) * (p[1] - o[1]) - (a[1] - o[1]) * (p[0] - o[0]) > 0:
                    break
                chain.pop()
            chain.append(p)
        return chain

    lower = half(pts)
    upper = half(pts[::-1])
    return np.array(lower[:-1] + upper[:-1])


def min_width(polygon: FloatArray) -> float:
    """Smallest caliper width of the polygon (mm): its thinnest extent over all directions."""
    hull = _convex_hull(polygon)
    edges = np.roll(hull, -1, axis=0) - hull
    lengths = np.hypot(edges[:, 0], edges[:, 1])
    normals = np.stack([-edges[:, 1], edges[:, 0]], axis=1) / lengths[:, None]
    proj = hull @ normals.T  # [vertex, edge]
    return float((proj.max(axis=0) - proj.min(axis=0)).min())


@dataclass(frozen=True)
class CanonicalFrame:
    """The object frame (origin at the area centroid) and its canonical rotation (SPEC §1).

    ``alpha`` is the angle of the canonical x-axis in the input frame, so that
    ``p_input = centroid + R(alpha) p_canonical``. ``scale_mm`` is l = sqrt(area).
    """

    centroid: FloatArray
    alpha: float
    area: float

    @property
    def scale_mm(self) -> float:
        return math.sqrt(self.area)


ISOTROPY_TOLERANCE = 0.02  # relative gap of the two principal second moments below which no axis stands out
HARMONIC_ORDERS = range(3, 41)  # up to 40 teeth; finer patterns are discs to the gripper


def _harmonic_axis(p: FloatArray) -> float:
    """A direction for a shape whose second moments are (nearly) equal in every direction: squares,
    regular polygons, gears. The boundary moment of the order k that stands out most,
    B_k = integral of z^k ds with z = x + i y about the centroid, turns by k phi when the shape turns by
    phi, so alpha = arg(B_k) / k turns with the shape (modulo its symmetry 2 pi / k); a disc has no
    such order and keeps alpha = 0."""
    closed = np.vstack([p, p[:1]])
    ds = np.hypot(*np.diff(closed, axis=0).T)
    mid = 0.5 * (closed[:-1] + closed[1:])
    z = mid[:, 0] + 1j * mid[:, 1]
    r = np.abs(z)
    orders = np.array(list(HARMONIC_ORDERS))
    moments = np.array([np.sum(z**k * ds) for k in orders])
    strengths = np.abs(moments) / np.array([np.sum(r**k * ds) for k in orders])
    # the fundamental order, not a multiple of it (a 5-point star is as strong at 15, 20, 35): alpha
    # from order k is only defined modulo 2 pi / k
    clear = np.flatnonzero((strengths >= 0.5 * strengths.max()) & (strengths >= 1e-3))  # weaker: noise
    if len(clear) == 0:
        return 0.0
    k = clear[0]
    return math.atan2(moments[k].imag, moments[k].real) / int(orders[k])


def canonical_frame(polygon: FloatArray) -> CanonicalFrame:
    """Centroid, principal axis (second moments, sign by the third moment) and area of a polygon.

    The moments are exact polygon integrals (Green's theorem over the edges), not point averages, so
    the frame does not depend on how densely the outline is sampled. When the two principal moments
    differ by less than ``ISOTROPY_TOLERANCE`` (a square, a hexagon, a gear) the principal axis is
    rounding noise; the axis is then the shape's dominant angular harmonic (``_harmonic_axis``).
    """
    area = polygon_area(polygon)
    c = polygon_centroid(polygon)
    p = polygon - c
    x, y = p[:, 0], p[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cr = x * yn - xn * y
    sxx = (cr * (x * x + x * xn + xn * xn)).sum() / 12.0
    syy = (cr * (y * y + y * yn + yn * yn)).sum() / 12.0
    sxy = (cr * (x * yn + 2 * x * y + 2 * xn * yn + xn * y)).sum() / 24.0
    if math.hypot(sxx - syy, 2.0 * sxy) <= ISOTROPY_TOLERANCE * abs(sxx + syy):
        alpha = math.remainder(_harmonic_axis(p), 2 * math.pi)
        return CanonicalFrame(centroid=c, alpha=alpha, area=abs(area))
    alpha = 0.5 * math.atan2(2.0 * sxy, sxx - syy)
    # third moment along the axis fixes the sign: the heavier tail points to +x
    u = p @ np.array([math.cos(alpha), math.sin(alpha)])
    un = np.roll(u, -1)
    m3 = (cr * (u**3 + u**2 * un + u * un**2 + un**3)).sum() / 20.0
    if m3 < 0:
        alpha += math.pi
    alpha = math.remainder(alpha, 2 * math.pi)
    return CanonicalFrame(centroid=c, alpha=alpha, area=abs(area))


def resample_outline(polygon: FloatArray, n: int) -> FloatArray:
    """``n`` points evenly spaced by arc length along the closed outline (mm)."""
    closed = np.vstack([polygon, polygon[:1]])
    seg = np.hypot(*np.diff(closed, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.linspace(0.0, s[-1], n, endpoint=False)
    return np.stack([np.interp(t, s, closed[:, 0]), np.interp(t, s, closed[:, 1])], axis=1)


@dataclass(frozen=True)
class Symmetry:
    """Symmetries of a silhouette about its centroid.

    ``rotation_order`` k: the outline maps onto itself under rotation by 2 pi / k (1: none; a polygonal
    disc reports the largest k tested). ``mirror_angle``: direction (rad, object frame) of one mirror
    axis through the centroid, or None; the others follow from the rotations.
    """

    rotation_order: int
    mirror_angle: float | None


def symmetry(polygon: FloatArray, rel_tol: float = 0.01, max_order: int = 12) -> Symmetry:
    """Detect rotational and mirror symmetry of a polygon in the object frame (origin at its centroid).

    A transform counts as a symmetry when the symmetric Hausdorff distance between the outline and its
    image is at most ``rel_tol * sqrt(area)``: photos never give exact symmetry, and the caging
    families only need "the same grasp up to what the grid resolves".
    """
    from scipy.spatial import cKDTree

    tol = rel_tol * math.sqrt(abs(polygon_area(polygon)))
    dense = resample_outline(polygon, 2048)
    probe = dense[::4]
    tree = cKDTree(dense)

    def maps_onto_itself(matrix: FloatArray) -> bool:
        image = probe @ matrix.T
        # most transforms tried are not symmetries, and a few points already show it: a sixteenth of
        # them first (a point's distance does not depend on what it is queried with)
        if tree.query(image[::16], distance_upper_bound=tol)[0].max() > tol:
            return False
        return bool(tree.query(image, distance_upper_bound=tol)[0].max() <= tol)

    order = 1
    for k in range(max_order, 1, -1):
        if maps_onto_itself(rotation(2 * math.pi / k)):
            order = k
            break

    radius = np.hypot(probe[:, 0], probe[:, 1])
    phi = np.arctan2(probe[:, 1], probe[:, 0])
    is_peak = (radius >= np.roll(radius, 1)) & (radius >= np.roll(radius, -1))
    peaks = np.argsort(-np.where(is_peak, radius, -np.inf))[:12]
    peaks = peaks[is_peak[peaks]]
    candidates = [canonical_frame(polygon).alpha]
    candidates.append(candidates[0] + math.pi / 2)
    for a in range(len(peaks)):
        for b in range(a, len(peaks)):
            i, j = peaks[a], peaks[b]
            if abs(radius[i] - radius[j]) <= tol:
                mid = 0.5 * (phi[i] + phi[j])
                candidates += [mid, mid + math.pi / 2]
    for beta in candidates:
        c, s = math.cos(2 * beta), math.sin(2 * beta)
        if maps_onto_itself(np.array([[c, s], [s, -c]])):
            return Symmetry(order, math.remainder(beta, math.pi))
    return Symmetry(order, None)


def thinnest_part(polygon: FloatArray, area_fraction: float = 0.05, pixels: int = 256) -> float:
    """Width (mm) of the polygon's thin parts: bars, blades, handles, arms.

    The largest width w such that the morphological opening by a disc of diameter w keeps all but
    ``area_fraction`` of the area: the parts narrower than w make up at most that fraction. A bar or a
    handle is thin over its length and is found; a tapering corner is thin only at its tip, holds
    little area, and does not count (the plain "smallest width of the medial axis" would be zero for
    every corner). Computed on the polygon rasterised with ``pixels`` across its larger extent, by
    bisection on w, each step an exact distance transform (``distance_transform.opening_area``).
    """
    import cv2

    lo = polygon.min(axis=0)
    size = float(np.ptp(polygon, axis=0).max())
    scale = (pixels - 1) / size
    shape = (np.ptp(polygon, axis=0) * scale).astype(int) + 8
    mask = np.zeros((int(shape[1]), int(shape[0])), dtype=np.uint8)
    vertices = np.round((polygon - lo) * scale * 16).astype(np.int32) + 4 * 16
    cv2.fillPoly(mask, [vertices.reshape(-1, 1, 2)], 1, lineType=cv2.LINE_8, shift=4)
    inside = mask > 0
    depth2 = squared_distances(~inside)
    area = float(np.count_nonzero(inside))
    low, high = 0.0, math.sqrt(float(depth2.max()))
    for _ in range(12):
        mid = 0.5 * (low + high)
        if opening_area(inside, depth2, mid * mid) / area >= 1.0 - area_fraction:
            low = mid
        else:
            high = mid
    return 2.0 * low / scale
