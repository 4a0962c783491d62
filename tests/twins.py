"""Slow, obviously-correct twins of the compiled core, for tests and benchmarks only.

Each twin follows the SPEC text literally, one configuration or one cell at a time, with no
structure to exploit: shapely does the geometry, ``heapq`` the floods. They are the reference the fast
kernels are checked against, not an alternative implementation to ship.
"""

from __future__ import annotations

import heapq
import math
from typing import Any, TypedDict

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

__all__ = [
    "SlowBasin",
    "brute_force_cyclic_dp",
    "numpy_histograms",
    "numpy_resample",
    "numpy_squeeze",
    "slow_floods",
    "slow_grasp_function",
]

# GEOS approximates each quarter circle of the pin dilation by this many segments: the chord error is
# rho (1 - cos(pi / (4 * QUAD_SEGS))), about 5e-6 rho.
QUAD_SEGS = 256


def _axis_extremes(shape: Any, line: Any, coordinate: int) -> tuple[float, float]:
    """Largest and smallest ``coordinate`` (0: x, 1: y) of the pieces where ``line`` meets ``shape``."""
    crossing = shape.intersection(line)
    if crossing.is_empty:
        return -math.inf, math.inf
    coords = shapely.get_coordinates(crossing)
    return float(coords[:, coordinate].max()), float(coords[:, coordinate].min())


def slow_grasp_function(polygon: ArrayLike, X: ArrayLike, pin_radius: float = 0.0) -> FloatArray:
    """g(X) by placing the polygon and intersecting it with the gripper axes (SPEC §2, paper Eq. 1).

    Parameters
    ----------
    polygon : (N, 2) float64, mm, object frame
    X : (M, 3) float64, configurations (x mm, y mm, theta rad) in the gripper frame
    pin_radius : float, mm; the placed polygon is dilated by it (shapely buffer, ``QUAD_SEGS``)

    Returns
    -------
    (M,) float64, mm; +inf where an axis misses the (dilated) placed object.
    """
    poly_object_mm = np.asarray(polygon, dtype=np.float64)
    configs = np.atleast_2d(np.asarray(X, dtype=np.float64))
    reach = 10.0 * (float(np.abs(poly_object_mm).max()) + float(np.abs(configs[:, :2]).max()) + pin_radius)
    x_axis = shapely.LineString([(-reach, 0.0), (reach, 0.0)])
    y_axis = shapely.LineString([(0.0, -reach), (0.0, reach)])
    out = np.empty(len(configs))
    for i, (x, y, theta) in enumerate(configs):
        c, s = math.cos(theta), math.sin(theta)
        poly_gripper_mm = [(c * px - s * py + x, s * px + c * py + y) for px, py in poly_object_mm]
        shape = shapely.Polygon(poly_gripper_mm)
        if pin_radius > 0:
            shape = shape.buffer(pin_radius, quad_segs=QUAD_SEGS)
        c1, c3 = _axis_extremes(shape, x_axis, 0)
        c2, c4 = _axis_extremes(shape, y_axis, 1)
        if c1 < c3 or c2 < c4:
            out[i] = math.inf
        else:
            out[i] = 2 * max(abs(c1), abs(c3)) + 2 * max(abs(c2), abs(c4))
    return out


class SlowBasin(TypedDict):
    """One kept flood: its minimum, g there, spill level, why it stopped, and the flooded cells."""

    cell: tuple[int, int, int]
    g0: float
    sigma: float
    reason: str
    region: set[int]


def _neighbours(cell: tuple[int, int, int], shape: tuple[int, int, int]) -> set[tuple[int, int, int]]:
    """The in-domain 26-neighbours of a cell, theta (last axis) periodic; never the cell itself."""
    nx, ny, nt = shape
    ix, iy, it = cell
    found = set()
    for a in (-1, 0, 1):
        for b in (-1, 0, 1):
            for d in (-1, 0, 1):
                jx, jy, jt = ix + a, iy + b, (it + d) % nt
                if 0 <= jx < nx and 0 <= jy < ny and (jx, jy, jt) != cell:
                    found.add((jx, jy, jt))
    return found


