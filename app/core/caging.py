"""Caging sets: minima of g, their floods to the spill level, symmetry families, sections (SPEC §3).

The flood of a minimum X0 rises through the (x, y, theta) grid in increasing g (a priority flood,
26-connected, theta periodic). Its spill level sigma* is reached when the flood

* pops a cell on the x/y domain edge or next to an infeasible cell: the object escapes ("escape");
* pops a cell lying more than the persistence tolerance delta below the water level: it has crossed a
  pass into a deeper basin ("pass").

delta defaults to the grid ripple bound dx + dy, so the flood passes over the false minima that
sampling a V-shaped valley creates, and basins no deeper than delta are not reported. Minima are
flooded in increasing g; a minimum already inside an earlier flood is absorbed (its own flood could only
reach the same spill level, so it is no deeper).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from enum import Enum
from typing import cast

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from app.core.geometry import (
    FloatArray,
    Symmetry,
    as_polygon,
    max_radius,
    polygon_area,
    polygon_centroid,
    symmetry,
    thinnest_part,
)
from app.core.grasping import check_pin_radius, grasp_grid
from app.errors import InvalidInputError

__all__ = [
    "DEFAULT_GRID",
    "Basin",
    "BasinFamily",
    "CageStatus",
    "CagingResult",
    "Grid",
    "Section",
    "SectionPiece",
    "caging_set",
    "make_grid",
]

DEFAULT_GRID = (81, 81, 180)
DEFAULT_CELL_BUDGET = 4_000_000
DEFAULT_CELLS_ACROSS = 8
# 12-15 bytes a cell at the peak (bench/bench_caging.py): 20 million cells stay well under 1 GiB
DEFAULT_MAX_CELLS = 20_000_000

STOP_PASS, STOP_ESCAPE, STOP_ENCLOSED = 0, 1, 2
_STOP_NAMES = {STOP_PASS: "pass", STOP_ESCAPE: "escape", STOP_ENCLOSED: "enclosed"}


class CageStatus(Enum):
    CAGED = "caged"
    NO_CAGE = "no_cage"


def _wrap(angle: FloatArray) -> FloatArray:
    """Angles to [-pi, pi)."""
    wrapped: FloatArray = (angle + math.pi) % (2 * math.pi) - math.pi
    return wrapped


@dataclass(frozen=True)
class Grid:
    """The configuration grid: x, y = linspace(-R, R, n), theta_k = -pi + 2 pi k / nt (SPEC §3)."""

    xs: FloatArray
    ys: FloatArray
    thetas: FloatArray
    radius: float
    # the polygon's thinnest part (mm, zero pin radius) when make_grid measured it to size the grid:
    # kept so the trust check of the same result need not rasterise the polygon again
    thinnest_mm: float | None = None

    @property
    def shape(self) -> tuple[int, int, int]:
        return len(self.xs), len(self.ys), len(self.thetas)

    @property
    def dx(self) -> float:
        return float(self.xs[1] - self.xs[0])

    @property
    def dy(self) -> float:
        return float(self.ys[1] - self.ys[0])

    @property
    def dtheta(self) -> float:
        return 2 * math.pi / len(self.thetas)

    @property
    def cell_volume(self) -> float:
        """mm^2 rad per cell."""
        return self.dx * self.dy * self.dtheta

    def config(self, cell: tuple[int, int, int]) -> tuple[float, float, float]:
        ix, iy, it = cell
        return float(self.xs[ix]), float(self.ys[iy]), float(self.thetas[it])

    def nearest_cell(self, X: tuple[float, float, float]) -> tuple[int, int, int]:
        x, y, t = X
        ix = int(np.clip(round((x - self.xs[0]) / self.dx), 0, len(self.xs) - 1))
        iy = int(np.clip(round((y - self.ys[0]) / self.dy), 0, len(self.ys) - 1))
        it = round((t + math.pi) / self.dtheta) % len(self.thetas)
        return ix, iy, it


def make_grid(
    polygon: FloatArray,
    pin_radius: float = 0.0,
    shape: tuple[int, int, int] | None = None,
    *,
    cells_across: int = DEFAULT_CELLS_ACROSS,
    cell_budget: int = DEFAULT_CELL_BUDGET,
    max_cells: int = DEFAULT_MAX_CELLS,
) -> Grid:
    """The grid for a polygon in the object frame.

    With ``shape`` None the default 81 x 81 x 180 is refined in x and y until the polygon's thin parts
    (``geometry.thinnest_part``: bars, blades, handles) span ``cells_across`` cells, within
    ``cell_budget`` cells in all: a 3 mm bar on a 120 mm domain is otherwise two cells wide. An
    explicit ``shape`` must have odd nx and ny (x = y = 0 on the grid, where symmetric objects have
    their grasps), an even nt (theta = 0 and -pi on the grid) and at most ``max_cells`` cells.
    """
    radius = max_radius(polygon, np.zeros(2)) + pin_radius
    thinnest_mm = None
    if shape is None:
        nx, _, nt = DEFAULT_GRID
        thinnest_mm = thinnest_part(polygon)
        width = thinnest_mm + 2 * pin_radius
        needed = math.ceil(2 * radius * cells_across / width) + 1
        cap = int(math.sqrt(cell_budget / nt))
        cap -= 1 - cap % 2
        nx = max(nx, min(needed + 1 - needed % 2, cap))
        shape = (nx, nx, nt)
    nx, ny, nt = (int(v) for v in shape)
    if min(nx, ny) < 5 or nt < 8 or nt % 2 or nx % 2 == 0 or ny % 2 == 0:
        raise InvalidInputError(
            f"grid must be at least 5 x 5 x 8 with odd nx, ny and an even theta count, got {tuple(shape)}"
        )
    if nx * ny * nt > max_cells:
        raise InvalidInputError(f"grid {nx} x {ny} x {nt} has more than the limit of {max_cells:,} cells")
    thetas = -math.pi + 2 * math.pi * np.arange(nt) / nt
    return Grid(
        np.linspace(-radius, radius, nx), np.linspace(-radius, radius, ny), thetas, radius, thinnest_mm
    )


# ---------------------------------------------------------------------------------------------------
# compiled kernels: the minima scan and the priority floods over the flattened (nx, ny, nt) grid


@numba.njit(cache=True, inline="always")
def _wrapped(it: int, nt: int) -> int:
    """A theta index one step past either end, wrapped around (theta is periodic)."""
    if it < 0:
        return it + nt
    return it - nt if it >= nt else it


@numba.njit(cache=True, nogil=True)
def _is_exit(G: NDArray[np.float64], ix: int, iy: int, it: int) -> bool:
    """A cell on the x/y domain edge or next to an infeasible one (26-neighbourhood, theta periodic)."""
    nx, ny, nt = G.shape
    if ix == 0 or iy == 0 or ix == nx - 1 or iy == ny - 1:
        return True
    for jx in range(ix - 1, ix + 2):
        for jy in range(iy - 1, iy + 2):
            for dt in range(-1, 2):
                if not math.isfinite(G[jx, jy, _wrapped(it + dt, nt)]):
                    return True
    return False


@numba.njit(cache=True, nogil=True)
def _no_lower_neighbour(G: NDArray[np.float64], ix: int, iy: int, it: int) -> bool:
    """No cell of the 26-neighbourhood (those on the grid; theta periodic) is lower than this one."""
    nx, ny, nt = G.shape
    v = G[ix, iy, it]
    for jx in range(max(ix - 1, 0), min(ix + 2, nx)):
        for jy in range(max(iy - 1, 0), min(iy + 2, ny)):
            for dt in range(-1, 2):
                if G[jx, jy, _wrapped(it + dt, nt)] < v:
                    return False
    return True


@numba.njit(cache=True, inline="always")
def _theta_candidate(before: float, v: float, after: float) -> bool:
    """Finite and no higher than its two theta neighbours: without branches, so the loop over a row
    does not stall on mispredictions."""
    return (v < math.inf) & (v > -math.inf) & (not (before < v)) & (not (after < v))


@numba.njit(cache=True, nogil=True)
def _scan_minima(G: NDArray[np.float64], found: NDArray[np.int64]) -> int:
    """Write the flat indices of the local minima (see ``_local_minima``) to ``found``; their count,
    or -1 when ``found`` is too small (the loop never rebinds it: numba compiles a loop over an array
    that may be rebound several times slower).

    The theta neighbours share the row's cache lines and almost every cell has a lower one, so a
    first pass over each row flags the few cells that have none; only those read their 26 neighbours
    and take the exit test.
    """
    nx, ny, nt = G.shape
    count = 0
    flag = np.empty(nt, dtype=np.bool_)
    for ix in range(nx):
        for iy in range(ny):
            row = G[ix, iy]
            flag[0] = _theta_candidate(row[nt - 1], row[0], row[1 % nt])
            for it in range(1, nt - 1):
                flag[it] = _theta_candidate(row[it - 1], row[it], row[it + 1])
            flag[nt - 1] = _theta_candidate(row[nt - 2], row[nt - 1], row[0])
            for it in range(nt):
                if not flag[it] or not _no_lower_neighbour(G, ix, iy, it) or _is_exit(G, ix, iy, it):
                    continue
                if count == found.shape[0]:
                    return -1
                found[count] = (ix * ny + iy) * nt + it
                count += 1
    return count


@numba.njit(cache=True, nogil=True)
def _local_minima(G: NDArray[np.float64]) -> NDArray[np.int64]:
    """Flat indices (ascending) of the finite non-exit cells no higher than any of their 26 neighbours.

    Cells beyond the x/y edges are no neighbours; theta wraps around. Serial on purpose: the service
    runs several requests at once on few cores.
    """
    found = np.empty(max(256, G.size // 256), dtype=np.int64)
    while True:
        count = _scan_minima(G, found)
        if count >= 0:
            return found[:count]
        found = np.empty(2 * found.shape[0], dtype=np.int64)


@numba.njit(cache=True)
def _heap_push(
    keys: NDArray[np.float64],
    vals: NDArray[np.int64],
    tags: NDArray[np.int64],
    size: int,
    key: float,
    val: int,
    tag: int,
) -> int:
    """Min-heap on (g, cell) carrying a tag: equal g pop in cell order, so regions do not depend on the
    heap layout."""
    i = size
    while i > 0:
        parent = (i - 1) >> 1
        if keys[parent] < key or (keys[parent] == key and vals[parent] < val):
            break
        keys[i] = keys[parent]
        vals[i] = vals[parent]
        tags[i] = tags[parent]
        i = parent
    keys[i] = key
    vals[i] = val
    tags[i] = tag
    return size + 1


@numba.njit(cache=True)
def _heap_pop(keys: NDArray[np.float64], vals: NDArray[np.int64], tags: NDArray[np.int64], size: int) -> int:
    """Remove the root (read it before calling); returns the new size."""
    size -= 1
    key, val, tag = keys[size], vals[size], tags[size]
    i = 0
    while True:
        child = 2 * i + 1
        if child >= size:
            break
        right = child + 1
        if right < size and (
            keys[right] < keys[child] or (keys[right] == keys[child] and vals[right] < vals[child])
        ):
            child = right
        if keys[child] > key or (keys[child] == key and vals[child] > val):
            break
        keys[i] = keys[child]
        vals[i] = vals[child]
        tags[i] = tags[child]
        i = child
    keys[i] = key
    vals[i] = val
    tags[i] = tag
    return size


_CLAIMED = 1 << 30
_FULL_REGION, _FULL_HEAP = -1, -2


@numba.njit(cache=True, nogil=True)
def _flood_one(
    G: NDArray[np.float64],
    start_cell: int,
    fid: int,
    delta: float,
    stamp: NDArray[np.int32],
    heap: tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.int64]],
    region: NDArray[np.int64],
    pusher: NDArray[np.int64],
    beyond: NDArray[np.bool_],
    start: int,
) -> tuple[int, float, int]:
    """One priority flood from ``start_cell``, its region written from ``start`` on.

    Returns (end of the region, spill level, stop reason), or ``_FULL_REGION`` / ``_FULL_HEAP`` as the
    end when a buffer is too small: the caller grows it and floods again under a new ``fid``. The
    buffers are never reallocated in here because numba compiles a loop whose arrays may be rebound
    about five times slower.
    """
    keys, vals, tags = heap
    _, ny, nt = G.shape
    g = G.ravel()
    sy = nt
    sx = ny * nt
    level = g[start_cell]
    size = _heap_push(keys, vals, tags, 0, level, start_cell, -1)
    stamp[start_cell] = fid | (stamp[start_cell] & _CLAIMED)
    reason = STOP_ENCLOSED
    used = start
    raise_pos = start
    while size > 0:
        gv, cell, tag = keys[0], vals[0], tags[0]
        size = _heap_pop(keys, vals, tags, size)
        if gv < level - delta:
            reason = STOP_PASS
            break
        if gv > level:
            level = gv
            raise_pos = used
        ix = cell // sx
        rest = cell - ix * sx
        iy = rest // sy
        it = rest - iy * sy
        if _is_exit(G, ix, iy, it):
            reason = STOP_ESCAPE
            break
        stamp[cell] |= _CLAIMED
        if used == region.shape[0]:
            return _FULL_REGION, level, reason
        region[used] = cell
        pusher[used] = tag
        beyond[used] = False
        here = used
        used += 1
        # a popped cell is no exit, so it is off the x/y edges and its neighbours are on the grid
        for a in range(-1, 2):
            for b in range(-1, 2):
                row = (ix + a) * sx + (iy + b) * sy
                for c in range(-1, 2):
                    nb = row + _wrapped(it + c, nt)
                    mark = stamp[nb]
                    if (mark & ~_CLAIMED) == fid:
                        continue
                    stamp[nb] = fid | (mark & _CLAIMED)
                    w = g[nb]
                    if not math.isfinite(w):
                        continue
                    if size == keys.shape[0]:
                        return _FULL_HEAP, level, reason
                    size = _heap_push(keys, vals, tags, size, w, nb, here)
    if reason == STOP_PASS:
        # The cells popped after the last rise of the water, downstream of the cell that raised it,
        # are the far side of the pass the flood stopped at: they lie in the deeper basin (within
        # delta of the pass, which is why they were popped). Drop them, so that the section does
        # not depend on which side of two equal passes the heap happened to descend first.
        beyond[raise_pos] = True
        keep = raise_pos + 1
        for pos in range(raise_pos + 1, used):
            if beyond[pusher[pos]]:
                beyond[pos] = True
            else:
                region[keep] = region[pos]
                keep += 1
        used = keep
    return used, level, reason


@numba.njit(cache=True, nogil=True)
def _flood_all(
    G: NDArray[np.float64],
    minima: NDArray[np.int64],
    delta: float,
) -> tuple[
    NDArray[np.int64],
    NDArray[np.float64],
    NDArray[np.int64],
    NDArray[np.int64],
    NDArray[np.int64],
    NDArray[np.int64],
]:
    """Flood every unabsorbed minimum (``minima`` sorted by g) and keep those deeper than delta.

    Returns per kept basin: its minimum's flat cell, sigma*, stop reason, region start and length in
    the returned flat-cell buffer, and the buffer.

    The floods touch a few per cent of the grid, so the only grid-sized array is ``stamp``: per cell
    the last flood that pushed it (low bits) and whether any flood popped it (``_CLAIMED``). What a
    flood needs of its own cells (which cell pushed each, which lie beyond the pass) lives in buffers
    indexed by position in the region, sized to the floods: grid-sized scratch arrays cost more to
    allocate and fault in than the floods take.
    """
    n = G.size
    g = G.ravel()
    stamp = np.zeros(n, dtype=np.int32)
    capacity = max(4096, n // 128)
    heap = (np.empty(capacity, np.float64), np.empty(capacity, np.int64), np.empty(capacity, np.int64))
    capacity = max(4096, n // 32)
    region = np.empty(capacity, dtype=np.int64)
    pusher = np.empty(capacity, dtype=np.int64)  # region position of the cell that pushed this one
    beyond = np.empty(capacity, dtype=np.bool_)
    used = 0
    kept_cell = np.empty(minima.shape[0], dtype=np.int64)
    kept_sigma = np.empty(minima.shape[0], dtype=np.float64)
    kept_reason = np.empty(minima.shape[0], dtype=np.int64)
    kept_start = np.empty(minima.shape[0], dtype=np.int64)
    kept_len = np.empty(minima.shape[0], dtype=np.int64)
    n_kept = 0
    fid = 0
    for m in range(minima.shape[0]):
        start_cell = minima[m]
        if stamp[start_cell] & _CLAIMED:
            continue
        while True:
            # a retry after growing a buffer pops the same cells again: the claims it left are its own
            fid += 1
            end, level, reason = _flood_one(
                G, start_cell, fid, delta, stamp, heap, region, pusher, beyond, used
            )
            if end == _FULL_HEAP:
                size = 2 * heap[0].shape[0]
                heap = (np.empty(size, np.float64), np.empty(size, np.int64), np.empty(size, np.int64))
            elif end == _FULL_REGION:
                size = 2 * region.shape[0]
                grown = np.empty(size, dtype=np.int64)
                grown[:used] = region[:used]
                region = grown
                pusher = np.empty(size, dtype=np.int64)
                beyond = np.empty(size, dtype=np.bool_)
            else:
                break
        if level - g[start_cell] > delta:
            kept_cell[n_kept] = start_cell
            kept_sigma[n_kept] = level
            kept_reason[n_kept] = reason
            kept_start[n_kept] = used
            kept_len[n_kept] = end - used
            n_kept += 1
            used = end
        # a shallow flood's cells stay claimed, its region is not kept
    return (
        kept_cell[:n_kept],
        kept_sigma[:n_kept],
        kept_reason[:n_kept],
        kept_start[:n_kept],
        kept_len[:n_kept],
        region[:used],
    )


# ---------------------------------------------------------------------------------------------------
# value objects


@dataclass(frozen=True)
class Basin:
    """One caging basin: a minimum X0 of g and the region its flood fills up to sigma*."""

    cell: tuple[int, int, int]
    X0: tuple[float, float, float]
    g0: float
    sigma: float
    stop_reason: str
    region: NDArray[np.int64] = field(repr=False)
    volume: float

    @property
    def depth(self) -> float:
        return self.sigma - self.g0


@dataclass(frozen=True)
class BasinFamily:
    """Basins related by the gripper's quarter turn and the object's symmetries: one grasp."""

    members: tuple[Basin, ...]
    representative: Basin

    @property
    def volume(self) -> float:
        return max(b.volume for b in self.members)


@dataclass(frozen=True)
class SectionPiece:
    """One connected piece of a section: exterior and holes, each (K, 2) [x mm, theta rad]."""

    exterior: FloatArray
    holes: tuple[FloatArray, ...]

    @property
    def area(self) -> float:
        return abs(polygon_area(self.exterior)) - sum(abs(polygon_area(h)) for h in self.holes)


@dataclass(frozen=True)
class Section:
    """The section of a basin at y = y0 in the (x, theta) plane, theta unwrapped about theta0.

    ``mask`` is the basin's cells in that slice, (nx, nt), columns ordered like ``thetas``: column j
    is the grid's theta index ``columns[j]``.
    """

    y0: float
    pieces: tuple[SectionPiece, ...]
    thetas: FloatArray
    mask: NDArray[np.bool_] = field(repr=False)
    columns: NDArray[np.int64] = field(repr=False)

    def landscape_slice(self, landscape: FloatArray, grid: Grid) -> FloatArray:
        """g on this section's plane, (nx, nt), in the section's column order."""
        iy0 = round((self.y0 - grid.ys[0]) / grid.dy)
        return landscape[:, iy0, :][:, self.columns]

    @property
    def area(self) -> float:
        """mm rad."""
        return sum(p.area for p in self.pieces)


@dataclass(frozen=True)
class CagingResult:
    """The analytic caging set of a polygon (SPEC §3). ``status`` NO_CAGE is an outcome, with ``reason``.

    Coordinates: ``polygon`` and every X are in the object frame, whose origin is the input polygon's
    area centroid ``centroid_input``; its axes are the input's.
    """

    status: CageStatus
    reason: str
    polygon: FloatArray
    centroid_input: FloatArray
    pin_radius: float
    grid: Grid
    tolerance: float
    landscape: FloatArray = field(repr=False)
    families: tuple[BasinFamily, ...]
    primary: Basin | None
    section: Section | None
    symmetry: Symmetry
    timings_ms: dict[str, float]

    @property
    def scale_mm(self) -> float:
        """l = sqrt(area), the length of the normalised plane (x / l, theta)."""
        return math.sqrt(polygon_area(self.polygon))


# ---------------------------------------------------------------------------------------------------
# families


def _symmetry_images(X: FloatArray, sym: Symmetry) -> FloatArray:
    """All configurations with the same g as each X by the quarter turn and the object's symmetry.

    Quarter turn: (x, y, t) -> (-y, x, t + pi/2). Object rotation by phi: (x, y, t - phi). Mirror about
    the object axis at beta: (x, -y, -t - 2 beta) (reflect the whole scene in the gripper x-axis).
    ``X`` (B, 3) -> (B, K, 3), K = 4 x rotation order x (2 with a mirror).
    """
    bases = [X]
    if sym.mirror_angle is not None:
        bases.append(np.stack([X[:, 0], -X[:, 1], -X[:, 2] - 2 * sym.mirror_angle], axis=1))
    images = []
    for base in bases:
        for m in range(sym.rotation_order):
            x, y = base[:, 0], base[:, 1]
            t = base[:, 2] - 2 * math.pi * m / sym.rotation_order
            for q in range(4):
                images.append(np.stack([x, y, _wrap(t + q * math.pi / 2)], axis=1))
                x, y = -y, x
    return np.stack(images, axis=1)


def related_minima(
    X0s: FloatArray, g0s: FloatArray, steps: FloatArray, sym: Symmetry, tolerance: float
) -> list[tuple[int, int]]:
    """Pairs (i, j) of minima (B, 3) [x, y, theta] whose depths ``g0s`` (B,) agree within ``tolerance``
    and where a symmetry image of minimum i lies within two grid ``steps`` [dx, dy, dtheta] of minimum j
    on every axis: the same basin seen through the quarter turn or the object's symmetry.

    A k-d tree under the Chebyshev norm in cell-scaled coordinates finds the near pairs: comparing
    every image with every basin needs B x K x B booleans, which for a 20-tooth gear (3,220 basins,
    80 images each) is gigabytes and minutes.
    """
    from scipy.spatial import cKDTree

    # two cells of slack: a symmetric image off the grid has its grid minimum up to a cell away
    slack = 2.01 * np.asarray(steps, dtype=np.float64)
    X0s = np.asarray(X0s, dtype=np.float64).reshape(-1, 3)
    g0s = np.asarray(g0s, dtype=np.float64)
    B = len(X0s)
    if B == 0:
        return []
    images = _symmetry_images(X0s, sym).reshape(-1, 3)  # row i * K + k: image k of basin i
    K = images.shape[0] // B
    images[:, 2] = _wrap(images[:, 2])
    targets = X0s.copy()
    targets[:, 2] = _wrap(targets[:, 2])
    # theta is periodic: the tree holds each X0 at theta and theta -+ 2 pi
    shifted = [targets + np.array([0.0, 0.0, turn]) for turn in (0.0, 2 * math.pi, -2 * math.pi)]
    tree = cKDTree(np.concatenate(shifted) / slack)
    near = cKDTree(images / slack).sparse_distance_matrix(tree, 1.0, p=np.inf, output_type="ndarray")
    i, j = near["i"] // K, near["j"] % B
    keep = np.abs(g0s[i] - g0s[j]) <= tolerance
    codes = np.unique(i[keep].astype(np.int64) * B + j[keep])
    return [(int(c // B), int(c % B)) for c in codes]


def _group_families(basins: list[Basin], grid: Grid, sym: Symmetry, tolerance: float) -> list[BasinFamily]:
    parent = list(range(len(basins)))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    X0s = np.array([b.X0 for b in basins], dtype=np.float64).reshape(-1, 3)
    g0s = np.array([b.g0 for b in basins], dtype=np.float64)
    steps = np.array([grid.dx, grid.dy, grid.dtheta])
    for i, j in related_minima(X0s, g0s, steps, sym, tolerance):
        parent[find(j)] = find(i)
    groups: dict[int, list[Basin]] = {}
    for i, b in enumerate(basins):
        groups.setdefault(find(i), []).append(b)
    families = []
    for members in groups.values():
        members.sort(key=lambda b: (-b.volume, b.g0))
        # the representative has theta0 in [-pi/4, pi/4); among several, the largest and most central
        rep = min(
            members,
            key=lambda b: (
                not (-math.pi / 4 <= b.X0[2] < math.pi / 4),
                -round(b.volume / grid.cell_volume),
                abs(b.X0[2]),
                math.hypot(b.X0[0], b.X0[1]),
            ),
        )
        families.append(BasinFamily(tuple(members), rep))
    families.sort(key=lambda f: (-f.volume, f.representative.g0))
    return families


# ---------------------------------------------------------------------------------------------------
# sections


def basin_section(basin: Basin, grid: Grid, landscape: FloatArray, tolerance: float) -> Section:
    """Section of ``basin`` at its y0 in (x, theta), outlined where g crosses sigma* between cells."""
    import contourpy

    nx, ny, nt = grid.shape
    _, iy0, it0 = basin.cell
    region = basin.region
    in_slice = region[(region // nt) % ny == iy0]
    mask = np.zeros((nx, nt), dtype=bool)
    mask[in_slice // (ny * nt), in_slice % nt] = True
    # unwrap theta about theta0: column j holds theta0 + (j - nt/2) dtheta
    order = (it0 + np.arange(nt) - nt // 2) % nt
    thetas = basin.X0[2] + (np.arange(nt) - nt // 2).astype(np.float64) * grid.dtheta
    mask = mask[:, order]
    g = landscape[:, iy0, :][:, order]
    sigma = basin.sigma
    # outside the basin a cell counts as above the spill level, even when g there is lower (it lies
    # beyond a pass); that puts the outline at the basin's own cells on a pass and interpolated on
    # sigma* elsewhere
    outside = np.where(np.isfinite(g) & (g > sigma), g, sigma + max(tolerance, grid.dx + grid.dy))
    field_ = np.where(mask, g, outside)
    # 2-D contiguous input, which contourpy works in (it converts 1-D coordinates itself, slowly)
    xs, ts = np.meshgrid(grid.xs, thetas)
    generator = contourpy.contour_generator(xs, ts, np.ascontiguousarray(field_.T), fill_type="OuterOffset")
    filled = generator.filled(float(field_.min()) - 1.0, sigma)
    # OuterOffset fill type: a list of point arrays and a list of ring offsets, never None
    points = cast(list[FloatArray], filled[0])
    offsets = cast(list[NDArray[np.uint32]], filled[1])
    pieces = []
    for pts, off in zip(points, offsets, strict=True):
        rings = [np.asarray(pts[off[i] : off[i + 1]], dtype=np.float64) for i in range(len(off) - 1)]
        piece = SectionPiece(rings[0], tuple(rings[1:]))
        # marching squares leaves slivers where a single corner of a cell dips under sigma*
        if piece.area >= 0.01 * grid.dx * grid.dtheta:
            pieces.append(piece)
    pieces.sort(key=lambda p: -p.area)
    return Section(float(grid.ys[iy0]), tuple(pieces), thetas, mask, order)


# ---------------------------------------------------------------------------------------------------
# the pipeline


def caging_set(
    points: ArrayLike,
    pin_radius: float = 0.0,
    grid_shape: tuple[int, int, int] | None = None,
    *,
    tolerance_mm: float | None = None,
    tolerance_floor_mm: float = 0.0,
    cells_across: int = DEFAULT_CELLS_ACROSS,
    cell_budget: int = DEFAULT_CELL_BUDGET,
    max_cells: int = DEFAULT_MAX_CELLS,
    symmetry_tolerance: float = 0.01,
) -> CagingResult:
    """The analytic caging set of a silhouette (paper Sec. 2.1, SPEC §3).

    Parameters
    ----------
    points : (N, 2) array-like, mm
        The silhouette polygon in any frame and orientation.
    pin_radius : float, mm
    grid_shape : (nx, ny, nt) or None
        None adapts the default 81 x 81 x 180 to thin objects (see ``make_grid``).
    tolerance_mm : float or None
        The persistence tolerance delta; None: max(dx + dy, ``tolerance_floor_mm``).
    symmetry_tolerance : float
        Relative Hausdorff tolerance (of sqrt(area)) for merging symmetric basins into families.
    """
    t_start = time.perf_counter()
    timings: dict[str, float] = {}

    def lap(stage: str, since: float) -> float:
        now = time.perf_counter()
        timings[stage] = 1e3 * (now - since)
        return now

    poly_in = as_polygon(points)
    pin_radius = check_pin_radius(pin_radius)
    centroid = polygon_centroid(poly_in)
    poly = poly_in - centroid
    grid = make_grid(
        poly, pin_radius, grid_shape, cells_across=cells_across, cell_budget=cell_budget, max_cells=max_cells
    )
    if tolerance_mm is None:
        tolerance = max(grid.dx + grid.dy, tolerance_floor_mm)
    elif math.isfinite(tolerance_mm) and tolerance_mm >= 0:
        tolerance = float(tolerance_mm)
    else:
        raise InvalidInputError(f"tolerance_mm must be a finite number >= 0, got {tolerance_mm!r}")
    t = lap("grid", t_start)

    G = grasp_grid(poly, grid.xs, grid.ys, grid.thetas, pin_radius)
    t = lap("landscape", t)

    flat_minima = _local_minima(G)
    # symmetric configurations have equal g up to rounding noise: order ties by cell, not by the noise
    values = np.round(G.ravel()[flat_minima], 9)
    flat_minima = flat_minima[np.lexsort((flat_minima, values))]
    t = lap("minima", t)

    cells, sigmas, reasons, starts, lengths, region_buf = _flood_all(G, flat_minima, tolerance)
    nx, ny, nt = grid.shape
    basins = []
    for cell, sigma, reason, start, length in zip(cells, sigmas, reasons, starts, lengths, strict=True):
        ijk = (int(cell) // (ny * nt), (int(cell) // nt) % ny, int(cell) % nt)
        basins.append(
            Basin(
                cell=ijk,
                X0=grid.config(ijk),
                g0=float(G[ijk]),
                sigma=float(sigma),
                stop_reason=_STOP_NAMES[int(reason)],
                region=region_buf[start : start + length],
                volume=float(length) * grid.cell_volume,
            )
        )
    t = lap("floods", t)

    sym = symmetry(poly, symmetry_tolerance)
    families = _group_families(basins, grid, sym, tolerance)
    t = lap("families", t)

    primary: Basin | None = None
    section: Section | None = None
    if families:
        status, reason = CageStatus.CAGED, ""
        primary = families[0].representative
        section = basin_section(primary, grid, G, tolerance)
    else:
        status = CageStatus.NO_CAGE
        reason = (
            f"no basin of g is deeper than the tolerance delta = {tolerance:.3g} mm on the "
            f"{nx} x {ny} x {nt} grid: squeezing drives the object out (or the grid cannot resolve it)"
        )
    lap("section", t)
    timings["total"] = 1e3 * (time.perf_counter() - t_start)
    return CagingResult(
        status=status,
        reason=reason,
        polygon=poly,
        centroid_input=centroid,
        pin_radius=float(pin_radius),
        grid=grid,
        tolerance=tolerance,
        landscape=G,
        families=tuple(families),
        primary=primary,
        section=section,
        symmetry=sym,
        timings_ms=timings,
    )
