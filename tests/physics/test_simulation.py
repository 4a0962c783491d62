"""The squeeze in pymunk: rest poses, openings, escapes, the linkage, determinism (issue 8)."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("pymunk", reason="pymunk (the optional physics dependency) is not installed")

from app.core.geometry import polygon_area
from app.core.grasping import axis_contacts
from app.core.squeeze import SqueezeOutcome, classify_squeeze, squeeze
from app.errors import InvalidInputError
from app.physics import (
    Outcome,
    classify_simulation,
    convex_pieces,
    locate_rest,
    sample_section,
    simulate_squeeze,
)
from app.physics.simulation import SimulationSettings
from tests.physics.conftest import physics_caging

PIN = 2.0  # mm: a real pin, simulated at its own radius


def test_square_from_inside_its_section_ends_at_X0_with_the_pins_at_the_models_openings() -> None:
    result = physics_caging("square", PIN)
    assert result.primary is not None
    X0 = result.primary.X0
    model = axis_contacts(result.polygon, np.array([X0]), PIN)
    expected = (float(model.dx[0]), float(model.dy[0]))
    assert expected == pytest.approx((40 + 2 * PIN, 40 + 2 * PIN))
    starts = [X0, *map(tuple, sample_section(result, 6, np.random.default_rng(5)))]
    for X in starts:
        sim = simulate_squeeze(result.polygon, X, PIN)
        assert sim.at_rest and not sim.escaped, X
        assert classify_simulation(result, sim) is Outcome.CAGED, (X, sim.final)
        assert sim.final[0] == pytest.approx(X0[0], abs=0.05)
        assert sim.final[1] == pytest.approx(X0[1], abs=0.05)
        assert abs(math.remainder(sim.final[2] - X0[2], 2 * math.pi)) < 0.01
        # the pins rest where g says they touch, up to the engine's contact slop
        assert sim.openings == pytest.approx(expected, abs=0.1)
        assert sim.opening_error_mm < 0.1
        assert sim.asymmetry_mm < 0.1  # the linkage kept each pair at +-a
        rest = locate_rest(result, sim.final)
        assert rest.primary and rest.primary_family and rest.at_minimum


def test_a_start_outside_the_section_that_escapes_does_escape() -> None:
    result = physics_caging("square", PIN)
    assert result.primary is not None
    escaping = []
    for X in sample_section(result, 40, np.random.default_rng(3), outside=True):
        start = (float(X[0]), float(X[1]), float(X[2]))
        core = classify_squeeze(
            squeeze(result.polygon, start, result.grid, PIN), result.primary, result.grid, 1.0
        )
        if core is SqueezeOutcome.ESCAPED:
            escaping.append(start)
    assert len(escaping) >= 3
    for start in escaping[:3]:
        sim = simulate_squeeze(result.polygon, start, PIN)
        assert sim.escaped and sim.escape_reason, start
        assert classify_simulation(result, sim) is Outcome.ESCAPED


def test_an_axis_missing_the_object_at_the_start_is_an_escape() -> None:
    result = physics_caging("square", PIN)
    sim = simulate_squeeze(result.polygon, (100.0, 0.0, 0.0), PIN)
    assert sim.escaped and sim.steps == 0 and "start" in sim.escape_reason


def test_the_simulation_is_deterministic() -> None:
    result = physics_caging("piston")
    X = (-5.0, -8.0, -0.3)
    a = simulate_squeeze(result.polygon, X, 0.0, "far")
    b = simulate_squeeze(result.polygon, X, 0.0, "far")
    assert (a.final, a.openings, a.steps, a.touch_config) == (b.final, b.openings, b.steps, b.touch_config)


def test_point_pins_are_simulated_at_the_minimum_radius() -> None:
    result = physics_caging("square")
    sim = simulate_squeeze(result.polygon, result.primary.X0 if result.primary else (0, 0, 0), 0.0)
    assert sim.pin_radius == pytest.approx(SimulationSettings().min_pin_radius * 40.0)
    assert sim.openings == pytest.approx((40 + 2 * sim.pin_radius,) * 2, abs=0.1)


def test_the_far_mode_starts_both_pairs_equally_wide_and_the_first_pair_shoves() -> None:
    result = physics_caging("piston")
    X = (-10.0, -8.1, -0.2)  # inside the section: the x-pair (the head's sides) is nearer
    far = simulate_squeeze(result.polygon, X, 0.0, "far")
    assert far.start_openings[0] == far.start_openings[1] > 2 * math.hypot(*result.polygon.max(axis=0))
    assert far.first_touch in ("x", "y") and far.touch_config is not None
    assert math.hypot(far.touch_config[0] - X[0], far.touch_config[1] - X[1]) > 1.0  # shoved before
    contact = simulate_squeeze(result.polygon, X, 0.0, "contact")
    assert contact.start_openings[0] != contact.start_openings[1]


def test_convex_pieces_cover_the_polygon_counter_clockwise() -> None:
    for name in ("star5", "cup_side", "e_shape", "mug_top"):
        result = physics_caging(name)
        pieces = convex_pieces(result.polygon)
        assert all(polygon_area(p) > 0 for p in pieces)
        assert sum(polygon_area(p) for p in pieces) == pytest.approx(polygon_area(result.polygon), rel=1e-9)


def test_bad_arguments_are_refused() -> None:
    result = physics_caging("square")
    with pytest.raises(InvalidInputError, match="start mode"):
        simulate_squeeze(result.polygon, (0, 0, 0), 0.0, "sideways")  # type: ignore[arg-type]
    with pytest.raises(InvalidInputError, match="finite"):
        simulate_squeeze(result.polygon, (math.nan, 0, 0), 0.0)
    with pytest.raises(InvalidInputError, match="pin_radius"):
        simulate_squeeze(result.polygon, (0, 0, 0), -1.0)
