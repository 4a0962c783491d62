"""Quasi-static squeeze check: where does the object end when the pins close from a start? (SPEC §4)

Both pin pairs act as symmetric linkages under a constant force F, so the potential of the object is
F g(X) and a quasi-static squeeze is a descent of g on the continuous configuration space. g is
piecewise smooth with kinks exactly at the grasps of interest, so the descent is a direct search: poll
the 26 directions of the grid's cell, and when none descends, poll fresh random directions before
halving the step (as in mesh-adaptive direct search). A fixed stencil alone stalls on a crease of g
that runs obliquely to every stencil direction (the piston does this: the object would slide along the
crease, the stencil sees only uphill). The search moves downhill by at most half a cell per step, so
it cannot jump a pass the way a line search or a large simplex could.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from itertools import product

import numba
import numpy as np
from numpy.typing import NDArray

from app.core.caging import Basin, Grid
from app.core.geometry import FloatArray
from app.core.grasping import check_pin_radius, g_points_kernel

__all__ = ["SqueezeOutcome", "SqueezeResult", "classify_squeeze", "squeeze"]

_DIRECTIONS = np.array([d for d in product((-1.0, 0.0, 1.0), repeat=3) if any(d)])
_STENCIL = _DIRECTIONS.copy()  # passed to the compiled search, which would freeze a global as constant


class SqueezeOutcome(Enum):
    CAGED = "caged"  # ends at the target basin's stable grasp
    OTHER_MINIMUM = "other_minimum"
    ESCAPED = "escaped"


@dataclass(frozen=True)
class SqueezeResult:
    """The descent path, (K, 3) [x mm, y mm, theta rad], from ``path[0]`` (start) to ``path[-1]``."""

    path: FloatArray
    g_path: FloatArray
    escaped: bool

    @property
    def final(self) -> tuple[float, float, float]:
        x, y, t = self.path[-1]
        return float(x), float(y), float(math.remainder(t, 2 * math.pi))


def squeeze(
    polygon: FloatArray,
    start: tuple[float, float, float],
    grid: Grid,
    pin_radius: float = 0.0,
    *,
    rel_tol: float = 1e-3,
    max_steps: int = 20_000,
    random_polls: int = 4,
    seed: int = 0,
) -> SqueezeResult:
    """Descend g from ``start`` until no step of ``rel_tol`` cells descends.

    ``grid`` gives the domain (|x|, |y| <= R) and the step scale (half a cell to start). The object has
    escaped when the descent ends next to an infeasible configuration (an axis slides off the object)
    or leaves the domain. ``random_polls`` batches of 26 random directions are tried before each
    halving; ``seed`` makes them repeatable.
    """
    rng = np.random.default_rng(seed)
    poly = np.ascontiguousarray(polygon, dtype=np.float64)
    rho = check_pin_radius(pin_radius)
    h0 = 0.5 * np.array([grid.dx, grid.dy, grid.dtheta])
    h = h0.copy()
    X = np.asarray(start, dtype=np.float64).copy()
    g = float(g_points_kernel(poly, X[None], rho)[0])
    if not math.isfinite(g):
        return SqueezeResult(X[None].copy(), np.array([g]), escaped=True)
    path = np.empty((max_steps + 1, 3))
    g_path = np.empty(max_steps + 1)
    path[0], g_path[0] = X, g
    state = np.array([0, 0, 1], dtype=np.int64)  # steps, failed polls, path length
    while True:
        # the random directions, drawn ahead: successive draws of one Generator give the same numbers
        # as one draw of their total size, so the descent is the same as drawing them one poll at a time
        normals = rng.normal(size=(_NORMALS_AHEAD, *_DIRECTIONS.shape))
        status = _descend(
            poly,
            rho,
            X,
            h,
            h0,
            rel_tol,
            grid.radius,
            max_steps,
            random_polls,
            _STENCIL,
            normals,
            path,
            g_path,
            state,
        )
        if status != _OUT_OF_NORMALS:
            break
    n = int(state[2])
    escaped = status == _LEFT_DOMAIN or not bool(
        np.isfinite(g_points_kernel(poly, X + _DIRECTIONS * h0, rho)).all()
    )
    return SqueezeResult(path[:n].copy(), g_path[:n].copy(), escaped=escaped)


_NORMALS_AHEAD = 64  # random polls drawn at a time; a squeeze uses a median 62 (132 at most, seen)
_DONE, _LEFT_DOMAIN, _OUT_OF_NORMALS = 0, 1, 2


@numba.njit(cache=True, nogil=True)
def _descend(
    poly: FloatArray,
    rho: float,
    X: FloatArray,
    h: FloatArray,
    h0: FloatArray,
    rel_tol: float,
    radius: float,
    max_steps: int,
    random_polls: int,
    stencil: FloatArray,
    normals: FloatArray,
    path: FloatArray,
    g_path: FloatArray,
    state: NDArray[np.int64],
) -> int:
    """The direct search of ``squeeze``, from ``X`` (updated in place, as are ``h`` and ``state``:
    steps, failed polls, path length); returns _DONE, _LEFT_DOMAIN, or _OUT_OF_NORMALS to be called
    again with fresh ``normals``. The arithmetic is numpy's, operation for operation."""
    steps, failed_polls, n = state[0], state[1], state[2]
    g = g_path[n - 1]
    used = 0
    candidates = np.empty_like(stencil)
    status = _DONE
    while steps < max_steps and np.all(h >= rel_tol * h0):
        if failed_polls == 0:
            directions = stencil
        else:
            if used == normals.shape[0]:
                status = _OUT_OF_NORMALS
                break
            directions = normals[used]
            used += 1
            for i in range(directions.shape[0]):
                largest = max(abs(directions[i, 0]), abs(directions[i, 1]), abs(directions[i, 2]))
                for j in range(3):
                    directions[i, j] = directions[i, j] / largest
        steps += 1
        for i in range(directions.shape[0]):
            for j in range(3):
                candidates[i, j] = X[j] + directions[i, j] * h[j]
        values = g_points_kernel(poly, candidates, rho)
        best = 0
        for i in range(1, values.shape[0]):
            if values[i] < values[best]:
                best = i
        if values[best] < g - 1e-12 * max(1.0, abs(g)):
            X[:] = candidates[best]
            g = values[best]
            path[n] = X
            g_path[n] = g
            n += 1
            failed_polls = 0
            if max(abs(X[0]), abs(X[1])) >= radius:
                status = _LEFT_DOMAIN
                break
        elif failed_polls < random_polls:
            failed_polls += 1
        else:
            failed_polls = 0
            h[:] = h / 2
    state[0], state[1], state[2] = steps, failed_polls, n
    return status


