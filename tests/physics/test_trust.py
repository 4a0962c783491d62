"""trust_regime: which caging sets the physics verified (pure: runs without the engine)."""

from __future__ import annotations

import numpy as np
import pytest

from app.physics.trust import CONVEX_SOLIDITY, cliff_ratio, solidity, trust_regime
from tests.physics.conftest import physics_caging


def test_convex_and_mildly_non_convex_results_are_trusted() -> None:
    for name in ("square", "ellipse_mouse", "piston", "star5", "mug_top"):
        result = physics_caging(name)
        verdict = trust_regime(result.polygon, result)
        assert verdict["trusted"], (name, verdict)
        assert verdict["reason"] == "" and verdict["checked"] == "result"
        ratio = cliff_ratio(result)
        assert ratio is not None and ratio < 3


def test_a_stable_grasp_on_a_concavitys_lip_is_flagged() -> None:
    for name in ("l_shape_15", "u_deep_slot"):
        result = physics_caging(name)
        verdict = trust_regime(result.polygon, result)
        assert not verdict["trusted"], name
        assert "lip" in verdict["reason"] and verdict["cliff_ratio"] > 20


def test_without_the_result_only_nearly_convex_polygons_are_trusted() -> None:
    square = np.array([[0, 0], [40, 0], [40, 40], [0, 40]], dtype=float)
    assert trust_regime(square) == {
        "trusted": True,
        "solidity": 1.0,
        "reason": "",
        "thin_part_cells": pytest.approx(trust_regime(square)["thin_part_cells"]),
        "cliff_ratio": None,
        "checked": "polygon",
    }
    ell = physics_caging("l_shape_15").polygon
    verdict = trust_regime(ell)
    assert not verdict["trusted"] and "solidity" in verdict["reason"]
    assert solidity(ell) == pytest.approx(1275 / 1887.5)
    assert solidity(ell) < CONVEX_SOLIDITY


def test_parts_thinner_than_the_grid_resolves_are_flagged() -> None:
    # a 240 mm knife seen from its side: a 2 mm blade, 1-2 cells of the budget-capped grid
    side = np.array([[-64, -9], [26, -9], [26, -1], [176, -1], [176, 1], [26, 1], [26, 9], [-64, 9]], float)
    verdict = trust_regime(side)
    assert not verdict["trusted"] and verdict["thin_part_cells"] < 4 and "grid cells" in verdict["reason"]