def slow_floods(G: ArrayLike, delta: float, *, drop_beyond_pass: bool = False) -> list[SlowBasin]:
    """Minima of the landscape ``G`` and their floods to the spill level (SPEC §3), the literal way.

    A cell is an exit when it lies on the x/y edge or has an infeasible (+inf) 26-neighbour. A local
    minimum is a finite, non-exit cell no higher than any of its 26-neighbours. Minima are flooded in
    increasing (g, flat index); one already reached by an earlier flood is skipped. A flood pops cells in
    increasing g from its minimum; the water level is the highest g popped so far. It stops at "pass"
    when a popped cell lies more than ``delta`` below the level, at "escape" when the popped cell is an
    exit (the level counts it), and "enclosed" if it runs out of cells. Floods with
    sigma - g0 > delta are kept.

    ``drop_beyond_pass``: when a flood stops at a pass, leave out of its region the cells popped after
    the last rise of the water level that descend (through the cell that first pushed each of them)
    from the cell that raised it: they are the far side of the pass. They still count as reached.

    Returns
    -------
    The kept basins in flooding order; ``region`` holds the flat (C-order) indices of the popped
    cells, the stopping cell excluded.
    """
    landscape = np.asarray(G, dtype=np.float64)
    shape: tuple[int, int, int] = landscape.shape
    nx, ny, _ = shape

    def flat(cell: tuple[int, int, int]) -> int:
        return int(np.ravel_multi_index(cell, shape))

    def value(cell: tuple[int, int, int]) -> float:
        return float(landscape[cell])

    cells = [(ix, iy, it) for ix, iy, it in np.ndindex(*shape)]
    exits = set()
    for cell in cells:
        ix, iy, _ = cell
        on_edge = ix in (0, nx - 1) or iy in (0, ny - 1)
        if on_edge or any(math.isinf(value(nb)) for nb in _neighbours(cell, shape)):
            exits.add(cell)
    minima = [
        cell
        for cell in cells
        if math.isfinite(value(cell))
        and cell not in exits
        and all(value(cell) <= value(nb) for nb in _neighbours(cell, shape))
    ]
    minima.sort(key=lambda cell: (value(cell), flat(cell)))

    reached: set[tuple[int, int, int]] = set()
    kept: list[SlowBasin] = []
    for start in minima:
        if start in reached:
            continue
        g0 = value(start)
        level = g0
        reason = "enclosed"
        popped: list[tuple[int, int, int]] = []
        pushed_by: dict[tuple[int, int, int], tuple[int, int, int]] = {}
        raised_at = 0  # index in ``popped`` of the cell that last raised the level
        seen = {start}
        heap = [(g0, flat(start), start)]
        while heap:
            g_cell, _, cell = heapq.heappop(heap)
            if g_cell < level - delta:
                reason = "pass"
                break
            if g_cell > level:
                level = g_cell
                raised_at = len(popped)
            if cell in exits:
                reason = "escape"
                break
            popped.append(cell)
            for nb in _neighbours(cell, shape):
                if nb not in seen and math.isfinite(value(nb)):
                    seen.add(nb)
                    pushed_by[nb] = cell
                    heapq.heappush(heap, (value(nb), flat(nb), nb))
        reached.update(popped)
        region = set(popped)
        if reason == "pass" and drop_beyond_pass:
            beyond = {popped[raised_at]}
            for cell in popped[raised_at + 1 :]:
                if pushed_by[cell] in beyond:
                    beyond.add(cell)
                    region.discard(cell)
        if level - g0 > delta:
            kept.append(
                SlowBasin(
                    cell=start,
                    g0=g0,
                    sigma=level,
                    reason=reason,
                    region={flat(cell) for cell in region},
                )
            )
    return kept


def slow_related_minima(
    X0s: FloatArray, g0s: FloatArray, steps: FloatArray, images: FloatArray, tolerance: float
) -> list[tuple[int, int]]:
    """Every (i, j) compared directly: image k of minimum i (``images`` (B, K, 3)) within 2.01 grid steps
    of minimum j on each axis (theta modulo 2 pi), depths within ``tolerance``. O(B^2 K)."""
    pairs = []
    for i in range(len(X0s)):
        for j in range(len(X0s)):
            if abs(g0s[i] - g0s[j]) > tolerance:
                continue
            for image in images[i]:
                d = image - X0s[j]
                d[2] = (d[2] + math.pi) % (2 * math.pi) - math.pi
                if np.all(np.abs(d) <= 2.01 * steps):
                    pairs.append((i, j))
                    break
    return pairs


def numpy_squeeze(
    polygon: FloatArray, start: tuple[float, float, float], grid: Any, pin_radius: float, seed: int
) -> tuple[FloatArray, bool]:
    """The direct search of ``app.core.squeeze.squeeze`` in plain numpy, one poll at a time, as it was
    written before it was compiled: the path (K, 3) and whether the object escaped. Not slow
    geometry like the twins above (g is the compiled ``grasp_function``): the same search, step for
    step, so the compiled one must match it to the bit."""
    from app.core.grasping import grasp_function
    from app.core.squeeze import _DIRECTIONS

    rng = np.random.default_rng(seed)
    h0 = 0.5 * np.array([grid.dx, grid.dy, grid.dtheta])
    h = h0.copy()
    X = np.asarray(start, dtype=np.float64).copy()
    g = float(grasp_function(polygon, X[None], pin_radius)[0])
    path = [X.copy()]
    if not math.isfinite(g):
        return np.array(path), True
    failed = 0
    for _ in range(20_000):
        if not np.all(h >= 1e-3 * h0):
            break
        if failed == 0:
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
            failed = 0
            if max(abs(X[0]), abs(X[1])) >= grid.radius:
                return np.array(path), True
        elif failed < 4:
            failed += 1
        else:
            failed, h = 0, h / 2
    around = grasp_function(polygon, X + _DIRECTIONS * h0, pin_radius)
    return np.array(path), not bool(np.isfinite(around).all())


