"""Corners that the imaging blur rounded off, restored as the meeting point of their straight sides.

A sub-pixel outline follows the half-contrast level of a blurred image. Along a straight edge that
level sits on the true edge, but at a corner it cuts inside: at the apex of a 120 degree corner only a
third of the blur kernel covers the object, so the half level retreats inwards (0.45 sigma of the
blur, 0.77 sigma at 90 degrees), and the contour rounds the corner over the blur's reach. A hexagonal
bolt head 80 px across loses a tenth of its caging depth to this (SPEC §3: the basin depth is set by
how far the corners reach), and the caging set's IoU against the true polygon's falls from 0.99 to
0.87.

The fix is metrology's classic one: fit straight lines to the sides away from the corner and take
their intersection. It is applied only where the outline says the corner is sharp up to the blur:

- both sides straight to a fraction of a pixel over a long stretch, turning by a real corner's angle;
- every point of the rounded stretch within the blur's reach (3 sigma) of the intersection;
- the intersection no further from the outline than a sharp corner's retreat under this image's blur,
  with sigma measured from the edge's own slope along the straight sides.

A corner rounded more than that (a real fillet, a curve) is left as seen: a fillet of radius 2 px at
sigma 0.7 px is kept, a sharp corner is restored to 0.1 px.
"""

from __future__ import annotations

import math
from functools import cache

import numpy as np
from numba import njit
from numpy.typing import NDArray

from app.core.geometry import FloatArray
from app.errors import InvalidInputError

__all__ = ["edge_blur_px", "restore_corners", "sharp_corner_retreat"]

#: Douglas-Peucker tolerance (px) that splits the outline into candidate sides; it only proposes
#: sides, the straightness test below decides
SPLIT_EPS_PX = 0.75
#: the blur's reach is 3 sigma, never taken below this (px)
MIN_REACH_PX = 2.0
#: a side must be straight over at least this much outline beyond the corners' reach (px). With
#: STRAIGHT_PX this makes an arc of radius r look straight only if 8^2 / (12 r) <= 0.15, r >= 36 px,
#: whose split turns by at most sqrt(8 * 0.75 / 36) = 24 degrees: below MIN_TURN_DEG, so no arc of a
#: curved outline is mistaken for a corner
MIN_SIDE_PX = 8.0
#: largest distance (px) of a side's points from its fitted line; the synthetic renders' noise gives
#: 0.05, a noisier photo simply keeps its rounded corners
STRAIGHT_PX = 0.15
#: smallest turn between two sides (degrees) treated as a corner; flatter corners lose little
MIN_TURN_DEG = 30.0
#: sharpest turn (degrees): a spike's blur reaches along its sides too far for the rule to hold
MAX_TURN_DEG = 150.0
#: how much more than a sharp corner's retreat the outline may show, relative and absolute (px): the
#: field is a colour distance, not exactly the coverage, and the contour tracer interpolates linearly
RETREAT_SLACK = 1.25
RETREAT_SLACK_PX = 0.1


def sharp_corner_retreat(turn_rad: float) -> float:
    """How far (in blur sigmas) the half level of a Gaussian-blurred sharp corner sits inside its apex,
    for a corner whose outline turns by ``turn_rad`` (interior angle pi - |turn|).

    At a point d along the bisector, the blurred coverage of a wedge of interior angle phi is the
    bivariate normal probability of lying inside both sides: Phi2(h, h; rho) with h = d sin(phi / 2),
    rho = -cos(phi), which Owen's T gives as Phi(h) - 2 T(h, cot(phi / 2)). A concave corner bulges
    out by the same amount (its complement is the convex wedge).
    """
    from scipy.optimize import brentq
    from scipy.special import ndtr, owens_t

    phi = math.pi - abs(turn_rad)
    if not 0 < phi < math.pi:
        raise InvalidInputError(
            f"turn_rad must lie strictly between -pi and pi and not be 0, got {turn_rad!r}"
        )
    half = 0.5 * phi
    cot = math.cos(half) / math.sin(half)

    def coverage_minus_half(d: float) -> float:
        h = d * math.sin(half)
        return float(ndtr(h) - 2 * owens_t(h, cot)) - 0.5

    return float(brentq(coverage_minus_half, 0.0, 20.0 / math.sin(half), xtol=1e-9))


@cache
def _retreat_table() -> tuple[FloatArray, FloatArray]:
    turns = np.radians(np.arange(MIN_TURN_DEG, MAX_TURN_DEG + 0.5, 1.0))
    return turns, np.array([sharp_corner_retreat(float(t)) for t in turns])


