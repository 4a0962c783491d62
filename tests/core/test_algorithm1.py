"""Algorithm 1 on the 2-D slice against the 3-D caging set (SPEC §3, "Algorithm 1 as printed")."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from app.core.algorithm1 import (
    _flood,
    _label_periodic,
    _slice,
    algorithm1_as_printed,
    crosscheck,
    flood_slice,
    slice_iou,
)
from app.core.caging import CagingResult, basin_section, caging_set
from app.errors import InvalidInputError
from tests import shapes

GRID = (81, 81, 180)
REFERENCE_SHAPES = Path(__file__).resolve().parents[1] / "golden" / "reference_caging" / "shapes"


def _reference(name: str) -> Callable[[], shapes.FloatArray]:
    def load() -> shapes.FloatArray:
        data = json.loads((REFERENCE_SHAPES / f"{name}.json").read_text())
        return np.asarray(data["points"], dtype=np.float64)

    return load


SHAPES: dict[str, Callable[[], shapes.FloatArray]] = {
    **shapes.GOLDEN,
    "piston": _reference("piston"),
    "mug_top": _reference("mug_top"),
    "knife": shapes.knife,
}


@cache
def _result(name: str) -> CagingResult:
    return caging_set(SHAPES[name](), 0.0, GRID)


# --- the seam ------------------------------------------------------------------------------------


def test_label_periodic_merges_components_across_the_theta_seam() -> None:
    mask = np.zeros((5, 8), dtype=bool)
    mask[1, 0] = True  # meets (2, 7) diagonally across the seam
    mask[2, 7] = True
    mask[4, 3] = True
    labels = _label_periodic(mask)
    assert labels[1, 0] == labels[2, 7] != 0
    assert labels[4, 3] not in (0, labels[1, 0])
    assert (labels[~mask] == 0).all()


def test_label_periodic_keeps_rows_two_apart_separate_across_the_seam() -> None:
    mask = np.zeros((5, 8), dtype=bool)
    mask[0, 0] = True
    mask[2, 7] = True
    labels = _label_periodic(mask)
    assert labels[0, 0] != labels[2, 7]


def test_an_infeasible_cell_makes_exits_of_its_neighbours_across_the_seam() -> None:
    result = _result("square")
    assert result.primary is not None
    ix0, iy0, it0 = result.primary.cell
    nt = result.grid.shape[2]
    G = result.landscape.copy()
    G[ix0 + 5, iy0, (it0 - nt // 2) % nt] = np.inf  # section column 0
    s = _slice(dataclasses.replace(result, landscape=G))
    assert s.exits[ix0 + 4 : ix0 + 7, -1].all()
    assert s.exits[ix0 + 4 : ix0 + 7, 1].all()
    assert not s.exits[ix0 + 5, 0]  # the infeasible cell itself is no exit: nothing stands there
    assert not s.exits[ix0 + 5, -2]


def test_slice_iou_is_the_ratio_of_cell_counts() -> None:
    a = np.zeros((4, 6), dtype=bool)
    b = np.zeros((4, 6), dtype=bool)
    a[0, :4] = True
    b[0, 2:] = True
    assert slice_iou(a, b) == 2 / 6
    assert slice_iou(a, a) == 1.0
    assert slice_iou(np.zeros_like(a), np.zeros_like(a)) == 1.0
    with pytest.raises(InvalidInputError, match="one shape"):
        slice_iou(a, b[:, :5])


# --- flood the 2-D slice -------------------------------------------------------------------------


def _members(result: CagingResult) -> list[CagingResult]:
    """The result re-centred on each member of its primary family (symmetric copies of one grasp)."""
    grid, G, delta = result.grid, result.landscape, result.tolerance
    return [
        dataclasses.replace(result, primary=b, section=basin_section(b, grid, G, delta))
        for b in result.families[0].members
    ]


@pytest.mark.parametrize("name", ["square", "rectangle", "ellipse"])
def test_flood_slice_agrees_with_the_3d_section_on_convex_shapes(name: str) -> None:
    """IoU >= 0.98 up to symmetry: against the member of the primary family that matches best.

    Up to symmetry because two passes of equal height (mirror images) bound these basins: either
    flood spills over one of them first, by tie order, and keeps the few cells within delta below
    sigma* beyond it; that puts the spill on one side of the slice or the other (the ellipse's primary
    member: IoU 0.95, its half-turn image: 1.0). The next test pins the residue down.
    """
    result = _result(name)
    best = 0.0
    for member in _members(result):
        assert member.section is not None
        flooded = flood_slice(member)
        assert flooded.mask.shape == member.section.mask.shape
        best = max(best, slice_iou(flooded.mask, member.section.mask))
    assert best >= 0.98


@pytest.mark.parametrize("name", ["square", "rectangle", "ellipse", "hexagon", "star"])
def test_flood_slice_differs_from_the_3d_section_only_at_the_spill_level(name: str) -> None:
    result = _result(name)
    assert result.primary is not None
    assert result.section is not None
    delta = result.tolerance
    flooded = flood_slice(result)
    sigma_3d = result.primary.sigma
    assert abs(flooded.sigma - sigma_3d) <= delta
    g = _slice(result).g
    differ = flooded.mask ^ result.section.mask
    assert (g[differ] >= min(flooded.sigma, sigma_3d) - delta).all()
    assert (g[differ] <= max(flooded.sigma, sigma_3d)).all()
    grid = result.grid
    assert flooded.area == pytest.approx(flooded.mask.sum() * grid.dx * grid.dtheta)


def test_flood_slice_cannot_see_a_pass_off_the_slice() -> None:
    """The triangle's 3-D basin spills over a pass at y != y0: in its slice the flood rises well past
    sigma* to the next pass it can see, and the two sets barely overlap (SPEC: agreement on convex
    shapes is the rule, not a guarantee)."""
    result = _result("triangle")
    assert result.primary is not None
    assert result.section is not None
    flooded = flood_slice(result)
    assert flooded.stop_reason == "pass"
    assert flooded.sigma > result.primary.sigma + 4 * result.tolerance
    assert slice_iou(flooded.mask, result.section.mask) < 0.1
    assert not (result.section.mask & ~flooded.mask).any()


def test_flood_slice_holds_x0_and_stays_below_its_spill_level() -> None:
    result = _result("ellipse")
    s = _slice(result)
    flooded = flood_slice(result)
    assert flooded.mask[s.seed]
    assert (s.g[flooded.mask] <= flooded.sigma).all()
    assert not (flooded.mask & s.exits).any()


# --- as printed ----------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["square", "rectangle", "ellipse", "star", "l_shape", "piston", "mug_top"])
def test_as_printed_never_stops_at_a_pass(name: str) -> None:
    """Its level curve opens only at an exit, which the 3-D flood reaches no later than any pass.

    The last closed level lies within one step below the escape level of the slice's lake (the
    flood with the passes switched off), and that escape level is at least sigma* of the 3-D flood.
    """
    result = _result(name)
    assert result.primary is not None
    step = result.tolerance / 4
    printed = algorithm1_as_printed(result, step)
    lake, escape_level, reason = _flood(_slice(result), np.inf)
    assert printed.stop_reason == reason == "escape"
    assert printed.sigma < escape_level <= printed.sigma + step
    assert printed.sigma + step >= result.primary.sigma
    # ...and it is a subset of that lake, below its own level
    s = _slice(result)
    assert not (printed.mask & ~lake).any()
    assert (s.g[printed.mask] <= printed.sigma).all()
    assert printed.mask[s.seed]


@pytest.mark.parametrize("name", ["square", "rectangle", "ellipse", "star", "piston", "mug_top"])
def test_as_printed_floods_over_the_pass_into_neighbouring_basins(name: str) -> None:
    """Past the pass that stops the 3-D flood, the slice's lake takes in the neighbouring basins."""
    result = _result(name)
    assert result.primary is not None
    assert result.primary.stop_reason == "pass"
    printed = algorithm1_as_printed(result)
    assert printed.sigma > result.primary.sigma
    assert printed.area > 2 * flood_slice(result).area


