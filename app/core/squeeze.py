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

import numpy as np

from app.core.caging import Basin, Grid
from app.core.geometry import FloatArray
from app.core.grasping import grasp_function

__all__ = ["SqueezeOutcome", "SqueezeResult", "classify_squeeze", "squeeze"]

_DIRECTIONS = np.array([d for d in product((-1.0, 0.0, 1.0), repeat=3) if any(d)])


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
    h0 = 0.5 * np.array([grid.dx, grid.dy, grid.dtheta])
    h = h0.copy()
    X = np.asarray(start, dtype=np.float64).copy()
    g = float(grasp_function(polygon, X[None], pin_radius)[0])
    path, g_path = [X.copy()], [g]
    if not math.isfinite(g):
        return SqueezeResult(np.array(path), np.array(g_path), escaped=True)
    steps = 0
    failed_polls = 0
    while steps < max_steps and np.all(h >= rel_tol * h0):
        steps += 1
        if failed_polls == 0:
            directions = _DIRECTIONS
        else:
            directions = rng.normal(size=_DIRECTIONS.shape)
            directions /= np.abs(directions).max(axis=1, keepdims=True)
        candidates = X + directions * h
        values = grasp_function(polygon, candidates, pin_radius)
        best = int(np.argmin(values))
        if values[best] < g - 1e-12 * max(1.0, abs(g)):
            X, g = candidates[best], float(values[best])
            path.append(X.copy())
            g_path.append(g)
            failed_polls = 0
            if max(abs(X[0]), abs(X[1])) >= grid.radius:
                return SqueezeResult(np.array(path), np.array(g_path), escaped=True)
        elif failed_polls < random_polls:
            failed_polls += 1
        else:
            failed_polls = 0
            h = h / 2
    around = grasp_function(polygon, X + _DIRECTIONS * h0, pin_radius)
    escaped = not bool(np.isfinite(around).all())
    return SqueezeResult(np.array(path), np.array(g_path), escaped=escaped)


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