def _split_vertices(ring_px: FloatArray) -> NDArray[np.int64]:
    """Indices into ``ring_px`` of its Douglas-Peucker vertices, in ring order."""
    import cv2

    pts = np.ascontiguousarray(ring_px, dtype=np.float32)
    approx = cv2.approxPolyDP(pts.reshape(-1, 1, 2), SPLIT_EPS_PX, True).reshape(-1, 2)
    # approxPolyDP returns a subset of its input's points, bit for bit: match them as 64-bit keys
    keys = pts.view(np.int64).ravel()
    return np.flatnonzero(np.isin(keys, np.ascontiguousarray(approx).view(np.int64).ravel()))


@njit(cache=True, nogil=True, error_model="numpy")
def _fit_sides(
    ring_px: FloatArray, arc: FloatArray, bounds: NDArray[np.int64], reach: float
) -> tuple[
    NDArray[np.bool_], FloatArray, FloatArray, NDArray[np.int64], NDArray[np.int64]
]:  # pragma: no cover - compiled
    """Per edge of the split: whether it is straight beyond ``reach`` of its ends, its fitted line
    (centre, unit direction along the ring) and the first and last ring index it was fitted to."""
    m = len(bounds) - 1
    n = len(ring_px)
    straight = np.zeros(m, dtype=np.bool_)
    centres = np.zeros((m, 2))
    directions = np.zeros((m, 2))
    firsts = np.zeros(m, dtype=np.int64)
    lasts = np.zeros(m, dtype=np.int64)
    for k in range(m):
        s0, s1 = arc[bounds[k]], arc[bounds[k + 1]]
        if (s1 - s0) - 2 * reach < MIN_SIDE_PX:
            continue
        first, last, count = -1, -1, 0
        sx = sy = 0.0
        for i in range(bounds[k], bounds[k + 1]):
            if s0 + reach <= arc[i] <= s1 - reach:
                if first < 0:
                    first = i
                last = i
                count += 1
                sx += ring_px[i, 0]
                sy += ring_px[i, 1]
        if count < 5:
            continue
        cx, cy = sx / count, sy / count
        sxx = syy = sxy = 0.0
        for i in range(first, last + 1):
            dx, dy = ring_px[i, 0] - cx, ring_px[i, 1] - cy
            sxx += dx * dx
            syy += dy * dy
            sxy += dx * dy
        angle = 0.5 * math.atan2(2 * sxy, sxx - syy)  # the total-least-squares direction
        ux, uy = math.cos(angle), math.sin(angle)
        a, b = bounds[k], bounds[k + 1] % n
        if ux * (ring_px[b, 0] - ring_px[a, 0]) + uy * (ring_px[b, 1] - ring_px[a, 1]) < 0:
            ux, uy = -ux, -uy
        residual = 0.0
        for i in range(first, last + 1):
            residual = max(residual, abs((ring_px[i, 0] - cx) * uy - (ring_px[i, 1] - cy) * ux))
        if residual > STRAIGHT_PX:
            continue
        straight[k] = True
        centres[k, 0], centres[k, 1] = cx, cy
        directions[k, 0], directions[k, 1] = ux, uy
        firsts[k], lasts[k] = first, last
    return straight, centres, directions, firsts, lasts


def _straight_sides(
    ring_px: FloatArray, arc: FloatArray, bounds: NDArray[np.int64], reach: float
) -> tuple[FloatArray, FloatArray, NDArray[np.int64], NDArray[np.int64]]:
    """The split's edges that are straight beyond ``reach`` of their ends, in ring order: their fitted
    lines (centres, unit directions along the ring) and the first and last ring index fitted. Edge k
    runs from ring point ``bounds[k]`` to ``bounds[k + 1]`` (``bounds`` starts at 0 and ends at K, the
    first point again); ``arc`` (K + 1,) is the arc length at each point."""
    straight, centres, directions, firsts, lasts = _fit_sides(ring_px, arc, bounds, reach)
    return centres[straight], directions[straight], firsts[straight], lasts[straight]


