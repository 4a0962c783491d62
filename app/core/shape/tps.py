"""Regularised thin-plate splines in the plane (Bookstein 1989; Belongie, Malik & Puzicha 2002).

The kernel is Belongie's U(r) = r^2 log r^2 (twice Bookstein's r^2 log r), so the regularisation
lambda and the bending energy are on Belongie's scale. The (m + 3)-square system is solved by a
small compiled Gaussian elimination: for m ~ 90 it takes 84 us against 62 us for single-threaded
LAPACK dgesv, and a multi-threaded BLAS on a busy 2-core machine was measured 10x slower than that
(threads waiting for cores), so the service does not depend on how BLAS threads are set.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba
import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

__all__ = ["ThinPlateSpline", "fit_tps", "tps_kernel"]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _kernel(a: FloatArray, b: FloatArray) -> FloatArray:
    out = np.empty((a.shape[0], b.shape[0]))
    for i in range(a.shape[0]):
        for j in range(b.shape[0]):
            dx = a[i, 0] - b[j, 0]
            dy = a[i, 1] - b[j, 1]
            d2 = dx * dx + dy * dy
            out[i, j] = d2 * math.log(d2) if d2 > 0.0 else 0.0  # U(0) = 0, its limit
    return out


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _self_kernel(a: FloatArray) -> FloatArray:
    # U is symmetric, and (a_i - a_j)^2 == (a_j - a_i)^2 exactly: half the logarithms
    n = a.shape[0]
    out = np.empty((n, n))
    for i in range(n):
        out[i, i] = 0.0
        for j in range(i + 1, n):
            dx = a[i, 0] - a[j, 0]
            dy = a[i, 1] - a[j, 1]
            d2 = dx * dx + dy * dy
            out[i, j] = out[j, i] = d2 * math.log(d2) if d2 > 0.0 else 0.0
    return out


def tps_kernel(a: FloatArray, b: FloatArray) -> FloatArray:
    """U(|a_i - b_j|) = r^2 log r^2 for (n, 2) ``a`` and (m, 2) ``b``: (n, m) float64."""
    same = b is a
    a = np.ascontiguousarray(a, dtype=np.float64)
    if same:
        return _self_kernel(a)
    return _kernel(a, np.ascontiguousarray(b, dtype=np.float64))


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _solve(A: FloatArray, B: FloatArray) -> bool:
    """A x = B in place (B becomes x) by Gaussian elimination with partial pivoting; False if singular."""
    n = A.shape[0]
    r = B.shape[1]
    scale = 0.0
    for i in range(n):
        for j in range(n):
            scale = max(scale, abs(A[i, j]))
    tiny = 1e-13 * scale
    pivot = np.empty(n)
    for k in range(n):
        p = k
        for i in range(k + 1, n):
            if abs(A[i, k]) > abs(A[p, k]):
                p = i
        if abs(A[p, k]) <= tiny:
            return False
        if p != k:
            for j in range(k, n):
                A[k, j], A[p, j] = A[p, j], A[k, j]
            for c in range(r):
                B[k, c], B[p, c] = B[p, c], B[k, c]
        inv = 1.0 / A[k, k]
        # the pivot row copied aside: row updates then provably do not alias it, and vectorise
        width = n - k - 1
        pivot[:width] = A[k, k + 1 :]
        for i in range(k + 1, n):
            f = A[i, k] * inv
            if f != 0.0:
                row = A[i, k + 1 :]
                for j in range(width):
                    row[j] -= f * pivot[j]
                for c in range(r):
                    B[i, c] -= f * B[k, c]
    for k in range(n - 1, -1, -1):
        for c in range(r):
            acc = B[k, c]
            for j in range(k + 1, n):
                acc -= A[k, j] * B[j, c]
            B[k, c] = acc / A[k, k]
    return True


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _system(
    source: FloatArray, target: FloatArray, K: FloatArray, lam: float
) -> tuple[FloatArray, FloatArray]:
    # Bookstein's L = [[K + lam I, 1, P], [1^T, 0, 0], [P^T, 0, 0]], right-hand side [target; 0]
    m = source.shape[0]
    L = np.zeros((m + 3, m + 3))
    rhs = np.zeros((m + 3, 2))
    for i in range(m):
        for j in range(m):
            L[i, j] = K[i, j]
        L[i, i] += lam
        L[i, m] = 1.0
        L[m, i] = 1.0
        L[i, m + 1] = source[i, 0]
        L[i, m + 2] = source[i, 1]
        L[m + 1, i] = source[i, 0]
        L[m + 2, i] = source[i, 1]
        rhs[i, 0] = target[i, 0]
        rhs[i, 1] = target[i, 1]
    return L, rhs


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _bending(weights: FloatArray, K: FloatArray) -> float:
    # Belongie's E = mean over x and y of w^T K w
    m = weights.shape[0]
    e = 0.0
    for c in range(2):
        for i in range(m):
            acc = 0.0
            for j in range(m):
                acc += K[i, j] * weights[j, c]
            e += weights[i, c] * acc
    return 0.5 * e


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _fit_warp(
    points: FloatArray, K_all: FloatArray, idx: IntArray, target: FloatArray, lam: float
) -> tuple[bool, FloatArray, float, FloatArray]:
    """Fit the TPS from points[idx] onto ``target`` and warp every point; K_all = U(points, points)."""
    m = idx.shape[0]
    n = points.shape[0]
    source = np.empty((m, 2))
    K = np.empty((m, m))
    for i in range(m):
        source[i, 0] = points[idx[i], 0]
        source[i, 1] = points[idx[i], 1]
        for j in range(m):
            K[i, j] = K_all[idx[i], idx[j]]
    L, coef = _system(source, target, K, lam)
    warped = np.empty((n, 2))
    if not _solve(L, coef):
        return False, warped, 0.0, coef[m:]
    for p in range(n):
        x, y = points[p, 0], points[p, 1]
        for c in range(2):
            acc = coef[m, c] + x * coef[m + 1, c] + y * coef[m + 2, c]
            for k in range(m):
                acc += K_all[p, idx[k]] * coef[k, c]
            warped[p, c] = acc
    return True, warped, _bending(coef[:m], K), coef[m:].copy()


@dataclass(frozen=True)
class ThinPlateSpline:
    """f(p) = a_0 + A p + sum_k w_k U(|p - c_k|), a map of the plane onto itself.

    Attributes
    ----------
    centres : (m, 2) float64
        The control points c_k (source side of the correspondences).
    weights : (m, 2) float64
        Non-affine coefficients w_k; they sum to 0 and are orthogonal to the centres.
    affine : (3, 2) float64
        Rows: translation a_0, then the 2x2 linear part transposed (f = a_0 + p @ affine[1:] + ...).
    bending_energy : float
        Belongie's mean over x and y of w^T K w (K without the regularisation): 0 for an affine map.
    """

    centres: FloatArray = field(repr=False)
    weights: FloatArray = field(repr=False)
    affine: FloatArray = field(repr=False)
    bending_energy: float

    def __call__(self, points: FloatArray) -> FloatArray:
        """(n, 2) -> (n, 2), the warped points."""
        out: FloatArray = (
            self.affine[0] + points @ self.affine[1:] + tps_kernel(points, self.centres) @ self.weights
        )
        return out

    @property
    def affine_cost(self) -> float:
        """log(s_1 / s_2) of the linear part's singular values: 0 for a similarity (Belongie's aff_cost)."""
        return affine_cost(self.affine)


def affine_cost(affine: FloatArray) -> float:
    """log(s_1 / s_2) of the 2x2 linear part affine[1:], +inf if singular."""
    entries = affine[1:].ravel().tolist()
    # Closed form (an SVD call costs 100 times more), written without cancellation: with
    # F = |A|_F^2 and D = |det A|, F -+ 2 D are the sums of squares g <= h below, s_1^2 - D =
    # (g + sqrt(g h)) / 2, and s_1 / s_2 = s_1^2 / D. The scale is divided out first so that the
    # products neither overflow nor underflow.
    largest = max(abs(e) for e in entries)
    if not 0.0 < largest < math.inf:
        return math.inf
    a, b, c, d = (e / largest for e in entries)
    det = a * d - b * c
    if det == 0.0:
        return math.inf
    same_turn, other_turn = (a - d) ** 2 + (b + c) ** 2, (a + d) ** 2 + (b - c) ** 2
    g, h = (same_turn, other_turn) if det > 0.0 else (other_turn, same_turn)
    return math.log1p((g + math.sqrt(g * h)) / (2.0 * abs(det)))


def fit_tps(source: FloatArray, target: FloatArray, regularisation: float) -> ThinPlateSpline:
    """The TPS minimising sum |target - f(source)|^2 + lambda (bending), Belongie's bookstein().

    Parameters
    ----------
    source, target : (m, 2) float64, same frame
        Corresponding points, m >= 3 and not all collinear for a unique affine part.
    regularisation : float
        lambda >= 0 added to the kernel's diagonal (0 interpolates exactly).

    Returns
    -------
    ThinPlateSpline mapping ``source`` towards ``target``; a singular system (repeated sources
    without regularisation, collinear sources) gets the least-squares solution.
    """
    src = np.ascontiguousarray(source, dtype=np.float64)
    tgt = np.ascontiguousarray(target, dtype=np.float64)
    m = src.shape[0]
    K = tps_kernel(src, src)
    L, coef = _system(src, tgt, K, float(regularisation))
    if not _solve(L.copy(), coef):
        coef = np.asarray(
            np.linalg.lstsq(L, _system(src, tgt, K, float(regularisation))[1], rcond=None)[0], np.float64
        )
    weights = coef[:m]
    return ThinPlateSpline(
        centres=src, weights=weights, affine=coef[m:], bending_energy=float(_bending(weights, K))
    )
