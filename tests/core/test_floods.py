"""Minima and floods (SPEC §3): the compiled scan and priority floods against the heapq twin."""

from __future__ import annotations

import math
from collections import Counter
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from app.core.caging import _STOP_NAMES, _flood_all, _is_exit, _local_minima, caging_set, make_grid
from app.core.geometry import polygon_centroid
from app.core.grasping import grasp_grid
from tests import shapes
from tests.twins import SlowBasin, slow_floods

FloatArray = NDArray[np.float64]

# The kernel leaves the far side of a pass out of the flooded region (see ``slow_floods``).
KERNEL_DROPS_BEYOND_PASS = True


def reference_floods(G: FloatArray, delta: float) -> list[SlowBasin]:
    """The twin, with the kernel's rule for the far side of a pass."""
    return slow_floods(G, delta, drop_beyond_pass=KERNEL_DROPS_BEYOND_PASS)


def fast_floods(G: FloatArray, delta: float) -> list[SlowBasin]:
    """The compiled scan and floods, minima in the twin's order (g, flat index), in the twin's format."""
    flat_minima = _local_minima(G)
    flat_minima = flat_minima[np.lexsort((flat_minima, G.ravel()[flat_minima]))]
    cells, sigmas, reasons, starts, lengths, region = _flood_all(G, flat_minima, delta)
    basins = []
    for cell, sigma, reason, start, length in zip(cells, sigmas, reasons, starts, lengths, strict=True):
        ijk = np.unravel_index(int(cell), G.shape)
        basins.append(
            SlowBasin(
                cell=(int(ijk[0]), int(ijk[1]), int(ijk[2])),
                g0=float(G[ijk]),
                sigma=float(sigma),
                reason=_STOP_NAMES[int(reason)],
                region={int(c) for c in region[start : start + length]},
            )
        )
    return basins


def by_cell(basins: list[SlowBasin]) -> dict[tuple[int, int, int], SlowBasin]:
    return {b["cell"]: b for b in basins}


def assert_same_basins(fast: list[SlowBasin], slow: list[SlowBasin]) -> None:
    """Exactly the same kept basins: minima, g0, sigma*, stop reason and flooded cells."""
    fast_by_cell, slow_by_cell = by_cell(fast), by_cell(slow)
    assert len(fast_by_cell) == len(fast)
    assert set(fast_by_cell) == set(slow_by_cell)
    for cell, expected in slow_by_cell.items():
        actual = fast_by_cell[cell]
        assert actual["g0"] == expected["g0"], cell
        assert actual["sigma"] == expected["sigma"], cell
        assert actual["reason"] == expected["reason"], cell
        assert actual["region"] == expected["region"], cell


def signature(basins: list[SlowBasin], decimals: int = 9) -> Counter[tuple[Any, ...]]:
    """(g0, sigma*, reason, size) of each basin, g rounded: what does not depend on which of several
    minima that differ only by rounding noise represents a basin."""
    return Counter(
        (round(b["g0"], decimals), round(b["sigma"], decimals), b["reason"], len(b["region"])) for b in basins
    )


def without_ties(G: FloatArray, seed: int = 0) -> FloatArray:
    """G plus distinct offsets below 1e-7 mm, 1e-11 apart: every finite value unique, so is the pop order."""
    rng = np.random.default_rng(seed)
    out = G + 1e-7 * rng.permutation(G.size).reshape(G.shape) / G.size
    finite_values = out[np.isfinite(out)]
    assert np.unique(finite_values).size == finite_values.size
    return out


def assert_scan_matches(G: FloatArray) -> None:
    """``_is_exit`` at every finite cell and ``_local_minima`` against the reference scan."""
    expected_exit, expected_min = scan_reference(G)
    exit_ = np.zeros(G.shape, dtype=bool)
    for ix, iy, it in zip(*np.nonzero(np.isfinite(G)), strict=True):
        exit_[ix, iy, it] = _is_exit(G, int(ix), int(iy), int(it))
    np.testing.assert_array_equal(exit_, expected_exit)
    np.testing.assert_array_equal(_local_minima(G), np.flatnonzero(expected_min))


