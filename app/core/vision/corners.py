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
from dataclasses import dataclass
from functools import cache

import numpy as np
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


@dataclass(frozen=True)
class _Side:
    centre: FloatArray
    direction: FloatArray  # unit, along the ring
    first: int  # the fitted stretch: ring indices
    last: int

    @property
    def normal(self) -> FloatArray:
        return np.array([-self.direction[1], self.direction[0]])


def _split_vertices(ring_px: FloatArray) -> NDArray[np.int64]:
    """Indices into ``ring_px`` of its Douglas-Peucker vertices, in ring order."""
    import cv2

    pts = np.ascontiguousarray(ring_px, dtype=np.float32)
    approx = cv2.approxPolyDP(pts.reshape(-1, 1, 2), SPLIT_EPS_PX, True).reshape(-1, 2)
    # approxPolyDP returns a subset of its input's points, bit for bit: match them as 64-bit keys
    keys = pts.view(np.int64).ravel()
    return np.flatnonzero(np.isin(keys, np.ascontiguousarray(approx).view(np.int64).ravel()))


def _straight_sides(
    ring_px: FloatArray, arc: FloatArray, bounds: NDArray[np.int64], reach: float
) -> list[_Side]:
    """The split's edges that are straight beyond ``reach`` of their ends, as fitted lines in ring
    order. Edge k runs from ring point ``bounds[k]`` to ``bounds[k + 1]`` (``bounds`` starts at 0 and
    ends at K, the first point again); ``arc`` (K + 1,) is the arc length at each point."""
    n = len(ring_px)
    length = np.diff(arc[bounds])
    edge = np.searchsorted(bounds, np.arange(n), side="right") - 1
    along = arc[:n] - arc[bounds[edge]]
    usable = length - 2 * reach >= MIN_SIDE_PX
    inner = np.flatnonzero(usable[edge] & (along >= reach) & (along <= length[edge] - reach))
    if len(inner) == 0:
        return []
    e, pts = edge[inner], ring_px[inner]
    m = len(length)
    count = np.bincount(e, minlength=m).astype(np.float64)
    safe = np.maximum(count, 1.0)
    centre = np.stack([np.bincount(e, pts[:, 0], m), np.bincount(e, pts[:, 1], m)], axis=1) / safe[:, None]
    d = pts - centre[e]
    sxx, syy = np.bincount(e, d[:, 0] ** 2, m), np.bincount(e, d[:, 1] ** 2, m)
    sxy = np.bincount(e, d[:, 0] * d[:, 1], m)
    angle = 0.5 * np.arctan2(2 * sxy, sxx - syy)  # the total-least-squares direction
    direction = np.stack([np.cos(angle), np.sin(angle)], axis=1)
    chord = ring_px[bounds[1:] % n] - ring_px[bounds[:-1]]
    direction[np.einsum("ij,ij->i", direction, chord) < 0] *= -1
    residual = np.zeros(m)
    np.maximum.at(residual, e, np.abs(d[:, 0] * direction[e, 1] - d[:, 1] * direction[e, 0]))
    first = np.full(m, n)
    last = np.full(m, -1)
    np.minimum.at(first, e, inner)
    np.maximum.at(last, e, inner)
    straight = (count >= 5) & (residual <= STRAIGHT_PX)
    return [_Side(centre[k], direction[k], int(first[k]), int(last[k])) for k in np.flatnonzero(straight)]


def edge_blur_px(
    edge_field: NDArray[np.floating], points_px: FloatArray, normals: FloatArray
) -> float | None:
    """The Gaussian sigma (px) of a straight edge in ``edge_field``, from its profile at the outline.

    A step blurred by sigma rises by erf(h / (sigma sqrt 2)) of its height over +-h. The profile is read
    at +-0.5 px and +-3 px along each point's normal; sigma solves that ratio for the median point.
    None when the field shows no edge there or one sharper than the reading can resolve.
    """
    from scipy.ndimage import map_coordinates
    from scipy.optimize import brentq
    from scipy.special import erf

    # only the window the readings reach: the field is the whole image
    h, w = edge_field.shape
    u0, v0 = np.maximum(np.floor(points_px.min(axis=0)).astype(int) - 4, 0)
    u1, v1 = np.minimum(np.ceil(points_px.max(axis=0)).astype(int) + 5, [w, h])
    field = np.asarray(edge_field[v0:v1, u0:u1], dtype=np.float64)
    origin = np.array([u0, v0], dtype=np.float64)

    offsets = np.array([3.0, -3.0, 0.5, -0.5])
    q = (points_px[None, :, :] + offsets[:, None, None] * normals[None, :, :] - origin).reshape(-1, 2)
    reading = map_coordinates(field, [q[:, 1], q[:, 0]], order=1, mode="nearest").reshape(4, -1)
    height, rise = np.abs(reading[0] - reading[1]), np.abs(reading[2] - reading[3])
    ok = height > 0
    if not ok.any():
        return None
    ratio = float(np.median(rise[ok] / height[ok]))

    def excess(sigma: float) -> float:
        return float(erf(0.5 / (sigma * math.sqrt(2))) / erf(3.0 / (sigma * math.sqrt(2)))) - ratio

    lo, hi = 0.05, 10.0
    if not excess(hi) < 0 < excess(lo):
        return None
    return float(brentq(excess, lo, hi, xtol=1e-4))