@njit(cache=True, nogil=True, error_model="numpy")
def _profile_ratios(
    field: NDArray[np.float32], points_px: FloatArray, normals: FloatArray
) -> FloatArray:  # pragma: no cover - compiled
    """Per point: the field's rise over +-0.5 px along the normal over its rise over +-3 px (NaN where
    the latter is 0). Bilinear readings, coordinates clamped to the image."""
    h, w = field.shape
    offsets = (3.0, -3.0, 0.5, -0.5)
    out = np.empty(len(points_px))
    reading = np.empty(4)
    for i in range(len(points_px)):
        for k in range(4):
            u = min(max(points_px[i, 0] + offsets[k] * normals[i, 0], 0.0), w - 1.0)
            v = min(max(points_px[i, 1] + offsets[k] * normals[i, 1], 0.0), h - 1.0)
            c0, r0 = min(int(u), w - 2), min(int(v), h - 2)
            fu, fv = u - c0, v - r0
            top = field[r0, c0] * (1 - fu) + field[r0, c0 + 1] * fu
            bottom = field[r0 + 1, c0] * (1 - fu) + field[r0 + 1, c0 + 1] * fu
            reading[k] = top * (1 - fv) + bottom * fv
        height = abs(reading[0] - reading[1])
        out[i] = abs(reading[2] - reading[3]) / height if height > 0 else np.nan
    return out


def edge_blur_px(
    edge_field: NDArray[np.floating], points_px: FloatArray, normals: FloatArray
) -> float | None:
    """The Gaussian sigma (px) of a straight edge in ``edge_field``, from its profile at the outline.

    A step blurred by sigma rises by erf(h / (sigma sqrt 2)) of its height over +-h. The profile is read
    at +-0.5 px and +-3 px along each point's normal; sigma solves that ratio for the median point.
    None when the field shows no edge there, or a ratio no Gaussian blur gives.
    """
    from scipy.special import erfinv

    field = np.asarray(edge_field, dtype=np.float32)
    if min(field.shape) < 2:
        return None
    points = np.ascontiguousarray(points_px, dtype=np.float64)
    ratios = _profile_ratios(field, points, np.ascontiguousarray(normals, dtype=np.float64))
    ratios = ratios[np.isfinite(ratios)]
    if len(ratios) == 0:
        return None
    ratio = float(np.median(ratios))
    # from sigma -> 0 (ratio 1) to sigma -> infinity (1/6); the fixed point converges in a few steps
    if not 1 / 6 < ratio < 1:
        return None
    sigma = 0.5 / (math.sqrt(2) * float(erfinv(ratio)))
    for _ in range(50):
        updated = 0.5 / (math.sqrt(2) * float(erfinv(ratio * math.erf(3.0 / (sigma * math.sqrt(2))))))
        if abs(updated - sigma) < 1e-6:
            break
        sigma = updated
    return sigma


@njit(cache=True, nogil=True, error_model="numpy")
def _corners_between(
    ring_px: FloatArray,
    centres: FloatArray,
    directions: FloatArray,
    firsts: NDArray[np.int64],
    lasts: NDArray[np.int64],
    reach: float,
    sigma: float,
    turns: FloatArray,
    retreats: FloatArray,
) -> tuple[NDArray[np.bool_], FloatArray, NDArray[np.int64], NDArray[np.int64]]:  # pragma: no cover
    """For each side j and the next, whether their corner qualifies (module docstring), the corner,
    and the unwrapped ring indices [start, stop) of the rounded stretch it replaces."""
    n, count = len(ring_px), len(centres)
    ok = np.zeros(count, dtype=np.bool_)
    corners = np.zeros((count, 2))
    starts = np.zeros(count, dtype=np.int64)
    stops = np.zeros(count, dtype=np.int64)
    lo, hi = math.radians(MIN_TURN_DEG), math.radians(MAX_TURN_DEG)
    for j in range(count):
        k = (j + 1) % count
        ax, ay, bx, by = directions[j, 0], directions[j, 1], directions[k, 0], directions[k, 1]
        cross = ax * by - ay * bx
        turn = math.atan2(cross, ax * bx + ay * by)
        if not lo <= abs(turn) <= hi:
            continue
        # the rounded stretch between the two fitted ones (it wraps past the ring's start after the
        # last side)
        start = lasts[j] + 1
        stop = firsts[k] + (n if firsts[k] <= lasts[j] else 0)
        if stop <= start:
            continue
        # the intersection a + t da = b + u db, by Cramer's rule
        rx, ry = centres[k, 0] - centres[j, 0], centres[k, 1] - centres[j, 1]
        t = (rx * by - ry * bx) / cross
        u = (rx * ay - ry * ax) / cross
        cx, cy = centres[j, 0] + t * ax, centres[j, 1] + t * ay
        end_a = ax * (ring_px[lasts[j], 0] - centres[j, 0]) + ay * (ring_px[lasts[j], 1] - centres[j, 1])
        start_b = bx * (ring_px[firsts[k], 0] - centres[k, 0]) + by * (ring_px[firsts[k], 1] - centres[k, 1])
        if t < end_a or u > start_b:
            continue  # the sides meet behind their own fitted stretches: not this corner
        rounded_within_reach = True
        for i in range(start, stop):
            px, py = ring_px[i % n, 0], ring_px[i % n, 1]
            off_a = abs(-ay * (px - centres[j, 0]) + ax * (py - centres[j, 1]))
            off_b = abs(-by * (px - centres[k, 0]) + bx * (py - centres[k, 1]))
            if min(off_a, off_b) > STRAIGHT_PX and math.hypot(px - cx, py - cy) > reach:
                rounded_within_reach = False
                break
        if not rounded_within_reach:
            continue
        # how far the outline, from the last fitted point to the next side's first, is from the corner
        retreat = math.inf
        for i in range(start - 1, stop):
            x0, y0 = ring_px[i % n, 0], ring_px[i % n, 1]
            dx, dy = ring_px[(i + 1) % n, 0] - x0, ring_px[(i + 1) % n, 1] - y0
            squared = dx * dx + dy * dy
            f = 0.0 if squared == 0 else min(max(((cx - x0) * dx + (cy - y0) * dy) / squared, 0.0), 1.0)
            retreat = min(retreat, math.hypot(x0 + f * dx - cx, y0 + f * dy - cy))
        if retreat > RETREAT_SLACK * np.interp(abs(turn), turns, retreats) * sigma + RETREAT_SLACK_PX:
            continue  # rounder than a sharp corner under this blur: a real fillet
        ok[j] = True
        corners[j, 0], corners[j, 1] = cx, cy
        starts[j], stops[j] = start, stop
    return ok, corners, starts, stops