def classify_squeeze(result: SqueezeResult, basin: Basin, grid: Grid, tolerance: float) -> SqueezeOutcome:
    """CAGED when the squeeze ends at ``basin``'s stable grasp, up to what the grid resolves.

    "At X0" means within two cells of X0 in each coordinate, or in a cell of the basin's region with g
    no more than the persistence tolerance above g(X0): the continuous minimum and the grid's differ by
    up to a cell, and minima closer than the tolerance are one grasp by construction (SPEC §3).
    """
    if result.escaped:
        return SqueezeOutcome.ESCAPED
    x, y, t = result.final
    x0, y0, t0 = basin.X0
    near = (
        abs(x - x0) <= 2 * grid.dx
        and abs(y - y0) <= 2 * grid.dy
        and abs(math.remainder(t - t0, 2 * math.pi)) <= 2 * grid.dtheta
    )
    if near:
        return SqueezeOutcome.CAGED
    ix, iy, it = grid.nearest_cell(result.final)
    _, ny, nt = grid.shape
    flat = (ix * ny + iy) * nt + it
    in_region = bool(np.any(basin.region == flat))
    if in_region and result.g_path[-1] <= basin.g0 + tolerance:
        return SqueezeOutcome.CAGED
    return SqueezeOutcome.OTHER_MINIMUM
