"""The grasping function g(X) of the four-pin gripper (paper Eq. 1, SPEC §2).

For a configuration X = (x, y, theta), the object is placed at p_g = R(theta) p + (x, y) in the gripper
frame. Pins 1 and 3 close along the gripper x-axis (y_g = 0), pins 2 and 4 along the y-axis. With
P_theta = R(theta) P the rotated object, the x-axis meets P_theta + (x, y) where P_theta meets the line
v = -y; the crossings there, in u, are a-(theta, -y) <= ... <= a+(theta, -y), and

    dx = 2 max(|x + a+|, |x + a-|),   dy = 2 max(|y + b+|, |y + b-|),   g = dx + dy,

with b-/b+ the extreme crossings, in v, of P_theta with the line u = -x. The x-pair's term depends on
(theta, y) only through a+/a-, and the y-pair's on (theta, x) only through b+/b-: per theta, 2 n lines
are intersected with the polygon, not n^2 configurations (the scan-line structure).

Pins of radius rho: the polygon is replaced by its dilation, the union of one capsule (segment swept by
a disc of radius rho) per edge. A line's outermost crossing with that union is the outermost crossing
with one capsule, which is the outermost crossing with its two offset segments or its end discs. That
is exact, with no polygonal approximation of the arcs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from app.core.geometry import FloatArray
from app.errors import InvalidInputError

__all__ = [
    "AxisContacts",
    "axis_contacts",
    "check_pin_radius",
    "g_points_kernel",
    "grasp_function",
    "grasp_grid",
]


@numba.njit(cache=True, nogil=True, inline="always")
def _segment_crossing(
    au: float, aw: float, bu: float, bw: float, h: float, hi: float, lo: float
) -> tuple[float, float]:
    """(hi, lo) widened by where segment a-b meets the line w = h (both ends when it lies on it)."""
    if (aw - h) * (bw - h) <= 0.0:
        if aw == bw:
            return max(hi, au, bu), min(lo, au, bu)
        c = au + (h - aw) * (bu - au) / (bw - aw)
        return max(hi, c), min(lo, c)
    return hi, lo


@numba.njit(cache=True, nogil=True)
def _line_extremes(
    u: NDArray[np.float64], w: NDArray[np.float64], h: float, rho: float
) -> tuple[float, float]:
    """Largest and smallest u where the line w = h meets the rho-dilated closed polygon (u, w).

    Returns (-inf, +inf) when the line misses it.
    """
    n = u.shape[0]
    hi = -math.inf
    lo = math.inf
    for i in range(n):
        j = i + 1 if i + 1 < n else 0
        pu, pw, qu, qw = u[i], w[i], u[j], w[j]
        if rho > 0.0:
            # end disc at vertex i (vertex j is the next edge's vertex i)
            dw = pw - h
            if abs(dw) <= rho:
                r = math.sqrt(rho * rho - dw * dw)
                hi = max(hi, pu + r)
                lo = min(lo, pu - r)
            eu, ew = qu - pu, qw - pw
            length = math.sqrt(eu * eu + ew * ew)
            nu, nw = -ew / length * rho, eu / length * rho
            for side in (-1.0, 1.0):
                hi, lo = _segment_crossing(
                    pu + side * nu, pw + side * nw, qu + side * nu, qw + side * nw, h, hi, lo
                )
        else:
            hi, lo = _segment_crossing(pu, pw, qu, qw, h, hi, lo)
    return hi, lo


@numba.njit(cache=True, nogil=True)
def _pair_term(offset: float, hi: float, lo: float) -> float:
    """2 max(|offset + hi|, |offset + lo|), +inf when the axis misses the object."""
    if hi < lo:
        return math.inf
    return 2.0 * max(abs(offset + hi), abs(offset + lo))


@numba.njit(cache=True, parallel=True)
def _grid_kernel(
    poly: NDArray[np.float64],
    xs: NDArray[np.float64],
    ys: NDArray[np.float64],
    thetas: NDArray[np.float64],
    rho: float,
) -> NDArray[np.float64]:
    nx, ny, nt = xs.shape[0], ys.shape[0], thetas.shape[0]
    out = np.empty((nx, ny, nt))
    for k in numba.prange(nt):
        c, s = math.cos(thetas[k]), math.sin(thetas[k])
        ru = c * poly[:, 0] - s * poly[:, 1]
        rv = s * poly[:, 0] + c * poly[:, 1]
        dx_term = np.empty((nx, ny))
        for iy in range(ny):
            hi, lo = _line_extremes(ru, rv, -ys[iy], rho)
            for ix in range(nx):
                dx_term[ix, iy] = _pair_term(xs[ix], hi, lo)
        for ix in range(nx):
            hi, lo = _line_extremes(rv, ru, -xs[ix], rho)
            for iy in range(ny):
                out[ix, iy, k] = dx_term[ix, iy] + _pair_term(ys[iy], hi, lo)
    return out


@numba.njit(cache=True, nogil=True, inline="always")
def _contacts(
    poly: NDArray[np.float64], x: float, y: float, t: float, rho: float
) -> tuple[float, float, float, float]:
    """c1..c4 (pins 1-4: +x, +y, -x, -y contact coordinates) at the configuration (x, y, t)."""
    c, s = math.cos(t), math.sin(t)
    ru = c * poly[:, 0] - s * poly[:, 1]
    rv = s * poly[:, 0] + c * poly[:, 1]
    ahi, alo = _line_extremes(ru, rv, -y, rho)
    bhi, blo = _line_extremes(rv, ru, -x, rho)
    return x + ahi, y + bhi, x + alo, y + blo


@numba.njit(cache=True, nogil=True)
def _points_kernel(poly: NDArray[np.float64], X: NDArray[np.float64], rho: float) -> NDArray[np.float64]:
    m = X.shape[0]
    out = np.empty((m, 4))
    for i in range(m):
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = _contacts(poly, X[i, 0], X[i, 1], X[i, 2], rho)
    return out


@numba.njit(cache=True, nogil=True)
def g_points_kernel(poly: NDArray[np.float64], X: NDArray[np.float64], rho: float) -> NDArray[np.float64]:
    """g at each row of X: the same arithmetic as ``AxisContacts.g`` on ``_points_kernel``'s output,
    without the intermediate arrays (a squeeze evaluates 26 configurations a step, a hundred steps)."""
    m = X.shape[0]
    out = np.empty(m)
    for i in range(m):
        c1, c2, c3, c4 = _contacts(poly, X[i, 0], X[i, 1], X[i, 2], rho)
        dx = 2.0 * max(abs(c1), abs(c3)) if c1 >= c3 else math.inf
        dy = 2.0 * max(abs(c2), abs(c4)) if c2 >= c4 else math.inf
        out[i] = dx + dy
    return out


MAX_PIN_RADIUS_MM = 1e4


def check_pin_radius(pin_radius: float) -> float:
    """The pin radius as a float, or InvalidInputError naming the expected range."""
    rho = float(pin_radius)
    if not (math.isfinite(rho) and 0.0 <= rho <= MAX_PIN_RADIUS_MM):
        raise InvalidInputError(
            f"pin_radius must be a number in [0, {MAX_PIN_RADIUS_MM:g}] mm, got {pin_radius!r}"
        )
    return rho


def grasp_grid(
    polygon: FloatArray,
    xs: ArrayLike,
    ys: ArrayLike,
    thetas: ArrayLike,
    pin_radius: float = 0.0,
) -> FloatArray:
    """g on the full grid xs x ys x thetas.

    Parameters
    ----------
    polygon : (N, 2) float64, mm, in the object frame (origin at the area centroid)
    xs, ys : (nx,), (ny,) float64, mm
    thetas : (nt,) float64, rad
    pin_radius : float, mm

    Returns
    -------
    (nx, ny, nt) float64, mm; +inf where an axis misses the object (the object escapes).
    """
    rho = check_pin_radius(pin_radius)
    poly = np.ascontiguousarray(polygon, dtype=np.float64)
    return _grid_kernel(
        poly,
        np.ascontiguousarray(xs, dtype=np.float64),
        np.ascontiguousarray(ys, dtype=np.float64),
        np.ascontiguousarray(thetas, dtype=np.float64),
        rho,
    )


@dataclass(frozen=True)
class AxisContacts:
    """Where each pin first touches the placed object, in gripper mm, for M configurations.

    ``c1``/``c3`` are the largest/smallest crossings of the gripper x-axis with the (dilated) object,
    ``c2``/``c4`` those of the y-axis; NaN-free, with +-inf where an axis misses.
    """

    c1: FloatArray
    c2: FloatArray
    c3: FloatArray
    c4: FloatArray

    @property
    def dx(self) -> FloatArray:
        """Pin-centre separation of the x-pair at contact (mm); +inf when infeasible."""
        with np.errstate(invalid="ignore"):
            d = 2.0 * np.maximum(np.abs(self.c1), np.abs(self.c3))
        return np.where(self.c1 >= self.c3, d, np.inf)

    @property
    def dy(self) -> FloatArray:
        with np.errstate(invalid="ignore"):
            d = 2.0 * np.maximum(np.abs(self.c2), np.abs(self.c4))
        return np.where(self.c2 >= self.c4, d, np.inf)

    @property
    def g(self) -> FloatArray:
        return self.dx + self.dy


def axis_contacts(polygon: FloatArray, X: ArrayLike, pin_radius: float = 0.0) -> AxisContacts:
    """Pin contact coordinates c1..c4 for configurations X, shape (M, 3) or (3,): (x mm, y mm, theta rad)."""
    rho = check_pin_radius(pin_radius)
    Xa = np.atleast_2d(np.asarray(X, dtype=np.float64))
    if Xa.ndim != 2 or Xa.shape[1] != 3:
        raise InvalidInputError(f"configurations must have shape (M, 3), got {Xa.shape}")
    out = _points_kernel(np.ascontiguousarray(polygon, dtype=np.float64), np.ascontiguousarray(Xa), rho)
    return AxisContacts(c1=out[:, 0], c2=out[:, 1], c3=out[:, 2], c4=out[:, 3])


def grasp_function(polygon: FloatArray, X: ArrayLike, pin_radius: float = 0.0) -> FloatArray:
    """g(X) at arbitrary configurations (M, 3) -> (M,), mm (paper Eq. 1)."""
    return axis_contacts(polygon, X, pin_radius).g
