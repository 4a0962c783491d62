from __future__ import annotations

import json
from typing import Any

import pytest

from app.core.shape import ShapeContextSettings
from app.errors import InvalidInputError


def test_defaults_are_spec_section_5() -> None:
    s = ShapeContextSettings()
    assert (s.n_points, s.n_radial, s.n_angular) == (100, 5, 12)
    assert (s.r_inner, s.r_outer) == (1 / 8, 2.0)
    assert s.n_bins == s.n_radial * s.n_angular


def test_as_dict_is_json_and_round_trips() -> None:
    s = ShapeContextSettings(n_points=60, matching="hungarian", mirror=True)
    assert ShapeContextSettings(**json.loads(json.dumps(s.as_dict()))) == s


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"n_points": 2}, "n_points"),
        ({"n_points": 50.0}, "n_points"),
        ({"n_radial": 0}, "n_radial"),
        ({"n_angular": True}, "n_angular"),
        ({"r_inner": 0.0}, "r_inner"),
        ({"r_inner": 3.0}, "r_outer"),
        ({"r_outer": float("nan")}, "r_outer"),
        ({"rotation_invariant": 1}, "rotation_invariant"),
        ({"mirror": "yes"}, "mirror"),
        ({"matching": "greedy"}, "matching"),
        ({"sc_cost": "mean"}, "sc_cost"),
        ({"outlier_cost": -0.1}, "outlier_cost"),
        ({"dummy_fraction": 1.5}, "dummy_fraction"),
        ({"tps_iterations": -1}, "tps_iterations"),
        ({"tps_regularisation": float("inf")}, "tps_regularisation"),
        ({"bending_weight": -1.0}, "bending_weight"),
        ({"tangent_weight": 2.0}, "tangent_weight"),
    ],
)
def test_invalid_settings_name_the_parameter(kwargs: dict[str, Any], name: str) -> None:
    with pytest.raises(InvalidInputError, match=name):
        ShapeContextSettings(**kwargs)
