"""Squeeze check: starts inside the caging set end at its stable grasp (>= 99 %)."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.path import Path as MplPath

from app.core.caging import CagingResult, caging_set
from app.core.grasping import grasp_function
from app.core.squeeze import SqueezeOutcome, classify_squeeze, squeeze
from tests import shapes
from tests.conftest import cached_caging
from tests.twins import numpy_squeeze


def sample_section(result: CagingResult, n: int, rng: np.random.Generator, inside: bool = True) -> np.ndarray:
    """``n`` (x, theta) points uniform inside (or outside, within the slice) the primary section."""
    assert result.section is not None
    paths = [(MplPath(p.exterior), [MplPath(h) for h in p.holes]) for p in result.section.pieces]
    grid = result.grid
    if inside:
        rings = np.vstack([p.exterior for p in result.section.pieces])
        lo, hi = rings.min(axis=0), rings.max(axis=0)
    else:
        lo = np.array([grid.xs[1], result.section.thetas[0]])
        hi = np.array([grid.xs[-2], result.section.thetas[-1]])
    out: list[np.ndarray] = []
    while len(out) < n:
        cand = rng.uniform(lo, hi, size=(4 * n, 2))
        hit = np.zeros(len(cand), bool)
        for outer, holes in paths:
            h = outer.contains_points(cand)
            for hole in holes:
                h &= ~hole.contains_points(cand)
            hit |= h
        out.extend(cand[hit if inside else ~hit])
    return np.array(out[:n])


@pytest.mark.parametrize(
    "name", ["golden:square", "golden:ellipse", "mug_top", "piston", "star5", "cup_side"]
)
def test_starts_inside_the_section_end_at_the_stable_grasp(name: str) -> None:
    r = cached_caging(name)
    assert r.primary is not None and r.section is not None
    rng = np.random.default_rng(7)
    starts = sample_section(r, 120, rng)
    outcomes = [
        classify_squeeze(
            squeeze(r.polygon, (x, r.section.y0, t), r.grid, r.pin_radius), r.primary, r.grid, r.tolerance
        )
        for x, t in starts
    ]
    caged = sum(o is SqueezeOutcome.CAGED for o in outcomes)
    assert caged >= 0.99 * len(starts), f"{caged} of {len(starts)}"


def test_descent_never_goes_uphill_and_ends_at_a_local_minimum() -> None:
    r = cached_caging("piston")
    assert r.section is not None
    start = (r.grid.xs[30], r.section.y0, 0.3)
    result = squeeze(r.polygon, start, r.grid)
    assert np.all(np.diff(result.g_path) < 0)
    step = np.abs(np.diff(result.path, axis=0))
    assert np.all(step <= 0.5 * np.array([r.grid.dx, r.grid.dy, r.grid.dtheta]) + 1e-12)


@pytest.mark.parametrize("name", ["mug_top", "piston", "star5"])
def test_starts_outside_are_classified_by_where_they_end(name: str) -> None:
    r = cached_caging(name)
    assert r.primary is not None and r.section is not None
    rng = np.random.default_rng(11)
    seen = set()
    for x, t in sample_section(r, 40, rng, inside=False):
        sq = squeeze(r.polygon, (x, r.section.y0, t), r.grid, r.pin_radius)
        outcome = classify_squeeze(sq, r.primary, r.grid, r.tolerance)
        seen.add(outcome)
        final = np.array(sq.final)
        if outcome is SqueezeOutcome.ESCAPED:
            assert sq.escaped
        elif outcome is SqueezeOutcome.OTHER_MINIMUM:
            # it rests where no small move descends, away from this basin's stable grasp
            assert not sq.escaped
            assert (
                np.abs(final[:2] - np.array(r.primary.X0[:2])).max() > 2 * r.grid.dx
                or abs(np.remainder(final[2] - r.primary.X0[2] + np.pi, 2 * np.pi) - np.pi)
                > 2 * r.grid.dtheta
            )
    assert SqueezeOutcome.OTHER_MINIMUM in seen or SqueezeOutcome.ESCAPED in seen


def test_knife_escapes() -> None:
    r = caging_set(shapes.knife(), grid_shape=(61, 61, 120))
    outcomes = []
    for t in np.linspace(-0.3, 0.3, 7):
        sq = squeeze(r.polygon, (0.0, 5.0, float(t)), r.grid)
        outcomes.append(sq.escaped)
    assert sum(outcomes) >= 5


def test_start_where_an_axis_misses_escapes_at_once() -> None:
    r = cached_caging("golden:square")
    sq = squeeze(r.polygon, (0.0, r.grid.radius * 0.99, 0.0), r.grid)
    assert sq.escaped
    assert len(sq.path) == 1


@pytest.mark.parametrize("name", ["golden:square", "mug_top", "piston", "knife"])
def test_the_compiled_descent_takes_the_reference_path_exactly(
    name: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Every step of the compiled search equals the numpy one, including the random polls, which it
    draws ahead in batches (one poll's worth here, so that it runs out and must resume)."""
    monkeypatch.setattr("app.core.squeeze._NORMALS_AHEAD", 1)
    result = cached_caging(name)
    rng = np.random.default_rng(5)
    radius = result.grid.radius
    for seed in range(6):
        x, y = rng.uniform(-0.4 * radius, 0.4 * radius, 2)
        start = (float(x), float(y), float(rng.uniform(-np.pi, np.pi)))
        expected, escaped = numpy_squeeze(result.polygon, start, result.grid, result.pin_radius, seed)
        got = squeeze(result.polygon, start, result.grid, result.pin_radius, seed=seed)
        assert got.escaped == escaped
        np.testing.assert_array_equal(got.path, expected)
        np.testing.assert_array_equal(got.g_path, grasp_function(result.polygon, expected, result.pin_radius))
