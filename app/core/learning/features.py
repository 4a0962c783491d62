"""Feature x and label y of a view, and the frames they live in (SPEC §6).

Frames. A view's silhouette comes in some input frame (image-aligned: x = u s, y = -v s). Its canonical
frame has the origin at the area centroid and the principal axis on +x (``geometry.canonical_frame``):
``p_input = centroid + R(alpha) p_canonical``. Feature and label are both taken in the canonical frame,
so that they do not depend on where and how the object lies in the image. A configuration placed on the
canonical polygon, p_g = R(theta_c) p_canonical + (x, y), is the configuration
p_g = R(theta_c - alpha) (p_input - centroid) + (x, y) of the input polygon: x and y are unchanged,
theta_input = theta_canonical - alpha (``section_to_input``).

Feature x (length ``m_x``): the radial extent rho(phi_j) / l of the canonical polygon, phi_j = 2 pi j /
m_x, rho the outermost boundary crossing of the ray from the centroid (what g sees at x = y = 0) and
l = sqrt(area). Rays that miss the polygon (a centroid outside a C shape, looking away) give 0.

Label y (length 5 + ``m_y``): the primary caging section (in the canonical frame) in the scaled plane

    (u, v) = (x / l, THETA_SCALE * theta),  THETA_SCALE = 1/2,

as (x0 / l, theta0, du, dv, y0 / l, r_1 .. r_my): the stable grasp in the section's plane, the offset
of the section's centre, the plane y = y0 of the section (SPEC §6 leaves y0 out, but a gripper pose needs
it: it is 0 only for objects symmetric about their canonical axis), then the radii of the section around
its centre (u_c, v_c) = (x0 / l + du, THETA_SCALE theta0 + dv) at the angles psi_j = 2 pi j / m_y of the
scaled plane. The centre is the section's area centroid when that lies inside it, else X0 itself
(du = dv = 0). SPEC §6 takes the radii around X0; X0 often sits near the edge of its section (the basin's
deepest point need not be central in the y0 plane), and rays from there see almost nothing of the far
side: on the built-in knowledge base that lost up to 93 % of a section (encoding IoU 0.067 on an L
bracket; mean 0.891, min 0.067 over 96 caged views), against mean 0.920, min 0.557 about the centroid,
for two more numbers per label. Why THETA_SCALE 1/2: a turn by theta moves a boundary point
at the typical distance l / 2 from the centroid by about theta l / 2, so x / l and theta / 2 are
displacements of comparable size; on the golden shapes the sections' theta extent is a median 2.2
times their x / l extent, so the scaled sections are about round and the uniform angles resolve them
evenly. Any positive scale is an affine map of the (x / l, theta) plane, so it changes no IoU; it
only changes where the m_y samples fall (and how a squared loss on r weighs x against theta).

The encoding is exact (up to the m_y-gon's chords) for a section that is star-shaped about its centre,
and an approximation otherwise, documented here and measured by the knowledge base (each view stores the
IoU of decode(encode) with the exact section):

* r_j is the *outermost* crossing of the ray with the piece's outer ring, so a non-star-shaped piece is
  replaced by its radial hull about the centre (an over-estimate; holes are filled);
* only the piece containing (x0, theta0) is encoded (the largest one when none contains it): the other
  pieces of a multi-piece section are dropped (an under-estimate);
* a view without a cage has no label: ``encode_caging`` returns None and the knowledge base flags it
  (it is not a regression target).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from app.core.caging import CageStatus, CagingResult, Section
from app.core.geometry import (
    CanonicalFrame,
    FloatArray,
    as_polygon,
    canonical_frame,
    polygon_area,
    polygon_centroid,
    rotation,
)
from app.errors import InvalidInputError

__all__ = [
    "DEFAULT_M_X",
    "DEFAULT_M_Y",
    "THETA_SCALE",
    "canonical_polygon",
    "decode_label",
    "encode_caging",
    "encode_label",
    "feature_x",
    "label_centre",
    "label_radii",
    "radial_extent",
    "section_to_input",
]

DEFAULT_M_X = 24
DEFAULT_M_Y = 16
THETA_SCALE = 0.5  # v = THETA_SCALE * theta in the label's scaled plane (see the module docstring)
LABEL_HEAD = 5  # x0 / l, theta0, du, dv, y0 / l: the numbers before the radii


def _check_count(value: int, name: str, minimum: int = 3) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise InvalidInputError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _check_scale(scale_mm: float) -> float:
    if not (isinstance(scale_mm, int | float | np.floating) and math.isfinite(scale_mm) and scale_mm > 0):
        raise InvalidInputError(f"scale_mm (l = sqrt(area)) must be a finite number > 0, got {scale_mm!r}")
    return float(scale_mm)


def ray_angles(m: int) -> FloatArray:
    """phi_j = 2 pi j / m, j = 0 .. m - 1 (rad), starting on +x."""
    angles: FloatArray = 2.0 * math.pi * np.arange(m, dtype=np.float64) / m
    return angles


def radial_extent(ring: FloatArray, angles: FloatArray, centre: ArrayLike = (0.0, 0.0)) -> FloatArray:
    """Outermost crossing distance of each ray from ``centre`` with the closed ring.

    Parameters
    ----------
    ring : (N, 2) float64
        Closed ring (no repeated closing vertex), any orientation, in any plane and unit.
    angles : (M,) float64, rad
        Ray directions.
    centre : (2,)
        Ray origin, same unit as ``ring``.

    Returns
    -------
    (M,) float64, the unit of ``ring``: the largest t >= 0 with centre + t (cos a, sin a) on the ring,
    0 for a ray that misses it.
    """
    c = np.asarray(centre, dtype=np.float64)
    a = ring - c
    e = np.roll(ring, -1, axis=0) - ring
    d = np.stack([np.cos(angles), np.sin(angles)], axis=1)  # (M, 2)
    # c + t d = ring_i + s e_i  <=>  t = (a x e) / (d x e), s = (a x d) / (d x e)
    denom = d[:, 0, None] * e[None, :, 1] - d[:, 1, None] * e[None, :, 0]  # (M, N)
    a_cross_e = a[:, 0] * e[:, 1] - a[:, 1] * e[:, 0]  # (N,)
    a_cross_d = a[None, :, 0] * d[:, 1, None] - a[None, :, 1] * d[:, 0, None]  # (M, N)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = a_cross_e[None, :] / denom
        s = a_cross_d / denom
    # a ray through a vertex meets both of its edges at s = 1 and s = 0, up to rounding: a little slack
    # keeps it from slipping between them (the ray ends of a decoded label are such vertices)
    slack = 1e-9
    hit = (denom != 0.0) & (s >= -slack) & (s <= 1.0 + slack) & (t >= 0.0)
    extent: FloatArray = np.where(hit, t, 0.0).max(axis=1)
    return extent


def canonical_polygon(points: ArrayLike) -> tuple[FloatArray, CanonicalFrame]:
    """The polygon in its canonical frame, and the frame.

    Returns ``(polygon_canonical, frame)`` with polygon_canonical (N, 2) float64 mm, counter-clockwise,
    p_canonical = R(-alpha) (p_input - centroid).
    """
    polygon = as_polygon(points)
    frame = canonical_frame(polygon)
    canonical: FloatArray = (polygon - frame.centroid) @ rotation(-frame.alpha).T
    return canonical, frame


def feature_x(points: ArrayLike, m_x: int = DEFAULT_M_X) -> FloatArray:
    """Feature x of a view: rho(phi_j) / l in the canonical frame (SPEC §6).

    Parameters
    ----------
    points : (N, 2) array-like, mm
        The silhouette in any frame (it is moved to its canonical frame here).
    m_x : int
        Number of ray angles, phi_j = 2 pi j / m_x.

    Returns
    -------
    (m_x,) float64, dimensionless.
    """
    m_x = _check_count(m_x, "m_x")
    canonical, frame = canonical_polygon(points)
    rho = radial_extent(canonical, ray_angles(m_x))
    x: FloatArray = rho / frame.scale_mm
    return x


def _inside(ring: FloatArray, point: FloatArray) -> bool:
    """Even-odd point-in-polygon test."""
    x, y = ring[:, 0], ring[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    crosses = (y > point[1]) != (yn > point[1])
    with np.errstate(divide="ignore", invalid="ignore"):
        at = x + (point[1] - y) * (xn - x) / (yn - y)
    return bool(np.count_nonzero(crosses & (point[0] < at)) % 2)


def _outer_ring(section: Section | ArrayLike, centre: FloatArray) -> FloatArray:
    """The ring to encode, (K, 2) [x mm, theta rad]: the piece containing ``centre``, else the largest."""
    if isinstance(section, Section):
        if not section.pieces:
            raise InvalidInputError("the section has no pieces: there is nothing to encode")
        for piece in section.pieces:
            if _inside(piece.exterior, centre):
                return piece.exterior
        return section.pieces[0].exterior  # pieces are sorted by area, largest first
    ring = np.asarray(section, dtype=np.float64)
    if ring.ndim != 2 or ring.shape[1] != 2 or len(ring) < 3 or not np.isfinite(ring).all():
        raise InvalidInputError(f"the section polygon must be a finite (K >= 3, 2) array, got {ring.shape}")
    return ring


def encode_label(
    section: Section | ArrayLike,
    scale_mm: float,
    centre: tuple[float, float],
    m_y: int = DEFAULT_M_Y,
    y0_mm: float = 0.0,
) -> FloatArray:
    """Label y of a caging section (SPEC §6, centred radii: module docstring):
    (x0 / l, theta0, du, dv, y0 / l, r_1 .. r_my).

    Parameters
    ----------
    section : Section or (K, 2) array-like [x mm, theta rad]
        The primary section in the canonical frame (theta unwrapped about theta0), or one outer ring.
        See the module docstring for what is kept of several pieces, holes and non-star shapes.
    scale_mm : float
        l = sqrt(area) of the silhouette.
    centre : (x0 mm, theta0 rad)
        The stable grasp X0 of the section (its y0 is the section's plane).
    m_y : int
        Number of radii.
    y0_mm : float
        The y of the section's plane (of X0).

    Returns
    -------
    (5 + m_y,) float64: x0 / l, theta0 (rad), the centre's offset (du, dv) from X0 in the scaled plane
    (x / l, THETA_SCALE theta), y0 / l, and r_j >= 0 at psi_j = 2 pi j / m_y about the centre.
    """
    m_y = _check_count(m_y, "m_y")
    scale = _check_scale(scale_mm)
    x0, theta0 = (float(v) for v in centre)
    if not (math.isfinite(x0) and math.isfinite(theta0)):
        raise InvalidInputError(f"centre must be finite (x0 mm, theta0 rad), got {centre!r}")
    if not math.isfinite(y0_mm):
        raise InvalidInputError(f"y0_mm must be finite, got {y0_mm!r}")
    ring = _outer_ring(section, np.array([x0, theta0]))
    scaled = np.stack([ring[:, 0] / scale, THETA_SCALE * ring[:, 1]], axis=1)
    stable = np.array([x0 / scale, THETA_SCALE * theta0])
    centroid = polygon_centroid(scaled) if abs(polygon_area(scaled)) > 0 else stable
    middle = centroid if _inside(scaled, centroid) else stable
    radii = radial_extent(scaled, ray_angles(m_y), middle)
    return np.concatenate([[x0 / scale, theta0], middle - stable, [y0_mm / scale], radii])


def encode_caging(result: CagingResult, m_y: int = DEFAULT_M_Y) -> FloatArray | None:
    """``encode_label`` of a caging result's primary section; None when there is no cage.

    The label is in the frame the result was computed in: pass a canonical polygon to ``caging_set``
    (``canonical_polygon``) to get the canonical label of SPEC §6.
    """
    if result.status is not CageStatus.CAGED or result.section is None or result.primary is None:
        return None
    x0, y0, theta0 = result.primary.X0
    return encode_label(result.section, result.scale_mm, (x0, theta0), m_y, y0_mm=y0)


def _check_label(y: ArrayLike) -> FloatArray:
    label = np.asarray(y, dtype=np.float64)
    if label.ndim != 1 or len(label) < LABEL_HEAD + 3 or not np.isfinite(label).all():
        raise InvalidInputError(
            f"y must be a finite (5 + m_y,) label with m_y >= 3, got shape {label.shape}"
            + ("" if label.ndim != 1 or len(label) < LABEL_HEAD + 3 else " with non-finite values")
        )
    return label


def label_centre(y: ArrayLike, scale_mm: float) -> tuple[float, float]:
    """(x0 mm, theta0 rad) of a label."""
    label = _check_label(y)
    return float(label[0]) * _check_scale(scale_mm), float(label[1])


def label_y0(y: ArrayLike, scale_mm: float) -> float:
    """y0 mm of a label: the plane of its section."""
    return float(_check_label(y)[4]) * _check_scale(scale_mm)


def label_radii(y: ArrayLike) -> FloatArray:
    """(m_y,) radii of a label, clipped at 0 (a regression may predict negative ones)."""
    radii: FloatArray = np.maximum(_check_label(y)[LABEL_HEAD:], 0.0)
    return radii


def decode_label(y: ArrayLike, scale_mm: float) -> FloatArray:
    """The section polygon of a label: (m_y, 2) float64 [x mm, theta rad], in the label's frame.

    The vertices are the ray ends (u_c + r_j cos psi_j, v_c + r_j sin psi_j) of the scaled plane about
    the centre (u_c, v_c) = (x0 / l + du, THETA_SCALE theta0 + dv), mapped back by x = l u,
    theta = v / THETA_SCALE. Negative radii are clipped to 0; with all radii 0 the polygon degenerates
    to the centre.
    """
    label = _check_label(y)
    scale = _check_scale(scale_mm)
    radii = np.maximum(label[LABEL_HEAD:], 0.0)
    psi = ray_angles(len(radii))
    u = label[0] + label[2] + radii * np.cos(psi)
    v = THETA_SCALE * label[1] + label[3] + radii * np.sin(psi)
    return np.stack([scale * u, v / THETA_SCALE], axis=1)


def section_to_input(polygon_canonical: ArrayLike, alpha: float) -> FloatArray:
    """A section polygon [x mm, theta rad] from the canonical frame to the input (image) frame.

    theta_input = theta_canonical - alpha (since p_input = R(alpha) p_canonical), x unchanged; the
    polygon is shifted by a whole number of turns so that its mean theta lies in [-pi, pi) (it is not
    wrapped vertex by vertex, which would tear it).
    """
    poly = np.asarray(polygon_canonical, dtype=np.float64)
    if poly.ndim != 2 or poly.shape[1] != 2:
        raise InvalidInputError(f"the section polygon must have shape (K, 2), got {poly.shape}")
    if not math.isfinite(alpha):
        raise InvalidInputError(f"alpha must be finite, got {alpha!r}")
    theta = poly[:, 1] - alpha
    mean = float(theta.mean()) if len(theta) else 0.0
    turns = math.floor((mean + math.pi) / (2 * math.pi))
    return np.stack([poly[:, 0], theta - 2 * math.pi * turns], axis=1)
