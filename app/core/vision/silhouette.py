"""From a segmentation to the object's silhouette polygon in mm (SPEC §1).

Image pixels: u right, v down, pixel centres at integer coordinates. The object frame's axes are the
gripper's at theta = 0: x = u mm_per_px, y = -v mm_per_px (the v axis points down, y up), so the
polygon's orientation flips and is made counter-clockwise again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from app.core.geometry import FloatArray, as_polygon, canonical_frame, polygon_area, polygon_centroid
from app.core.vision.corners import restore_corners
from app.core.vision.segment import Segmentation, mask_edge_field, select_object
from app.errors import InvalidInputError

__all__ = ["Silhouette", "mask_outline", "px_to_mm", "silhouette"]

DEFAULT_AREA_TOLERANCE = 1e-3


def px_to_mm(points_px: FloatArray, mm_per_px: float) -> FloatArray:
    """(N, 2) [u, v] px -> (N, 2) [x, y] mm in the gripper-aligned frame (y up)."""
    out: FloatArray = np.stack([points_px[:, 0] * mm_per_px, -points_px[:, 1] * mm_per_px], axis=1)
    return out


@dataclass(frozen=True)
class Silhouette:
    """The object's outline: ``contour_px`` (K, 2) [u, v] sub-pixel, ``polygon_mm`` (K, 2) [x, y] mm,
    counter-clockwise, in the frame x = u s, y = -v s (origin at the image's pixel (0, 0)).

    ``alpha_rad``: the canonical x-axis in the gripper-aligned frame (SPEC §1); ``centroid_px`` the
    area centroid in pixels; ``scale_mm`` l = sqrt(area).
    """

    contour_px: FloatArray = field(repr=False)
    polygon_mm: FloatArray = field(repr=False)
    mm_per_px: float
    area_px: float
    centroid_px: tuple[float, float]
    alpha_rad: float
    bbox_px: tuple[int, int, int, int]
    image_size: tuple[int, int]

    @property
    def area_mm2(self) -> float:
        return self.area_px * self.mm_per_px**2

    @property
    def area_fraction(self) -> float:
        w, h = self.image_size
        return self.area_px / (w * h)

    @property
    def scale_mm(self) -> float:
        return math.sqrt(self.area_mm2)


def _outer_contour(field_: NDArray[np.float32], level: float, bbox: tuple[int, int, int, int]) -> FloatArray:
    """The outer ``level`` crossing of ``field_`` around the object's bounding box, in image px."""
    import contourpy

    h, w = field_.shape
    x, y, bw, bh = bbox
    x0, y0 = max(0, x - 4), max(0, y - 4)
    x1, y1 = min(w, x + bw + 4), min(h, y + bh + 4)
    crop = np.pad(field_[y0:y1, x0:x1], 1)  # closes contours that reach the crop's edge
    # 2-D float64 coordinates and values, which contourpy works in: given 1-D coordinates and a float32
    # field it converts them itself, at 0.66 against 0.20 ms for a 210 x 180 crop (the same contour)
    us, vs = np.meshgrid(
        np.arange(x0 - 1, x1 + 1, dtype=np.float64), np.arange(y0 - 1, y1 + 1, dtype=np.float64)
    )
    gen = contourpy.contour_generator(us, vs, crop.astype(np.float64), line_type="Separate")
    lines = gen.lines(level)
    if not lines:
        raise InvalidInputError("the segmentation has no outline")
    # holes are filled, so the outer contour is the one enclosing the most area
    best = max(lines, key=lambda line: abs(polygon_area(np.asarray(line, dtype=np.float64))))
    ring = np.asarray(best, dtype=np.float64)
    # np.allclose's test on the two points, without its 0.1 ms of array machinery
    if all(abs(a - b) <= 1e-8 + 1e-5 * abs(b) for a, b in zip(ring[0], ring[-1], strict=True)):
        ring = ring[:-1]
    return ring


def _simplify(ring: FloatArray, area_tolerance: float) -> FloatArray:
    """Douglas-Peucker with the largest epsilon (<= 1 px) keeping the relative area error bounded."""
    import cv2

    area = abs(polygon_area(ring))
    pts = ring.astype(np.float32).reshape(-1, 1, 2)
    best = ring
    lo, hi = 0.0, 1.0
    for _ in range(10):
        eps = 0.5 * (lo + hi)
        approx = cv2.approxPolyDP(pts, eps, True).reshape(-1, 2).astype(np.float64)
        if len(approx) >= 3 and abs(abs(polygon_area(approx)) - area) <= area_tolerance * area:
            best, lo = approx, eps
        else:
            hi = eps
    return best


def silhouette(
    seg: Segmentation, mm_per_px: float = 1.0, *, area_tolerance: float = DEFAULT_AREA_TOLERANCE
) -> Silhouette:
    """The sub-pixel outline of a segmentation, its blur-rounded corners restored (``restore_corners``),
    simplified within ``area_tolerance`` (relative)."""
    if not (math.isfinite(mm_per_px) and mm_per_px > 0):
        raise InvalidInputError(f"mm_per_px must be a number > 0, got {mm_per_px!r}")
    ring = _outer_contour(seg.edge_field, seg.edge_level, seg.bbox_px)
    ring = _simplify(restore_corners(ring, seg.edge_field), area_tolerance)
    contour_px = as_polygon(ring, name="contour")
    polygon_mm = as_polygon(px_to_mm(contour_px, mm_per_px), name="silhouette")
    cu, cv = polygon_centroid(contour_px)
    h, w = seg.mask.shape
    return Silhouette(
        contour_px=contour_px,
        polygon_mm=polygon_mm,
        mm_per_px=float(mm_per_px),
        area_px=abs(polygon_area(contour_px)),
        centroid_px=(float(cu), float(cv)),
        alpha_rad=canonical_frame(polygon_mm).alpha,
        bbox_px=seg.bbox_px,
        image_size=(w, h),
    )


def mask_outline(mask: NDArray[np.bool_], *, area_tolerance: float = DEFAULT_AREA_TOLERANCE) -> FloatArray:
    """The outline (K, 2) [u, v] px of the largest object in a binary silhouette image, holes filled.

    For silhouette collections (MPEG-7 CE-Shape-1 and the like) rather than photos: the largest
    component is the shape, smaller ones are specks, and a shape cut by the frame is closed along the
    frame's edge (the image is padded with background) instead of being refused as ``segment`` would.
    """
    mask = np.asarray(mask, dtype=bool)
    if mask.ndim != 2:
        raise InvalidInputError(f"mask must be a 2-D array, got shape {mask.shape}")
    pad = 2
    padded = np.pad(mask, pad)
    obj = select_object(padded, comparable_ratio=math.inf)
    field_, level = mask_edge_field(obj)
    rows, cols = np.flatnonzero(obj.any(axis=1)), np.flatnonzero(obj.any(axis=0))
    bbox = (int(cols[0]), int(rows[0]), int(cols[-1] - cols[0] + 1), int(rows[-1] - rows[0] + 1))
    ring = _simplify(_outer_contour(field_, level, bbox), area_tolerance)
    outline: FloatArray = ring - pad
    return outline