def scan_reference(G: FloatArray) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Exit cells and local minima by explicit neighbour shifts (no separable trick)."""
    nx, ny, _ = G.shape
    padded = np.pad(G, ((1, 1), (1, 1), (0, 0)), constant_values=np.nan)
    finite_cell = np.isfinite(G)
    any_inf = np.zeros(G.shape, dtype=bool)
    not_above = np.ones(G.shape, dtype=bool)
    for a in (-1, 0, 1):
        for b in (-1, 0, 1):
            for c in (-1, 0, 1):
                nb = np.roll(padded, -c, axis=2)[1 + a : 1 + a + nx, 1 + b : 1 + b + ny]
                any_inf |= np.isinf(nb)
                not_above &= np.isnan(nb) | (nb >= G)
    edge = np.zeros(G.shape, dtype=bool)
    edge[[0, -1], :, :] = True
    edge[:, [0, -1], :] = True
    exit_ = finite_cell & (edge | any_inf)
    return exit_, finite_cell & ~exit_ & not_above


# ---------------------------------------------------------------------------------------------------
# landscapes from real polygons


POLYGON_CASES = [
    (name, shape, pin_radius)
    for name in ("square", "rectangle", "triangle", "hexagon", "ellipse", "l_shape", "star")
    for shape, pin_radius in (((21, 21, 24), 0.0), ((15, 15, 16), 0.0), ((15, 15, 16), 2.0))
]


def polygon_landscape(name: str, shape: tuple[int, int, int], pin_radius: float) -> tuple[FloatArray, float]:
    """g on the ``make_grid`` grid of a canonical shape in its object frame, and delta = dx + dy."""
    polygon = shapes.GOLDEN[name]()
    polygon = polygon - polygon_centroid(polygon)
    grid = make_grid(polygon, pin_radius, shape)
    return grasp_grid(polygon, grid.xs, grid.ys, grid.thetas, pin_radius), grid.dx + grid.dy


@pytest.mark.parametrize(("name", "shape", "pin_radius"), POLYGON_CASES)
def test_scan_on_polygons(name: str, shape: tuple[int, int, int], pin_radius: float) -> None:
    G, _ = polygon_landscape(name, shape, pin_radius)
    assert_scan_matches(G)


@pytest.mark.parametrize(("name", "shape", "pin_radius"), POLYGON_CASES)
def test_floods_on_polygons(name: str, shape: tuple[int, int, int], pin_radius: float) -> None:
    """Tie-free copy of the landscape: the compiled floods are the twin's, cell for cell."""
    G, delta = polygon_landscape(name, shape, pin_radius)
    G = without_ties(G)
    assert_same_basins(fast_floods(G, delta), reference_floods(G, delta))


@pytest.mark.parametrize(("name", "shape", "pin_radius"), POLYGON_CASES)
def test_floods_on_polygons_with_ties(name: str, shape: tuple[int, int, int], pin_radius: float) -> None:
    """The landscape as computed: symmetric shapes give exactly equal g at mirrored cells, and both
    heaps pop equal g in cell order, so even the regions at the spill level agree."""
    G, delta = polygon_landscape(name, shape, pin_radius)
    assert_same_basins(fast_floods(G, delta), reference_floods(G, delta))


@pytest.mark.parametrize(("name", "shape", "pin_radius"), POLYGON_CASES)
def test_caging_set_basins_are_the_twins(name: str, shape: tuple[int, int, int], pin_radius: float) -> None:
    """The pipeline's basins (all family members) against the twin on the pipeline's own landscape.

    ``caging_set`` orders minima by g rounded to 1e-9 mm, so among images whose g differs by rounding
    noise it may pick another representative cell than the twin: compare the signatures.
    """
    result = caging_set(shapes.GOLDEN[name](), pin_radius, shape)
    basins = [
        SlowBasin(
            cell=b.cell,
            g0=b.g0,
            sigma=b.sigma,
            reason=b.stop_reason,
            region={int(c) for c in b.region},
        )
        for family in result.families
        for b in family.members
    ]
    assert signature(basins) == signature(reference_floods(result.landscape, result.tolerance))


def test_square_basins() -> None:
    """SPEC §3: the 40 mm square is grasped flat (g0 = 2 a) at four quarter-turn-related angles."""
    a = 40.0
    G, delta = polygon_landscape("square", (21, 21, 24), 0.0)
    slow = reference_floods(G, delta)
    assert_same_basins(fast_floods(G, delta), slow)
    assert sorted(b["cell"] for b in slow) == [(10, 10, it) for it in (0, 6, 12, 18)]
    for b in slow:
        assert b["g0"] == pytest.approx(2 * a)
        # the pass at 45 deg lies at 2 sqrt(2) a; this coarse grid under-estimates it (SPEC §3)
        assert 2 * a + delta < b["sigma"] <= 2 * math.sqrt(2) * a


# ---------------------------------------------------------------------------------------------------
# random landscapes