def _distance_to_polyline(point: FloatArray, polyline: FloatArray) -> float:
    start, step = polyline[:-1], np.diff(polyline, axis=0)
    squared = np.maximum(np.einsum("ij,ij->i", step, step), 1e-300)
    t = np.clip(np.einsum("ij,ij->i", point - start, step) / squared, 0.0, 1.0)
    return float(np.min(np.linalg.norm(start + t[:, None] * step - point, axis=1)))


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
    sides = _straight_sides(ring_px, arc, bounds, MIN_REACH_PX)
    if len(sides) < 2:
        return given
    fitted = [np.arange(side.first, side.last + 1) for side in sides]
    sigma = edge_blur_px(
        edge_field,
        ring_px[np.concatenate(fitted)],
        np.concatenate(
            [np.broadcast_to(side.normal, (len(i), 2)) for i, side in zip(fitted, sides, strict=True)]
        ),
    )
    if sigma is None:
        return given
    reach = max(MIN_REACH_PX, 3.0 * sigma)
    if reach > MIN_REACH_PX:
        sides = _straight_sides(ring_px, arc, bounds, reach)
    turns, retreats = _retreat_table()
    drop = np.zeros(n, dtype=bool)
    corners: dict[int, FloatArray] = {}  # ring index the corner takes the place of -> corner
    for j, a in enumerate(sides):
        b = sides[(j + 1) % len(sides)]
        cross = a.direction[0] * b.direction[1] - a.direction[1] * b.direction[0]
        turn = math.atan2(cross, a.direction @ b.direction)
        if not math.radians(MIN_TURN_DEG) <= abs(turn) <= math.radians(MAX_TURN_DEG):
            continue
        # the rounded stretch between the two fitted ones (it wraps past the ring's start after the
        # last side)
        gap = np.arange(a.last + 1, b.first + (n if b.first <= a.last else 0)) % n
        # the intersection a.centre + t a.direction = b.centre + u b.direction, by Cramer's rule
        r = b.centre - a.centre
        t = (r[0] * b.direction[1] - r[1] * b.direction[0]) / cross
        u = (r[0] * a.direction[1] - r[1] * a.direction[0]) / cross
        corner = a.centre + t * a.direction
        if t < a.direction @ (ring_px[a.last] - a.centre) or u > b.direction @ (ring_px[b.first] - b.centre):
            continue  # the sides meet behind their own fitted stretches: not this corner
        pts = ring_px[gap]
        on_a = np.abs((pts - a.centre) @ a.normal) <= STRAIGHT_PX
        on_b = np.abs((pts - b.centre) @ b.normal) <= STRAIGHT_PX
        if not np.all(on_a | on_b | (np.linalg.norm(pts - corner, axis=1) <= reach)):
            continue  # rounded further than the blur reaches
        retreat = _distance_to_polyline(corner, ring_px[np.r_[a.last, gap, b.first]])
        if retreat > RETREAT_SLACK * float(np.interp(abs(turn), turns, retreats)) * sigma + RETREAT_SLACK_PX:
            continue  # rounder than a sharp corner under this blur: a real fillet
        if len(gap) == 0 or drop[gap].any():
            continue
        drop[gap] = True
        corners[int(gap[0])] = corner
    if not corners:
        return given
    keep = ~drop
    before = np.cumsum(keep) - keep  # kept points ahead of each ring index
    at = sorted(corners)
    restored: FloatArray = np.insert(ring_px[keep], before[at], np.array([corners[i] for i in at]), axis=0)
    return restored
