"""The caging paper's shape similarity Sv (Eq. 10-11, SPEC §5) and its map to Eq. 9 weights."""

from __future__ import annotations

import math
from typing import overload

import numpy as np
from numpy.typing import NDArray

from app.core.shape.matching import ShapeMatch
from app.errors import InvalidInputError

FloatArray = NDArray[np.float64]

__all__ = ["similarity", "similarity_weight"]


def similarity(m: ShapeMatch, d_thd: float) -> float:
    """Sv = 1/2 (1 + s_v - d_p / d_thd) - n_left / (3 n_samp)  (Eq. 11).

    Parameters
    ----------
    m : ShapeMatch
        Supplies d_p (``distance``), s_v (``mean_cosine``, Eq. 10), n_left and n_samp.
    d_thd : float
        Distance threshold, > 0: the d_p at which the distance term cancels the cosine's 1/2 (a
        stored hyperparameter of the model).

    Returns
    -------
    float
        1 for identical shapes (d_p = 0, s_v = 1, n_left = 0); decreasing in d_p and n_left, and
        unbounded below (a d_p far beyond d_thd gives a negative Sv).
    """
    if (
        isinstance(d_thd, bool)
        or not isinstance(d_thd, int | float)
        or not math.isfinite(d_thd)
        or d_thd <= 0
    ):
        raise InvalidInputError(f"d_thd must be a finite number > 0, got {d_thd!r}")
    if m.n_samp <= 0:
        raise InvalidInputError(f"m.n_samp must be positive, got {m.n_samp}")
    return 0.5 * (1.0 + m.mean_cosine - m.distance / d_thd) - m.n_left / (3.0 * m.n_samp)


@overload
def similarity_weight(sv: float, gamma: float) -> float: ...
@overload
def similarity_weight(sv: FloatArray, gamma: float) -> FloatArray: ...
def similarity_weight(sv: float | FloatArray, gamma: float) -> float | FloatArray:
    """Weight w = clip(Sv, 0, 1) ** gamma for the zero-shot combination (Eq. 9, SPEC §6).

    Non-negative and non-decreasing in Sv: a shape no more similar than Sv = 0 gets no weight,
    an identical one weight 1; gamma > 0 sharpens (> 1) or flattens (< 1) the preference.

    Parameters
    ----------
    sv : float or (N,) float64
        Similarities (Eq. 11); NaN is refused.
    gamma : float
        Exponent, finite and > 0.

    Returns
    -------
    float or (N,) float64 in [0, 1], matching the type of ``sv``.
    """
    if (
        isinstance(gamma, bool)
        or not isinstance(gamma, int | float)
        or not math.isfinite(gamma)
        or gamma <= 0
    ):
        raise InvalidInputError(f"gamma must be a finite number > 0, got {gamma!r}")
    arr = np.asarray(sv, dtype=np.float64)
    if np.isnan(arr).any():
        raise InvalidInputError("sv has NaN values")
    w = np.clip(arr, 0.0, 1.0) ** gamma
    if arr.ndim == 0:
        return float(w)
    out: FloatArray = w
    return out
