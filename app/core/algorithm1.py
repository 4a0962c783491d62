"""The paper's Algorithm 1 on the 2-D slice y = y0, kept as a cross-check of the 3-D caging set (SPEC §3).

Su et al. (2019), Algorithm 1, grows the caging set in the (x, theta) slice through the stable grasp
X0: starting at sigma = g(X0) it raises sigma by a finite step, takes the connected component of
{g <= sigma} that holds X0, and stops when the level curve stops being closed (the component reaches
the x edge of the domain or an infeasible cell); the caging set is the last closed component.

Two 2-D methods are provided, both on the slice of ``CagingResult.primary`` and with masks in the
column order of ``CagingResult.section.mask`` (theta unwrapped about theta0):

* ``algorithm1_as_printed``: the algorithm as printed. It has no notion of a pass, so once the water
  in the slice rises over the saddle into a neighbouring basin it keeps going and floods that basin
  as well, until the whole connected lake escapes.
* ``flood_slice``: a priority flood restricted to the slice with the 3-D flood's rules (escape at an
  exit cell, stop at a pass deeper than the tolerance delta).

In both, a slice cell is an exit when it lies on the x edge or has an infeasible cell among its eight
slice neighbours (theta wraps around): the 2-D algorithm sees only its slice, so neighbours at other y
do not count. Every such exit is also an exit of the 3-D flood.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

# scipy ships no type information and pyproject.toml has no override for it yet
from scipy import ndimage

from app.core.caging import Basin, CagingResult
from app.core.geometry import FloatArray
from app.errors import InvalidInputError

__all__ = [
    "Slice2D",
    "algorithm1_as_printed",
    "crosscheck",
    "flood_slice",
    "slice_iou",
]

BoolArray = NDArray[np.bool_]

_EIGHT = np.ones((3, 3), dtype=bool)


@dataclass(frozen=True)
class Slice2D:
    """A caging set computed in the 2-D slice y = y0 through X0.

    Attributes
    ----------
    mask : (nx, nt) bool
        The cells of the set; rows are x indices, column j is theta index (it0 + j - nt // 2) % nt,
        the order of ``CagingResult.section.mask``.
    sigma : float, mm
        The level of the set: the last closed level (as printed) or the spill level (flood).
    stop_reason : str
        ``"escape"`` (the set would reach an exit cell), ``"pass"`` (the flood crossed a pass deeper
        than delta) or ``"enclosed"`` (the slice ran out of feasible cells without either).
    area : float, mm rad
        ``mask.sum() * dx * dtheta``.
    """

    mask: BoolArray = field(repr=False)
    sigma: float
    stop_reason: str
    area: float


@dataclass(frozen=True)
class _Slice:
    """The primary basin's slice in section column order, with its exits and the seed cell X0."""

    g: FloatArray  # (nx, nt) mm, +inf infeasible
    exits: BoolArray  # (nx, nt)
    seed: tuple[int, int]
    g0: float
    cell_area: float  # mm rad


def _primary(result: CagingResult) -> Basin:
    if result.primary is None or result.section is None:
        raise InvalidInputError(
            f"result must have a primary basin (status caged), got status {result.status.value!r}"
            + (f": {result.reason}" if result.reason else "")
        )
    return result.primary


def _slice(result: CagingResult) -> _Slice:
    basin = _primary(result)
    grid = result.grid
    nt = grid.shape[2]
    ix0 = basin.cell[0]
    assert result.section is not None  # a primary basin always comes with its section
    # the section's column order, so masks compare cell by cell; being a rotation of the columns it
    # keeps theta periodic between the first and last column
    g = np.asarray(result.section.landscape_slice(result.landscape, grid), dtype=np.float64)
    infeasible = ~np.isfinite(g)
    near_infeasible = ndimage.maximum_filter(
        infeasible, footprint=_EIGHT, mode=("constant", "wrap"), cval=False
    )
    exits = near_infeasible & ~infeasible
    exits[0, :] |= ~infeasible[0, :]
    exits[-1, :] |= ~infeasible[-1, :]
    return _Slice(g, exits, (ix0, nt // 2), float(basin.g0), grid.dx * grid.dtheta)


def _label_periodic(mask: BoolArray) -> NDArray[np.int64]:
    """8-connected labels of an (nx, nt) mask whose columns wrap around; 0 is background.

    ``ndimage.label`` has no periodic boundary, so components that meet across the seam between the
    last and first column are merged afterwards.
    """
    labels_raw, n = ndimage.label(mask, structure=_EIGHT)
    labels = np.asarray(labels_raw, dtype=np.int64)
    if n == 0:
        return labels
    parent = np.arange(n + 1)

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = int(parent[i])
        return i

    first, last = labels[:, 0], labels[:, -1]
    for shift in (-1, 0, 1):
        # row i of the first column touches rows i - 1, i, i + 1 of the last one (8-connectivity)
        a = first[max(shift, 0) : len(first) + min(shift, 0)]
        b = last[max(-shift, 0) : len(last) + min(-shift, 0)]
        for la, lb in zip(a.tolist(), b.tolist(), strict=True):
            if la and lb:
                ra, rb = find(la), find(lb)
                if ra != rb:
                    parent[max(ra, rb)] = min(ra, rb)
    roots = np.array([find(i) for i in range(n + 1)], dtype=np.int64)
    return roots[labels]


def _component(mask: BoolArray, seed: tuple[int, int]) -> BoolArray:
    labels = _label_periodic(mask)
    label = labels[seed]
    if label == 0:
        return np.zeros_like(mask)
    return np.asarray(labels == label, dtype=bool)


def _flood(s: _Slice, delta: float) -> tuple[BoolArray, float, str]:
    """Priority flood of the slice from the seed, 8-connected, theta periodic.

    Mirrors the 3-D flood in caging.py: a popped cell more than ``delta`` below the water level has
    come over a pass (stop before it), a popped exit cell raises the level and stops the flood (the
    object escapes). ``delta = inf`` floods over every pass: the lake then grows until it escapes,
    which is what Algorithm 1 as printed converges to as its step goes to zero.
    """
    nx, nt = s.g.shape
    g = s.g
    filled = np.zeros((nx, nt), dtype=bool)
    seen = np.zeros((nx, nt), dtype=bool)
    parent: dict[tuple[int, int], tuple[int, int]] = {}
    order: list[tuple[int, int]] = []
    level = s.g0
    raise_at, raise_cell = 0, s.seed
    heap: list[tuple[float, int, int]] = [(s.g0, *s.seed)]
    seen[s.seed] = True
    reason = "enclosed"
    while heap:
        gv, ix, it = heapq.heappop(heap)
        if gv < level - delta:
            reason = "pass"
            break
        if gv > level:
            level, raise_at, raise_cell = gv, len(order), (ix, it)
        if s.exits[ix, it]:
            reason = "escape"
            break
        filled[ix, it] = True
        order.append((ix, it))
        for jx in range(max(ix - 1, 0), min(ix + 2, nx)):
            for c in (-1, 0, 1):
                jt = (it + c) % nt
                if seen[jx, jt]:
                    continue
                seen[jx, jt] = True
                if math.isfinite(g[jx, jt]):
                    parent[jx, jt] = (ix, it)
                    heapq.heappush(heap, (float(g[jx, jt]), jx, jt))
    if reason == "pass":
        # as in the 3-D flood: the cells downstream of the pass the flood stopped at are the far side
        beyond = {raise_cell}
        for cell in order[raise_at + 1 :]:
            if parent[cell] in beyond:
                beyond.add(cell)
                filled[cell] = False
    return filled, level, reason


def flood_slice(result: CagingResult) -> Slice2D:
    """The caging set of the primary basin flooded within its slice y = y0 (SPEC §3, "flood the 2-D
    slice").

    A priority flood from X0 through the (x, theta) slice, 8-connected with theta periodic, with the
    3-D flood's stopping rules and its tolerance delta = ``result.tolerance``.

    Parameters
    ----------
    result : CagingResult
        A caged result; its ``landscape`` (nx, ny, nt) mm and ``primary`` basin are used.

    Returns
    -------
    Slice2D
        ``mask`` (nx, nt) in section column order, ``sigma`` the spill level in mm.

    Raises
    ------
    InvalidInputError
        ``result`` has no primary basin (a no_cage outcome).
    """
    s = _slice(result)
    mask, sigma, reason = _flood(s, result.tolerance)
    return Slice2D(mask, float(sigma), reason, float(mask.sum()) * s.cell_area)


def algorithm1_as_printed(result: CagingResult, step: float | None = None) -> Slice2D:
    """Algorithm 1 of Su et al. (2019) as printed, on the primary basin's slice y = y0.

    sigma starts at g(X0) and rises by ``step``; at each level the connected component of
    {g <= sigma} holding X0 (8-connected, theta periodic) is taken, until it touches an exit cell
    (the x edge or an infeasible cell): the level curve is no longer closed. The caging set is the
    last closed component. Passes into other basins are not detected, so the set swallows every basin
    the slice connects below the escape level.

    Parameters
    ----------
    result : CagingResult
        A caged result; its ``landscape`` (nx, ny, nt) mm and ``primary`` basin are used.
    step : float or None, mm
        The level increment, > 0; None: ``result.tolerance / 4``, fine against the grid ripple.

    Returns
    -------
    Slice2D
        ``mask`` (nx, nt) in section column order; ``sigma`` the last closed level in mm, which lies
        within one ``step`` below the level at which the slice's lake escapes.

    Raises
    ------
    InvalidInputError
        ``result`` has no primary basin, or ``step`` is not a finite number > 0.
    """
    s = _slice(result)
    if step is None:
        step = result.tolerance / 4
    if not (math.isfinite(step) and step > 0):
        raise InvalidInputError(f"step must be a finite number > 0 mm, got {step!r}")
    top = float(s.g[np.isfinite(s.g)].max())
    sigma = s.g0
    closed = _component(s.g <= sigma, s.seed)
    reason = "enclosed"
    # the stepping is the paper's; k * step rather than repeated addition keeps the levels exact
    k = 0
    while sigma < top:
        k += 1
        level = s.g0 + k * step
        component = _component(s.g <= level, s.seed)
        if (component & s.exits).any():
            reason = "escape"
            break
        sigma, closed = level, component
    return Slice2D(closed, float(sigma), reason, float(closed.sum()) * s.cell_area)


def slice_iou(a_mask: NDArray[np.bool_], b_mask: NDArray[np.bool_]) -> float:
    """Intersection over union of two cell masks of one slice.

    Both masks share the grid, so counting cells equals measuring areas in the (x, theta) plane and in
    the normalised plane (x / l, theta) alike.

    Parameters
    ----------
    a_mask, b_mask : (nx, nt) bool
        Same shape and column order.

    Returns
    -------
    float
        |a & b| / |a | b| in [0, 1]; 1.0 when both are empty (the same, empty, set).
    """
    a = np.asarray(a_mask, dtype=bool)
    b = np.asarray(b_mask, dtype=bool)
    if a.shape != b.shape or a.ndim != 2:
        raise InvalidInputError(
            f"a_mask and b_mask must be 2-D masks of one shape, got {a.shape} and {b.shape}"
        )
    union = int(np.count_nonzero(a | b))
    if union == 0:
        return 1.0
    return int(np.count_nonzero(a & b)) / union


def crosscheck(result: CagingResult, step: float | None = None) -> dict[str, float]:
    """Both 2-D methods against the 3-D caging set's section at y = y0.

    Parameters
    ----------
    result : CagingResult
        A caged result.
    step : float or None, mm
        Passed to ``algorithm1_as_printed``.

    Returns
    -------
    dict
        ``sigma_3d`` (sigma* of the 3-D flood, mm), ``sigma_as_printed`` and ``iou_as_printed``,
        ``sigma_flood_slice`` and ``iou_flood_slice`` (IoU with ``result.section.mask``), and the
        areas ``area_3d``, ``area_as_printed``, ``area_flood_slice`` (mm rad, cells x dx x dtheta).
    """
    basin = _primary(result)
    assert result.section is not None  # _primary checked it; this narrows the type
    section = result.section.mask
    printed = algorithm1_as_printed(result, step)
    flooded = flood_slice(result)
    grid = result.grid
    return {
        "sigma_3d": basin.sigma,
        "sigma_as_printed": printed.sigma,
        "iou_as_printed": slice_iou(printed.mask, section),
        "sigma_flood_slice": flooded.sigma,
        "iou_flood_slice": slice_iou(flooded.mask, section),
        "area_3d": float(section.sum()) * grid.dx * grid.dtheta,
        "area_as_printed": printed.area,
        "area_flood_slice": flooded.area,
    }
