"""verify_caging: the suggested starts and sampled configurations, judged against the basins."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

pytest.importorskip("pymunk", reason="pymunk (the optional physics dependency) is not installed")

from app.core.geometry import FloatArray
from app.core.pins import pin_configurations
from app.errors import InvalidInputError
from app.physics import Outcome, Verification, sample_section, verify_caging
from app.physics.verify import _inside
from tests.physics.conftest import physics_caging


def _doc(v: Verification) -> dict[str, Any]:  # the verification without its timings
    doc = v.to_dict(samples=True)
    doc.pop("time_s")
    doc.pop("median_squeeze_ms")
    for s in doc["samples"]:
        s.pop("wall_ms")
    return doc


def test_verification_is_deterministic_for_a_seed() -> None:
    result = physics_caging("star5")
    pins = pin_configurations(result)
    a = verify_caging(result, pins, 6, 6, seed=11)
    b = verify_caging(result, pins, 6, 6, seed=11)
    c = verify_caging(result, pins, 6, 6, seed=12)
    assert _doc(a) == _doc(b)
    assert [s.X for s in a.samples] != [s.X for s in c.samples]
    assert not a.truncated and len(a.samples) == a.planned == 2 + 6 + 6


def test_samples_lie_inside_or_outside_the_section() -> None:
    result = physics_caging("mug_top")
    assert result.section is not None
    rng = np.random.default_rng(0)
    inside = sample_section(result, 50, rng)
    outside = sample_section(result, 50, rng, outside=True)
    assert inside.shape == outside.shape == (50, 3)
    assert np.all(inside[:, 1] == result.section.y0)
    theta0 = result.section.thetas[len(result.section.thetas) // 2]

    def unwrap(X: FloatArray) -> FloatArray:  # (x, theta) with theta unwrapped about the section's theta0
        theta = theta0 + np.remainder(X[:, 2] - theta0 + np.pi, 2 * np.pi) - np.pi
        return np.column_stack([X[:, 0], theta])

    assert _inside(result.section, unwrap(inside)).all()
    assert not _inside(result.section, unwrap(outside)).any()


def test_the_time_budget_bounds_the_verification() -> None:
    result = physics_caging("rectangle")
    v = verify_caging(result, pin_configurations(result), 20, 20, time_budget_s=1e-6)
    assert v.truncated and len(v.samples) < v.planned
    assert v.time_s < 2.0


def test_bad_arguments_are_refused() -> None:
    result = physics_caging("square")
    pins = pin_configurations(result)
    with pytest.raises(InvalidInputError, match="time_budget_s"):
        verify_caging(result, pins, time_budget_s=0.0)
    with pytest.raises(InvalidInputError, match="n_inside"):
        verify_caging(result, pins, n_inside=-1)
    with pytest.raises(InvalidInputError, match="start mode"):
        verify_caging(result, pins, mode="nowhere")  # type: ignore[arg-type]


def test_a_result_without_a_cage_verifies_nothing() -> None:
    result = physics_caging("knife")
    assert result.primary is None
    v = verify_caging(result, [], 5, 5)
    assert v.samples == () and v.inside_x0_rate is None and v.to_dict()["n_inside"] == 0


# The bar: at least 98 % of the starts sampled inside the primary section end at X0, on the
# convex and mildly non-convex shapes (docs/method.md, "Physics verification", has every shape).
BAR_SHAPES = ("square", "rectangle", "ellipse_mouse", "hexagon", "L_connector", "mug_top", "cup_side")


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["contact", "far"])
def test_starts_inside_the_section_end_at_X0_on_convex_and_mildly_non_convex_shapes(mode: str) -> None:
    hits = n = 0
    for name in BAR_SHAPES:
        result = physics_caging(name)
        v = verify_caging(result, pin_configurations(result), 50, 0, seed=1, mode=mode)  # type: ignore[arg-type]
        assert v.starts_ok, (name, [(s.kind, s.outcome.value) for s in v.starts])
        hits += sum(s.outcome is Outcome.CAGED for s in v.samples if s.kind == "inside")
        n += v.n_inside
        assert v.inside_x0_rate is not None and v.inside_x0_rate >= 0.9, (name, v.outcomes)
    assert n == 50 * len(BAR_SHAPES)
    assert hits / n >= 0.98


@pytest.mark.slow
def test_a_stable_grasp_on_a_concavitys_lip_fails_as_documented() -> None:
    # the tests' 50 x 50 L: X0 balances a pin on the inner corner; physically it wedges (docs/method.md)
    result = physics_caging("l_shape_15")
    v = verify_caging(result, pin_configurations(result), 10, 0, seed=1)
    assert v.inside_x0_rate is not None and v.inside_x0_rate <= 0.2
    assert Outcome.WEDGED.value in v.outcomes["inside"]
