"""Canonical test shapes, in mm, counter-clockwise. Expectations derived from them live in the tests."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def square(side: float = 40.0) -> FloatArray:
    h = side / 2
    return np.array([[-h, -h], [h, -h], [h, h], [-h, h]])


def rectangle(width: float = 60.0, height: float = 30.0) -> FloatArray:
    w, h = width / 2, height / 2
    return np.array([[-w, -h], [w, -h], [w, h], [-w, h]])


def regular_polygon(n: int, circumradius: float, phase: float = 0.0) -> FloatArray:
    a = phase + 2 * math.pi * np.arange(n) / n
    return np.stack([circumradius * np.cos(a), circumradius * np.sin(a)], axis=1)


def triangle(side: float = 50.0) -> FloatArray:
    """Equilateral, centroid at the origin."""
    return regular_polygon(3, side / math.sqrt(3), math.pi / 2)


def hexagon(across_flats: float = 30.0) -> FloatArray:
    return regular_polygon(6, across_flats / math.sqrt(3))


def disc(radius: float = 20.0, n: int = 720) -> FloatArray:
    return regular_polygon(n, radius)


def ellipse(major: float = 60.0, minor: float = 35.0, n: int = 360) -> FloatArray:
    a = 2 * math.pi * np.arange(n) / n
    return np.stack([major / 2 * np.cos(a), minor / 2 * np.sin(a)], axis=1)


def l_shape(size: float = 50.0, bar: float = 15.0) -> FloatArray:
    return np.array([[0, 0], [size, 0], [size, bar], [bar, bar], [bar, size], [0, size]], dtype=float)


def star(points: int = 5, outer: float = 30.0, inner: float = 12.0) -> FloatArray:
    a = math.pi / 2 + math.pi * np.arange(2 * points) / points
    r = np.where(np.arange(2 * points) % 2 == 0, outer, inner)
    return np.stack([r * np.cos(a), r * np.sin(a)], axis=1)


def knife(length: float = 200.0, blade: float = 20.0, handle: float = 24.0) -> FloatArray:
    """A long thin blade with a slightly thicker handle: no robust cage (SPEC §3)."""
    return np.array(
        [
            [0, -handle / 2],
            [70, -handle / 2],
            [75, -blade / 2],
            [length, 0],
            [75, blade / 2],
            [70, handle / 2],
            [0, handle / 2],
        ],
        dtype=float,
    )


GOLDEN: dict[str, Callable[[], FloatArray]] = {
    "square": square,
    "rectangle": rectangle,
    "triangle": triangle,
    "hexagon": hexagon,
    "ellipse": ellipse,
    "l_shape": l_shape,
    "star": star,
}

# Degenerate inputs every polygon consumer must refuse, with the reason the message must mention.
INVALID = {
    "too few points": [[0, 0], [1, 0]],
    "collinear (zero area)": [[0, 0], [1, 0], [2, 0]],
    "bow tie (self-intersecting)": [[0, 0], [10, 10], [10, 0], [0, 10]],
    "NaN": [[0, 0], [10, 0], [float("nan"), 10]],
    "not pairs": [[0, 0, 0], [1, 0, 0], [0, 1, 0]],
}
