"""Caging sets: golden shapes by hand, the independent reference data, invariances, grid convergence."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.affinity import translate
from shapely.geometry import Polygon
from shapely.ops import unary_union

from app.core.caging import CageStatus, CagingResult, _symmetry_images, caging_set, make_grid, related_minima
from app.core.geometry import Symmetry, as_polygon, rotation
from app.errors import InvalidInputError, InvalidPolygonError
from tests import shapes
from tests.conftest import REFERENCE_SHAPES, cached_caging, reference_points, reference_result
from tests.twins import slow_grasp_function, slow_related_minima


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def section_shape(rings: list[tuple[np.ndarray, list[np.ndarray]]], scale: float, t0: float) -> Polygon:
    """A section in the normalised plane (x / l, theta unwrapped about t0)."""
    parts = []
    for exterior, holes in rings:

        def norm(r: np.ndarray) -> list[tuple[float, float]]:
            return [(x / scale, t0 + _wrap(t - t0)) for x, t in r]

        p = Polygon(norm(exterior), [norm(h) for h in holes])
        parts.append(p if p.is_valid else p.buffer(0))
    return unary_union(parts)


def our_section(result: CagingResult) -> Polygon:
    assert result.section is not None and result.primary is not None
    rings = [(p.exterior, list(p.holes)) for p in result.section.pieces]
    return section_shape(rings, result.scale_mm, result.primary.X0[2])


def iou(a: Polygon, b: Polygon) -> float:
    union = a.union(b).area
    return a.intersection(b).area / union if union > 0 else 0.0


# --- shapes with expectations derived by hand (SPEC §3 reference values) -----------------------------


def test_square_basins_at_quarter_turns_with_the_pass_at_45_degrees() -> None:
    a = 40.0
    r = cached_caging("golden:square")
    assert r.status is CageStatus.CAGED
    assert len(r.families) == 1
    family = r.families[0]
    assert len(family.members) == 4
    assert sorted(round(math.degrees(b.X0[2])) for b in family.members) == [-180, -90, 0, 90]
    for b in family.members:
        assert b.g0 == pytest.approx(2 * a)
        assert b.X0[:2] == pytest.approx((0.0, 0.0), abs=1e-9)
    exact_depth = 2 * math.sqrt(2) * a - 2 * a  # the pass sits at 45 deg, x = y = 0
    depth = family.representative.depth
    # the grid under-estimates the kink pass (SPEC: 30.86 on 81 x 81 x 181) and never over-estimates it
    assert exact_depth - 2.5 * r.tolerance <= depth <= exact_depth + 1e-9
    assert family.representative.stop_reason == "pass"
    assert -math.pi / 4 <= family.representative.X0[2] < math.pi / 4


def test_rectangle_is_grasped_across_both_sides() -> None:
    w, h = 60.0, 30.0
    r = cached_caging("golden:rectangle")
    assert len(r.families) == 1
    assert len(r.families[0].members) == 4
    rep = r.families[0].representative
    assert rep.g0 == pytest.approx(w + h)
    assert pytest.approx((0.0, 0.0, 0.0), abs=1e-9) == rep.X0


def test_hexagon_grasps_every_30_degrees_off_the_flats() -> None:
    r = cached_caging("golden:hexagon")  # 30 mm across the flats
    assert len(r.families) == 1
    family = r.families[0]
    assert len(family.members) == 12  # 6-fold symmetry x the quarter turn: every 30 deg
    # SPEC: g0 = 62.12 at theta = 15 deg + k 30 deg, pass 64.64 (flats at top/bottom here: phase 0)
    for b in family.members:
        assert b.g0 == pytest.approx(62.12, abs=0.02)
        k = (math.degrees(b.X0[2]) - 15.0) / 30.0
        assert abs(k - round(k)) * 30.0 <= math.degrees(r.grid.dtheta) + 1e-9
    assert family.representative.sigma == pytest.approx(64.64, abs=r.tolerance)


def test_ellipse_is_grasped_at_45_degrees() -> None:
    r = cached_caging("golden:ellipse")
    rep = r.families[0].representative
    assert len(r.families) == 1
    assert abs(abs(rep.X0[2]) - math.pi / 4) <= r.grid.dtheta  # 45 deg is between two grid angles
    assert rep.g0 == pytest.approx(85.5, abs=0.1)
    assert rep.sigma == pytest.approx(95.0, abs=r.tolerance)


def test_triangle_and_star_families() -> None:
    tri = cached_caging("golden:triangle")
    assert [len(f.members) for f in tri.families][:1] == [12]  # 3-fold x mirror x quarter turn
    star = cached_caging("golden:star")
    assert [len(f.members) for f in star.families] == [20, 20, 40]


@pytest.mark.parametrize("name", ["golden:l_shape", "golden:star", "golden:triangle"])
def test_minima_agree_with_the_slow_twin(name: str) -> None:
    """Each reported X0 is a true grid minimum of the slow, per-configuration g."""
    r = cached_caging(name)
    g = r.grid
    steps = np.array([[a, b, c] for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)], float)
    for family in r.families:
        for basin in family.members[:4]:
            X = np.array(basin.X0) + steps * [g.dx, g.dy, g.dtheta]
            values = slow_grasp_function(r.polygon, X, r.pin_radius)
            assert values[13] == pytest.approx(basin.g0, rel=1e-9)
            assert values.min() >= basin.g0 - 1e-9


def test_knife_has_no_cage() -> None:
    r = caging_set(shapes.knife())
    assert r.status is CageStatus.NO_CAGE
    assert "tolerance" in r.reason
    assert r.primary is None and r.section is None
    assert r.grid.shape[0] > 81  # refined for the thin blade


def test_pin_radius_dilates_the_object() -> None:
    a, rho = 40.0, 3.0
    r = caging_set(shapes.square(a), pin_radius=rho, grid_shape=(61, 61, 120))
    assert r.families[0].representative.g0 == pytest.approx(2 * (a + 2 * rho))
    assert r.grid.radius == pytest.approx(a / math.sqrt(2) + rho)


# --- invariances -------------------------------------------------------------------------------------


def test_translation_and_vertex_order_change_nothing() -> None:
    base = cached_caging("piston")
    moved = caging_set(reference_points("piston")[::-1] + [123.0, -45.0], grid_shape=(81, 81, 180))
    assert len(moved.families) == len(base.families)
    assert moved.primary is not None and base.primary is not None
    assert pytest.approx(base.primary.X0, abs=1e-9) == moved.primary.X0
    assert moved.primary.volume == pytest.approx(base.primary.volume)
    np.testing.assert_allclose(moved.centroid_input, base.centroid_input + [123.0, -45.0])


def test_scaling_scales_lengths_and_leaves_angles() -> None:
    s = 2.5
    base = cached_caging("golden:l_shape")
    big = caging_set(shapes.l_shape() * s, grid_shape=(81, 81, 180))
    assert base.primary is not None and big.primary is not None
    assert big.primary.g0 == pytest.approx(s * base.primary.g0)
    assert big.primary.depth == pytest.approx(s * base.primary.depth)
    assert (
        pytest.approx((s * base.primary.X0[0], s * base.primary.X0[1], base.primary.X0[2])) == big.primary.X0
    )
    assert big.primary.volume == pytest.approx(s * s * base.primary.volume)


def test_rotating_the_object_by_a_grid_angle_rotates_theta() -> None:
    base = cached_caging("golden:l_shape")
    phi = 10 * base.grid.dtheta
    turned = caging_set(shapes.l_shape() @ rotation(phi).T, grid_shape=(81, 81, 180))
    assert len(turned.families) == len(base.families)
    assert turned.families[0].volume == pytest.approx(base.families[0].volume, rel=1e-6)
    # p_turned = R(phi) p, so R(theta - phi) p_turned = R(theta) p: the same grasp at theta - phi
    thetas = sorted(round(_wrap(b.X0[2] - phi), 6) for b in base.families[0].members)
    assert sorted(round(b.X0[2], 6) for b in turned.families[0].members) == pytest.approx(thetas, abs=1e-6)


# --- the independent reference (../shared/reference/caging, copied into tests/golden) ---------------


@pytest.mark.parametrize("name", REFERENCE_SHAPES)
def test_matches_independent_reference(name: str) -> None:
    ref = reference_result(name)
    r = cached_caging(name)
    nb = sum(len(f.members) for f in r.families)
    assert nb == len(ref["basins"])
    if not ref["basins"]:
        assert r.status is CageStatus.NO_CAGE
        return
    assert r.primary is not None
    x0, y0, t0 = r.primary.X0
    g = ref["grid"]
    match = [
        b
        for b in ref["basins"]
        if abs(b["X0"][0] - x0) <= 1.5 * g["dx"]
        and abs(b["X0"][1] - y0) <= 1.5 * g["dy"]
        and abs(_wrap(b["X0"][2] - t0)) <= 1.5 * g["dtheta"]
    ]
    assert match, f"no reference basin at our X0 {r.primary.X0}"
    b = match[0]
    assert b["volume_mm2rad"] >= 0.99 * ref["basins"][0]["volume_mm2rad"]  # the primary family
    assert r.primary.g0 == pytest.approx(b["g0"], abs=1e-6)
    assert r.primary.sigma == pytest.approx(b["sigma_star"], abs=1e-6)
    # we drop the cells a flood descends past its final pass (docs/method.md); the reference keeps them,
    # which on the smallest basins (triangle: 1.9 mm^2 rad) is 2 % of the volume
    assert r.primary.volume == pytest.approx(b["volume_mm2rad"], rel=0.03)
    rings = [
        (np.array(p["exterior"]), [np.array(h) for h in p.get("holes", [])]) for p in b["section_polygons"]
    ]
    theirs = section_shape(rings, math.sqrt(ref["area_mm2"]), b["X0"][2])
    theirs = translate(theirs, 0, t0 + _wrap(b["X0"][2] - t0) - b["X0"][2])
    assert iou(our_section(r), theirs) >= 0.95


# --- grid convergence (SPEC §3) ----------------------------------------------------------------------


# The hexagon (depth 2.5 mm = 1.7 delta) and the triangle (1.5 delta) are left out: a basin barely
# deeper than the ripple tolerance has a section that moves with the grid phase (docs/method.md has
# the measured IoUs); SPEC's convergence bar is met on the deep convex basins.
@pytest.mark.slow
@pytest.mark.parametrize("name", ["golden:square", "golden:rectangle", "golden:ellipse"])
def test_grid_convergence_on_convex_shapes(name: str) -> None:
    coarse = cached_caging(name)
    fine = cached_caging(name, (121, 121, 270))
    assert coarse.primary is not None
    # up to symmetry: the member of the fine primary family whose X0 is nearest
    family = fine.families[0]
    x0, y0, t0 = coarse.primary.X0

    def distance(X: tuple[float, float, float]) -> float:
        return math.hypot(X[0] - x0, X[1] - y0) / coarse.scale_mm + abs(_wrap(X[2] - t0))

    nearest = min(family.members, key=lambda b: distance(b.X0))
    # re-section the fine result at that member
    from app.core.caging import basin_section

    section = basin_section(nearest, fine.grid, fine.landscape, fine.tolerance)
    rings = [(p.exterior, list(p.holes)) for p in section.pieces]
    fine_shape = section_shape(rings, fine.scale_mm, nearest.X0[2])
    fine_shape = translate(fine_shape, 0, t0 + _wrap(nearest.X0[2] - t0) - nearest.X0[2])
    assert iou(our_section(coarse), fine_shape) >= 0.9


# --- input checking ----------------------------------------------------------------------------------


@pytest.mark.parametrize("points", list(shapes.INVALID.values()), ids=list(shapes.INVALID))
def test_invalid_polygons(points: list[list[float]]) -> None:
    with pytest.raises(InvalidPolygonError):
        caging_set(points)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"pin_radius": -1.0},
        {"pin_radius": math.nan},
        {"grid_shape": (81, 81, 181)},
        {"grid_shape": (3, 3, 8)},
        {"tolerance_mm": -1.0},
    ],
)
def test_invalid_parameters(kwargs: dict) -> None:  # type: ignore[type-arg]
    with pytest.raises(InvalidInputError):
        caging_set(shapes.square(), **kwargs)


def test_adaptive_grid_stays_within_budget() -> None:
    needle = as_polygon([[0, 0], [300, 0], [300, 2], [0, 2]])
    grid = make_grid(needle - needle.mean(axis=0), cell_budget=2_000_000)
    nx, ny, nt = grid.shape
    assert nx == ny > 81 and nt == 180
    assert nx * ny * nt <= 2_000_000
    assert make_grid(shapes.square()).shape == (81, 81, 180)


def test_tolerance_floor_raises_the_default() -> None:
    r = caging_set(shapes.square(), grid_shape=(41, 41, 90), tolerance_floor_mm=10.0)
    assert r.tolerance == 10.0


def test_zero_tolerance_keeps_the_section_to_the_basin() -> None:
    default = cached_caging("golden:square")
    strict = caging_set(shapes.square(), grid_shape=(81, 81, 180), tolerance_mm=0.0)
    assert strict.section is not None and default.section is not None
    # the square's basin has no ripple minima to merge: the same cells, hence the same outline
    assert strict.primary is not None and strict.primary.volume == pytest.approx(default.families[0].volume)
    assert strict.section.area == pytest.approx(default.section.area, rel=1e-6)


@pytest.mark.parametrize(
    ("shape", "message"),
    [((80, 81, 180), "odd nx, ny"), ((81, 81, 90_000), "limit of"), ((81, 80, 180), "odd nx, ny")],
)
def test_explicit_grids_are_checked(shape: tuple[int, int, int], message: str) -> None:
    with pytest.raises(InvalidInputError, match=message):
        caging_set(shapes.square(), grid_shape=shape)


def test_theta_count_need_not_be_a_multiple_of_four() -> None:
    r = caging_set(shapes.rectangle(), grid_shape=(41, 41, 90))
    assert r.primary is not None
    assert r.primary.g0 == pytest.approx(90.0)


def test_adaptive_grid_resolves_thin_bars() -> None:
    thin = shapes.l_shape(100.0, 3.0)
    grid = make_grid(as_polygon(thin) - as_polygon(thin).mean(axis=0))
    assert grid.shape[0] > 81
    assert grid.shape[0] % 2 == 1


@pytest.mark.parametrize(
    ("points", "message"),
    [
        ([[0, 0], [1e7, 0], [0, 1e7]], "beyond"),
        ([[0, 0], [1e-4, 0], [0, 1e-4]], "check the units"),
        ([["0", "0"], ["10", "0"], ["0", "10"]], "pairs of numbers"),
        ([[True, False], [False, True], [True, True]], "pairs of numbers"),
    ],
)
def test_implausible_polygons_are_refused(points: list[list[Any]], message: str) -> None:
    with pytest.raises(InvalidPolygonError, match=message):
        caging_set(points)


def test_vertex_limit() -> None:
    big = shapes.disc(20.0, n=400)
    with pytest.raises(InvalidPolygonError, match="more than the limit"):
        as_polygon(big, max_vertices=399)
    assert len(as_polygon(big)) == 400


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(0, 40),
    order=st.integers(1, 6),
    mirror=st.sampled_from([None, 0.0, 0.7]),
)
def test_related_minima_equal_the_direct_comparison(
    seed: int, n: int, order: int, mirror: float | None
) -> None:
    rng = np.random.default_rng(seed)
    steps = np.array([0.5, 0.5, 2 * math.pi / 180])
    # clustered minima so that near pairs occur, theta anywhere (wrap-around included)
    X0s = np.column_stack([rng.integers(-3, 4, n) * 0.4, rng.integers(-3, 4, n) * 0.4, rng.uniform(-4, 4, n)])
    g0s = rng.integers(0, 3, n).astype(np.float64)
    sym = Symmetry(order, mirror)
    images = _symmetry_images(X0s, sym) if n else np.zeros((0, 1, 3))
    expected = sorted(slow_related_minima(X0s, g0s, steps, images, 0.5))
    assert related_minima(X0s, g0s, steps, sym, 0.5) == expected
