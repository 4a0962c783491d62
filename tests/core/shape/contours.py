"""Contours for the shape-context tests: hypothesis strategies and the MPEG-7 loader."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from hypothesis import strategies as st
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

MPEG7_DIR = Path(__file__).resolve().parents[3] / ".." / "shared" / "data" / "mpeg7"


def star_shaped(radii: list[float], phase: float = 0.0) -> FloatArray:
    """A star-shaped polygon: vertex k at radius radii[k], angle phase + 2 pi (k + o_k) / K.

    The fixed irregular offsets o_k (|o_k| <= 0.3, so the angles still increase) keep even equal
    radii from making a regular polygon: no symmetry, and no family of point pairs sitting exactly
    on a histogram bin edge (regular shapes are tested on their own, with their own tolerance).
    """
    k = np.arange(len(radii))
    a = phase + 2 * math.pi * (k + 0.3 * np.sin(1.9 * k + 0.4)) / len(radii)
    r = np.asarray(radii)
    return np.stack([r * np.cos(a), r * np.sin(a)], axis=1)


# generic shapes: radii far enough apart to be a genuine outline (not a near-circle whose every
# point looks alike)
random_contours = st.lists(st.floats(0.35, 1.0), min_size=5, max_size=14).map(star_shaped)


# no symmetry at all: its reflection is not a rotation of it
ASYMMETRIC_L = np.array([[0, 0], [40, 0], [40, 10], [10, 10], [10, 30], [0, 30]], dtype=float)


def rotate(points: FloatArray, theta: float) -> FloatArray:
    c, s = math.cos(theta), math.sin(theta)
    out: FloatArray = points @ np.array([[c, s], [-s, c]])
    return out


def mpeg7_contour(name: str) -> FloatArray:
    """Outer contour of ``MPEG7_DIR/png/<name>.png`` in px, y up (cv2.findContours, no approximation)."""
    import cv2

    img = cv2.imread(str(MPEG7_DIR / "png" / f"{name}.png"), cv2.IMREAD_GRAYSCALE)
    assert img is not None, name
    mask = np.pad((img > 127).astype(np.uint8), 2)  # silhouettes touching the border stay closed
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    c = max(contours, key=cv2.contourArea)[:, 0, :].astype(np.float64)
    return np.stack([c[:, 0], -c[:, 1]], axis=1)