def numpy_histograms(
    points: FloatArray,
    tangents: FloatArray,
    rotation_invariant: bool,
    n_radial: int,
    n_angular: int,
    r_inner: float,
    r_outer: float,
) -> FloatArray:
    """Shape-context histograms by the rule of ``app.core.shape.descriptor`` stated once, for every
    ordered pair at a time: squared radius and angle (library atan2, in bin widths) snapped to their
    grids, then binned. No fast path, no polynomial arctangent, no margins."""
    n = len(points)
    d = points[None, :, :] - points[:, None, :]  # d[i, j] = p_j - p_i
    r2 = np.round((d[..., 0] ** 2 + d[..., 1] ** 2) * 1e12) / 1e12
    edges2 = (r_inner * (r_outer / r_inner) ** (np.arange(n_radial) / max(n_radial - 1, 1))) ** 2
    if n_radial == 1:
        edges2 = np.array([r_outer**2])
    radial = np.searchsorted(edges2[: n_radial - 1], r2, side="right")
    counted = (r2 < r_outer**2) & (r2 != 0.0)
    # the pair (i < j) is seen from i at atan2(p_j - p_i) and from j at that angle + pi
    upper = np.triu(np.ones((n, n), dtype=bool), 1)
    pair_angle = np.arctan2(d[..., 1], d[..., 0])
    angle = np.where(upper, pair_angle, pair_angle.T)
    from_j = ~upper
    width = 2.0 * math.pi / n_angular
    refs = tangents if rotation_invariant else np.zeros(n)
    t = np.where(from_j, angle + math.pi, angle) - refs[:, None] + 0.5 * width
    u = t / width
    u -= n_angular * np.floor(u / n_angular)
    u = np.round(u * 1e9) / 1e9
    u = np.where(u >= n_angular, u - n_angular, u)
    ka = np.minimum(u.astype(np.int64), n_angular - 1)
    out = np.zeros((n, n_radial * n_angular))
    rows, cols = np.nonzero(counted & (upper | upper.T))
    np.add.at(out, (rows, radial[rows, cols] * n_angular + ka[rows, cols]), 1.0)
    totals = out.sum(axis=1, keepdims=True)
    normalised: FloatArray = np.divide(out, totals, out=np.zeros_like(out), where=totals > 0)
    return normalised


def numpy_resample(contour: FloatArray, n_points: int) -> FloatArray:
    """``sample_contour``'s resampling with np.interp, as it was written before it was compiled: a
    closed polygon of distinct consecutive vertices, made counter-clockwise from the same start."""
    arr = np.asarray(contour, dtype=np.float64)
    x, y = arr[:, 0], arr[:, 1]
    if np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) < 0:
        arr = np.concatenate([arr[:1], arr[:0:-1]])
    closed = np.vstack([arr, arr[:1]])
    seg = np.sqrt((np.diff(closed, axis=0) ** 2).sum(axis=1))
    s = np.concatenate([[0.0], np.cumsum(seg)])
    targets = s[-1] * np.arange(n_points) / n_points
    return np.stack([np.interp(targets, s, closed[:, 0]), np.interp(targets, s, closed[:, 1])], axis=1)


def brute_force_cyclic_dp(C: FloatArray, skip: float) -> FloatArray:
    """The order-preserving matching's cost for every start shift of b, each by the plain DP over
    the whole grid (no divide and conquer, no bounds): (m,) float64."""
    n, m = C.shape
    costs = np.empty(m)
    for shift in range(m):
        Cs = np.roll(C, -shift, axis=1)  # column j is b's point (j + shift) mod m
        D = np.empty((n + 1, m + 1))
        D[0] = np.arange(m + 1) * skip
        D[:, 0] = np.arange(n + 1) * skip
        for i in range(1, n + 1):
            for j in range(1, m + 1):
                D[i, j] = min(D[i - 1, j - 1] + Cs[i - 1, j - 1], D[i - 1, j] + skip, D[i, j - 1] + skip)
        costs[shift] = D[n, m]
    return costs