@pytest.mark.parametrize("name", ["star", "piston", "mug_top"])
def test_as_printed_disagrees_more_than_flood_slice_on_non_convex_shapes(name: str) -> None:
    result = _result(name)
    check = crosscheck(result)
    assert check["iou_as_printed"] < check["iou_flood_slice"]
    # SPEC §3 measures 0.001-0.6 for the printed version
    assert check["iou_as_printed"] <= 0.6
    assert check["sigma_as_printed"] >= check["sigma_3d"]


def test_as_printed_converges_to_the_lake_as_the_step_shrinks() -> None:
    result = _result("square")
    lake, escape_level, _ = _flood(_slice(result), np.inf)
    fine = algorithm1_as_printed(result, result.tolerance / 64)
    coarse = algorithm1_as_printed(result, 4 * result.tolerance)
    assert escape_level - fine.sigma <= result.tolerance / 64
    assert coarse.sigma <= fine.sigma
    assert not (coarse.mask & ~fine.mask).any()
    assert slice_iou(fine.mask, lake) >= 0.95


def test_crosscheck_reports_both_methods() -> None:
    result = _result("rectangle")
    assert result.primary is not None
    check = crosscheck(result)
    assert check["sigma_3d"] == result.primary.sigma
    assert check["sigma_flood_slice"] == flood_slice(result).sigma
    assert check["sigma_as_printed"] == algorithm1_as_printed(result).sigma
    assert 0.0 <= check["iou_as_printed"] < check["iou_flood_slice"] <= 1.0


# --- inputs --------------------------------------------------------------------------------------


def test_no_cage_is_refused_with_the_reason() -> None:
    result = _result("knife")
    assert result.primary is None
    for method in (flood_slice, algorithm1_as_printed, crosscheck):
        with pytest.raises(InvalidInputError, match="no_cage"):
            method(result)


@pytest.mark.parametrize("step", [0.0, -1.0, float("nan"), float("inf")])
def test_as_printed_refuses_a_bad_step(step: float) -> None:
    with pytest.raises(InvalidInputError, match="step"):
        algorithm1_as_printed(_result("square"), step)
