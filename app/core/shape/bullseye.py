"""The MPEG-7 CE-Shape-1 bull's-eye score (Latecki, Lakamper & Eckhardt, CVPR 2000)."""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from app.errors import InvalidInputError

__all__ = ["bullseye"]


def bullseye(distances: ArrayLike, labels: Sequence[str]) -> float:
    """Bull's-eye retrieval rate, percent.

    Every shape queries all shapes, itself included; among the 2 x (class size) nearest, the
    shapes of the query's class are counted. The score is the total count divided by the largest
    possible total, sum over queries of their class size (class size x N for equal classes, 20 x
    1400 on the full MPEG-7 set).

    Parameters
    ----------
    distances : (N, N) float
        distances[i, j]: dissimilarity of shape j to query i (row = query); need not be symmetric.
        NaN is refused; +inf is allowed (never retrieved before a finite distance).
    labels : sequence of N str
        Class of each shape.

    Returns
    -------
    float in [0, 100]

    Notes
    -----
    Ties are broken by index (a stable sort), so the result is deterministic; the query itself
    competes like any other shape (it is usually first at distance 0).
    """
    d = np.asarray(distances, dtype=np.float64)
    if d.ndim != 2 or d.shape[0] != d.shape[1] or d.shape[0] == 0:
        raise InvalidInputError(f"distances must be a non-empty square (N, N) array, got shape {d.shape}")
    if np.isnan(d).any():
        raise InvalidInputError("distances has NaN entries")
    names = [str(x) for x in labels]
    if len(names) != d.shape[0]:
        raise InvalidInputError(
            f"labels must have one entry per row of distances ({d.shape[0]}), got {len(names)}"
        )
    sizes = Counter(names)
    classes = np.array(names, dtype=object)
    hits = 0
    possible = 0
    for i, label in enumerate(names):
        k = sizes[label]
        top = np.argsort(d[i], kind="stable")[: 2 * k]
        hits += int(np.count_nonzero(classes[top] == label))
        possible += k
    return 100.0 * hits / possible
