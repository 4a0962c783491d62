"""Exact squared Euclidean distance transforms of pixel masks, and the opening they give.

Meijster, Roerdink & Hesselink, "A general algorithm for computing distance transforms in linear
time" (2000): a pass along each row, then the lower envelope of parabolas along each column, all in
integers. Integer squared distances compare with a squared radius without rounding; OpenCV's precise
transform returns float32 distances a few ulps off the correctly rounded ones, by amounts that
depend on how each pixel's minimum was reached, and costs several times more on the small masks the
geometry rasterises.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

__all__ = ["opening_area", "squared_distances"]


@numba.njit(cache=True, nogil=True)
def squared_distances(feature: NDArray[np.bool_]) -> NDArray[np.int64]:
    """Per pixel, the squared distance (px^2) to the nearest ``feature`` pixel.

    Without any feature pixel every value is at least (h + w)^2.
    """
    h, w = feature.shape
    out = np.empty((h, w), dtype=np.int64)
    _squared_distances_into(feature, out)
    return out


@numba.njit(cache=True, nogil=True)
def _squared_distances_into(feature: NDArray[np.bool_], out: NDArray[np.int64]) -> None:
    h, w = feature.shape
    far = h + w
    # phase 1: distance along each column to the column's nearest feature pixel, swept a row at a
    # time so that every access is contiguous
    for j in range(w):
        out[0, j] = 0 if feature[0, j] else far
    for i in range(1, h):
        for j in range(w):
            out[i, j] = 0 if feature[i, j] else out[i - 1, j] + 1
    for i in range(h - 2, -1, -1):
        for j in range(w):
            below = out[i + 1, j] + 1
            if below < out[i, j]:
                out[i, j] = below
    # phase 2: along each row, the lower envelope of the parabolas (u - k)^2 + out[k]^2
    g2 = np.empty(w, dtype=np.int64)
    s = np.empty(w, dtype=np.int64)  # the envelope's parabolas, by their column
    t = np.empty(w, dtype=np.int64)  # the first column where each one is lowest
    for i in range(h):
        row = out[i]
        for k in range(w):
            g2[k] = row[k] * row[k]
        q = 0
        s[0] = 0
        t[0] = 0
        for u in range(1, w):
            gu = g2[u]
            while q >= 0:
                d0 = t[q] - s[q]
                d1 = t[q] - u
                if d0 * d0 + g2[s[q]] <= d1 * d1 + gu:
                    break
                q -= 1
            if q < 0:
                q = 0
                s[0] = u
            else:
                k = s[q]
                # the first column at which parabola u is strictly lower than parabola k; the
                # quotient of integers below 2^53 is far enough from the next integer for the float
                # floor to be exact, and a float division is much cheaper than an integer one
                start = 1 + math.floor((u * u - k * k + gu - g2[k]) / (2.0 * (u - k)))
                if start < w:
                    q += 1
                    s[q] = u
                    t[q] = start
        for u in range(w - 1, -1, -1):
            d = u - s[q]
            row[u] = d * d + g2[s[q]]
            if u == t[q]:
                q -= 1


@numba.njit(cache=True, nogil=True)
def opening_area(inside: NDArray[np.bool_], depth2: NDArray[np.int64], radius2: float) -> int:
    """Pixels of ``inside`` covered by its opening with a disc of squared radius ``radius2``.

    ``depth2`` is ``squared_distances(~inside)``. The opening is the union of the discs that fit:
    the discs centred at the pixels at least the radius deep, so a pixel is covered when one of those
    centres is within the radius of it. Only the centres' bounding box grown by the radius can be
    covered, so the distance transform runs on that box alone.
    """
    h, w = inside.shape
    i0, i1, j0, j1 = h, -1, w, -1
    for i in range(h):
        for j in range(w):
            if inside[i, j] and depth2[i, j] >= radius2:
                i0 = min(i0, i)
                i1 = max(i1, i)
                j0 = min(j0, j)
                j1 = max(j1, j)
    if i1 < 0:
        return 0
    reach = math.ceil(math.sqrt(radius2))
    i0, i1 = max(i0 - reach, 0), min(i1 + reach, h - 1)
    j0, j1 = max(j0 - reach, 0), min(j1 + reach, w - 1)
    centre = np.empty((i1 - i0 + 1, j1 - j0 + 1), dtype=np.bool_)
    for i in range(i0, i1 + 1):
        for j in range(j0, j1 + 1):
            centre[i - i0, j - j0] = inside[i, j] and depth2[i, j] >= radius2
    reach2 = np.empty(centre.shape, dtype=np.int64)
    _squared_distances_into(centre, reach2)
    covered = 0
    for i in range(i0, i1 + 1):
        for j in range(j0, j1 + 1):
            if inside[i, j] and reach2[i - i0, j - j0] <= radius2:
                covered += 1
    return covered
