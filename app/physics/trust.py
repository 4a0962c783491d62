"""When can a caging set be trusted? The regime the physics verification measured (docs/method.md).

Pure numpy over the core: no engine needed, so the service can flag every result.

The simulated squeezes (``cagenet validate``, 50 shapes) fail in two situations, and both are visible
without the engine:

* **X0 on a cliff of g.** For a non-convex object the outermost crossing jumps where an axis passes a
  concavity's lip, and g with it. A stable grasp sitting on such a lip (a point pin balanced on the
  inner corner of an L, or at the mouth of a U's slot) is no grasp in practice: a real pin of any
  thickness, or the smallest slip, drops into the concavity, where g's outermost-crossing model no
  longer applies (the pin is held by the pocket's walls). Measured with point pins: 0 of 50 starts
  inside the 50 x 50 L's section ended at X0 (41 wedged), and the U's stable start itself escaped;
  there g changes by 44 and 40 delta within 1 % of l of X0, against at most 2.4 delta on the 47
  shapes that verified. With 2 mm pins both grasps move off the lip (ratios 0.7 and 2.2) and verify.
* **Thin parts below the grid.** A part thinner than a few grid cells (a knife on its side: a 2 mm
  blade, 1.6 cells of the budget-capped grid) is not resolved: the grid's basin, no deeper than the
  tolerance, is no basin of the continuous g, and the object slides on (none of 50 starts came to
  rest). Every other shape's thinnest part spans at least 8 cells.

Solidity (area over convex-hull area) is reported too: both cliffs measured were on shapes of solidity
below 0.8, but most such shapes (a star at 0.49, a cross at 0.61, an E at 0.68) verified at 98-100 %,
so solidity alone would flag far more than fails. Without the caging result only the polygon is
known: then a shape is trusted only when nearly convex (solidity >= 0.9) with resolved thin parts.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from app.core.caging import CagingResult, make_grid
from app.core.geometry import _convex_hull, as_polygon, polygon_area, polygon_centroid, thinnest_part
from app.core.grasping import check_pin_radius, grasp_function

__all__ = [
    "CLIFF_RATIO_MAX",
    "CONVEX_SOLIDITY",
    "THIN_PART_CELLS_MIN",
    "cliff_ratio",
    "solidity",
    "trust_regime",
]

CONVEX_SOLIDITY = 0.9  # "nearly convex": every shape at or above verified, with or without the result
THIN_PART_CELLS_MIN = 4.0  # the thinnest part must span this many grid cells
CLIFF_RATIO_MAX = 5.0  # g may change by at most this many delta within 1 % of l of X0
CLIFF_STEP = 0.01  # of l: the probe distance around X0 (and the pin-radius increase)


def solidity(polygon: ArrayLike) -> float:
    """Area over the convex hull's area: 1 for a convex polygon."""
    poly = as_polygon(polygon)
    return abs(polygon_area(poly)) / abs(polygon_area(_convex_hull(poly)))


def cliff_ratio(result: CagingResult) -> float | None:
    """How far g jumps next to the primary X0, in units of the tolerance delta.

    g is probed at X0 moved by 1 % of l along x and y, turned by 0.01 rad, and with the pins 1 % of l
    thicker; the largest |g - g0| over delta. A smooth or kinked minimum gives about 1 (the probe's own
    slope: 2 x 0.01 l per pair); a pin on a concavity's lip gives tens. None without a caging set.
    """
    if result.primary is None:
        return None
    step = CLIFF_STEP * result.scale_mm
    X0 = np.array(result.primary.X0, dtype=np.float64)
    moves = np.array(
        [[step, 0, 0], [-step, 0, 0], [0, step, 0], [0, -step, 0], [0, 0, CLIFF_STEP], [0, 0, -CLIFF_STEP]]
    )
    g = grasp_function(result.polygon, X0 + moves, result.pin_radius)
    thicker = grasp_function(result.polygon, X0[None], result.pin_radius + step)
    jump = float(np.max(np.abs(np.concatenate([g, thicker]) - result.primary.g0)))
    return jump / result.tolerance if result.tolerance > 0 else math.inf


def trust_regime(
    polygon: ArrayLike, result: CagingResult | None = None, *, pin_radius: float = 0.0
) -> dict[str, Any]:
    """Is ``polygon``'s caging set in the regime the physics verified? For the service to flag results.

    Parameters
    ----------
    polygon : (N, 2) mm, any frame
    result : the polygon's ``caging_set``, when computed: enables the cliff check and uses its grid
    pin_radius : mm, for the grid when ``result`` is None

    Returns
    -------
    {"trusted": bool, "solidity": float, "reason": str ("" when trusted), "thin_part_cells": float,
    "cliff_ratio": float | None, "checked": "polygon" | "result"}
    """
    poly = as_polygon(polygon)
    sol = abs(polygon_area(poly)) / abs(polygon_area(_convex_hull(poly)))
    if result is None:
        grid = make_grid(poly - polygon_centroid(poly), check_pin_radius(pin_radius))
    else:
        grid = result.grid
    thinnest = thinnest_part(poly) if grid.thinnest_mm is None else grid.thinnest_mm
    cells = thinnest / min(grid.dx, grid.dy)
    ratio = None if result is None else cliff_ratio(result)
    reasons = []
    if cells < THIN_PART_CELLS_MIN:
        reasons.append(
            f"its thinnest part spans {cells:.1f} grid cells (< {THIN_PART_CELLS_MIN:g}): the grid does not "
            "resolve it, and a basin there may not exist"
        )
    if result is None:
        if sol < CONVEX_SOLIDITY:
            reasons.append(
                f"it is non-convex (solidity {sol:.2f} < {CONVEX_SOLIDITY:g}): trusted only once the "
                "caging result passes the cliff check"
            )
    elif ratio is not None and ratio > CLIFF_RATIO_MAX:
        reasons.append(
            f"g jumps by {ratio:.1f} delta within {100 * CLIFF_STEP:g} % of l of X0: the stable grasp sits "
            "on a concavity's lip, where a real pin drops in and wedges"
        )
    return {
        "trusted": not reasons,
        "solidity": sol,
        "reason": "; ".join(reasons),
        "thin_part_cells": cells,
        "cliff_ratio": ratio,
        "checked": "polygon" if result is None else "result",
    }
