"""The validation suite's shapes: the golden reference shapes and a few deliberately concave ones.

``GOLDEN``: the 11 public reference shapes (``../shared/reference/caging``, copied in
``tests/golden/reference_caging/shapes``), rebuilt from their descriptions to the reference's 6
decimals (a test checks them against the files), so that an installed package can validate itself.
``CONCAVE``: shapes whose concavities put pins into pockets (the regime issue 8 asks to report): the
tests' 50 x 50 L of 15 mm bars, a U with a deep and one with a shallow slot, a cross and an E.
Every polygon is (N, 2) float64 mm, in its source frame (``caging_set`` moves it to its centroid).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from importlib import resources

import numpy as np

from app.core.geometry import FloatArray

__all__ = ["CONCAVE", "GOLDEN", "validation_shapes"]


def _arr(points: Sequence[Sequence[float]]) -> FloatArray:
    rounded = np.round(np.asarray(points, dtype=np.float64), 6)
    return np.asarray(rounded + 0.0, dtype=np.float64)  # + 0.0: no -0.0


def _ellipse(major: float, minor: float, n: int) -> FloatArray:
    a = 2 * math.pi * np.arange(n) / n
    return _arr(np.stack([major / 2 * np.cos(a), minor / 2 * np.sin(a)], axis=1).tolist())


def _star(points: int, outer: float, inner: float) -> FloatArray:
    a = math.pi / 2 + math.pi * np.arange(2 * points) / points
    r = np.where(np.arange(2 * points) % 2 == 0, outer, inner)
    return _arr(np.stack([r * np.cos(a), r * np.sin(a)], axis=1).tolist())


def _mug_top() -> FloatArray:
    """Circle r = 40 (64 samples) with a 25 x 12 handle: the package's example file, which is the
    reference shape itself."""
    doc = json.loads((resources.files("app") / "examples" / "mug_top.json").read_text(encoding="utf-8"))
    return _arr(doc["points"])


# cup side view: the D-shaped handle's samples as the reference gives them (its arc is not a plain
# circle sampled evenly, so it is kept as data)
_CUP_SIDE = [
    [20.0, 0.0], [20.849144, 10.189726], [22.291987, 10.384294], [24.386263, 10.861193],
    [26.419036, 11.522409], [28.370728, 12.361575], [30.222545, 13.370608], [31.956652, 14.539791],
    [33.556349, 15.857864], [35.00623, 17.312134], [36.292331, 18.888595], [37.402268, 20.572065],
    [38.32535, 22.346331], [39.052687, 24.194306], [39.577276, 26.098194], [39.894064, 28.039657],
    [40.0, 30.0], [39.894064, 31.960343], [39.577276, 33.901806], [39.052687, 35.805694],
    [38.32535, 37.653669], [37.402268, 39.427935], [36.292331, 41.111405], [35.00623, 42.687866],
    [33.556349, 44.142136], [31.956652, 45.460209], [30.222545, 46.629392], [28.370728, 47.638425],
    [26.419036, 48.477591], [24.386263, 49.138807], [24.100327, 49.203919], [25.0, 60.0],
    [-25.0, 60.0], [-20.0, 0.0],
]  # fmt: skip

# a plus of 15 mm bars, 60 across; an E of 12 mm bars with 12 mm gaps
_CROSS = [
    (-30, -7.5), (-7.5, -7.5), (-7.5, -30), (7.5, -30), (7.5, -7.5), (30, -7.5), (30, 7.5), (7.5, 7.5),
    (7.5, 30), (-7.5, 30), (-7.5, 7.5), (-30, 7.5),
]  # fmt: skip
_E_SHAPE = [
    (0, 0), (50, 0), (50, 12), (15, 12), (15, 24), (40, 24), (40, 36), (15, 36), (15, 48), (50, 48),
    (50, 60), (0, 60),
]  # fmt: skip

_S3 = math.sqrt(3.0)

GOLDEN: dict[str, FloatArray] = {
    "L_connector": _arr([(0, 0), (60, 0), (60, 20), (20, 20), (20, 40), (0, 40)]),
    "cup_side": _arr(_CUP_SIDE),
    "ellipse_mouse": _ellipse(60.0, 35.0, 64),
    "hexagon": _arr(
        [(10 * _S3 * math.cos(k * math.pi / 3), 10 * _S3 * math.sin(k * math.pi / 3)) for k in range(6)]
    ),
    "knife": _arr(
        [(0, -12.5), (0, -10), (115, -10), (150, 10), (0, 10), (0, 12.5), (-90, 12.5), (-90, -12.5)]
    ),
    "mug_top": _mug_top(),
    "piston": _arr([(7.5, -40), (7.5, 0), (25, 0), (25, 45), (-25, 45), (-25, 0), (-7.5, 0), (-7.5, -40)]),
    "rectangle": _arr([(30, -15), (30, 15), (-30, 15), (-30, -15)]),
    "square": _arr([(20, -20), (20, 20), (-20, 20), (-20, -20)]),
    "star5": _star(5, 30.0, 12.0),
    "triangle": _arr([(-25, 0), (25, 0), (0, 25 * _S3)]),
}

CONCAVE: dict[str, FloatArray] = {
    "l_shape_15": _arr([(0, 0), (50, 0), (50, 15), (15, 15), (15, 50), (0, 50)]),
    "u_deep_slot": _arr([(0, 0), (60, 0), (60, 50), (40, 50), (40, 15), (20, 15), (20, 50), (0, 50)]),
    "u_shallow_slot": _arr([(0, 0), (60, 0), (60, 50), (45, 50), (45, 35), (15, 35), (15, 50), (0, 50)]),
    "cross": _arr(_CROSS),
    "e_shape": _arr(_E_SHAPE),
}


def validation_shapes() -> dict[str, FloatArray]:
    """The golden and the concave shapes, golden first."""
    return {**GOLDEN, **CONCAVE}