def restore_corners(ring_px: FloatArray, edge_field: NDArray[np.floating]) -> FloatArray:
    """The closed outline (K, 2) px with each blur-rounded corner replaced by its sides' intersection.

    Parameters
    ----------
    ring_px : (K, 2) float64, px [u, v]
        A dense closed sub-pixel outline of ``edge_field`` (a contour tracer's output, first point not
        repeated).
    edge_field : (H, W) float
        The image the outline was traced in (object high), for the blur's sigma.

    Returns
    -------
    (K', 2) float64, px: ``ring_px`` itself where no corner qualifies.
    """
    ring_px = np.asarray(ring_px, dtype=np.float64)
    n = len(ring_px)
    vertices = _split_vertices(ring_px)
    if len(vertices) < 3:
        return ring_px
    given = ring_px
    # start the ring at a split vertex, so that every edge is one run of indices
    ring_px = np.roll(ring_px, -int(vertices[0]), axis=0)
    bounds = np.append(vertices - vertices[0], n)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.roll(ring_px, -1, axis=0) - ring_px, axis=1))])
    centres, directions, firsts, lasts = _straight_sides(ring_px, arc, bounds, MIN_REACH_PX)
    if len(centres) < 2:
        return given
    fitted = np.concatenate([np.arange(f, z + 1) for f, z in zip(firsts, lasts, strict=True)])
    side = np.repeat(np.arange(len(centres)), lasts - firsts + 1)
    normals = np.stack([-directions[:, 1], directions[:, 0]], axis=1)
    sigma = edge_blur_px(edge_field, ring_px[fitted], normals[side])
    if sigma is None:
        return given
    reach = max(MIN_REACH_PX, 3.0 * sigma)
    if reach > MIN_REACH_PX:
        centres, directions, firsts, lasts = _straight_sides(ring_px, arc, bounds, reach)
        if len(centres) < 2:
            return given
    turns, retreats = _retreat_table()
    ok, found, starts, stops = _corners_between(
        ring_px, centres, directions, firsts, lasts, reach, sigma, turns, retreats
    )
    if not ok.any():
        return given
    # the rounded stretches lie between consecutive sides, so they never overlap
    drop = np.zeros(n, dtype=bool)
    for j in np.flatnonzero(ok):
        drop[np.arange(starts[j], stops[j]) % n] = True
    keep = ~drop
    before = np.cumsum(keep) - keep  # kept points ahead of each ring index
    at = starts[ok] % n  # where each corner takes the place of its stretch
    order = np.argsort(at)
    restored: FloatArray = np.insert(ring_px[keep], before[at[order]], found[ok][order], axis=0)
    return restored