def smooth_landscape(shape: tuple[int, int, int], seed: int, n_modes: int, n_inf: int) -> FloatArray:
    """A bowl plus ``n_modes`` random products of cosines (periodic in theta) plus a little noise, with
    ``n_inf`` infeasible cells."""
    nx, ny, nt = shape
    rng = np.random.default_rng(seed)
    x = np.linspace(-1, 1, nx)[:, None, None]
    y = np.linspace(-1, 1, ny)[None, :, None]
    t = (2 * math.pi * np.arange(nt) / nt)[None, None, :]
    G = rng.uniform(0, 3) * (x**2 + y**2) + np.zeros(shape)
    for _ in range(n_modes):
        kx, ky = rng.uniform(0, 4, size=2)
        m = rng.integers(0, 4)
        phase = rng.uniform(0, 2 * math.pi, size=3)
        G += rng.normal() * np.cos(kx * x + phase[0]) * np.cos(ky * y + phase[1]) * np.cos(m * t + phase[2])
    G += 0.05 * rng.normal(size=shape)
    G.ravel()[rng.choice(G.size, size=min(n_inf, G.size), replace=False)] = math.inf
    return G


@st.composite
def landscapes(draw: st.DrawFn) -> FloatArray:
    """A smooth random (nx, ny, nt) landscape, 3 to 12 cells a side, with up to 4 infeasible cells."""
    shape = (draw(st.integers(3, 12)), draw(st.integers(3, 12)), draw(st.integers(3, 12)))
    return smooth_landscape(
        shape, draw(st.integers(0, 2**32 - 1)), draw(st.integers(1, 6)), draw(st.integers(0, 4))
    )


@st.composite
def symmetric_landscapes(draw: st.DrawFn) -> FloatArray:
    """A random landscape made exactly quarter-turn symmetric: the minimum over each cell's 4 images.

    The images of G under (ix, iy, it) -> (n-1-iy, ix, it + nt/4) are G'[n-1-iy, ix, it + nt/4] =
    G[ix, iy, it], that is rot90 over (x, y) and a roll by nt/4 in theta. The minimum is continuous,
    so the landscape stays smooth, and it is bit-for-bit invariant.
    """
    n, nt = draw(st.integers(3, 11)), 4 * draw(st.integers(1, 3))
    G = smooth_landscape(
        (n, n, nt), draw(st.integers(0, 2**32 - 1)), draw(st.integers(1, 6)), draw(st.integers(0, 2))
    )
    images = [G]
    for _ in range(3):
        images.append(np.roll(np.rot90(images[-1], 1, axes=(0, 1)), nt // 4, axis=2))
    return np.minimum.reduce(images)  # type: ignore[no-any-return]


@settings(max_examples=200, deadline=None)
@given(G=landscapes())
def test_scan_on_random_landscapes(G: FloatArray) -> None:
    assert_scan_matches(G)


deltas = st.one_of(st.just(0.0), st.floats(0.0, 1.0, allow_nan=False))


@settings(max_examples=200, deadline=None)
@given(G=landscapes(), delta=deltas)
def test_floods_on_random_landscapes(G: FloatArray, delta: float) -> None:
    assert_same_basins(fast_floods(G, delta), reference_floods(G, delta))


@settings(max_examples=150, deadline=None)
@given(G=symmetric_landscapes(), delta=deltas)
def test_floods_on_symmetric_landscapes(G: FloatArray, delta: float) -> None:
    """Exact quarter-turn symmetry: exact ties between each cell's four images."""
    _, _, nt = G.shape
    np.testing.assert_array_equal(np.roll(np.rot90(G, 1, axes=(0, 1)), nt // 4, axis=2), G)
    assert_same_basins(fast_floods(G, delta), reference_floods(G, delta))


def test_floods_that_outgrow_the_first_buffers() -> None:
    """A bowl filling most of a 41 x 41 x 40 grid: its flood overflows the first region buffer (4,096
    cells) and its frontier the first heap (4,096 entries), so ``_flood_all`` grows both and floods
    again; the result is still the twin's, cell for cell."""
    nx, nt = 41, 40
    x = np.linspace(-1, 1, nx)[:, None, None]
    t = (2 * math.pi * np.arange(nt) / nt)[None, None, :]
    G = without_ties(x**2 + x.reshape(1, -1, 1) ** 2 + 0.01 * np.cos(t) + np.zeros((nx, nx, nt)))
    fast = fast_floods(G, 0.0)
    assert max(len(b["region"]) for b in fast) > 4 * 4096
    assert_same_basins(fast, reference_floods(G, 0.0))


def test_scan_with_more_minima_than_its_first_buffer() -> None:
    """White noise on 30 x 30 x 30 cells has about a thousand local minima, past the 256 that
    ``_local_minima`` first makes room for."""
    G = np.random.default_rng(7).normal(size=(30, 30, 30))
    assert len(_local_minima(G)) > 256
    assert_scan_matches(G)
