"""The built-in meshes: closed volumes of realistic size."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.knowledge.meshes import ObjectSpec, builtin_objects

ACROSS_CORNERS_M10 = 16.0 * 2 / math.sqrt(3)  # hexagon head 16 mm across flats

# (x, y, z) extents in mm of each instance as built, from the dimensions in the docstrings
EXPECTED_EXTENTS = {
    "polyhedral_block": (60.0, 40.0, 30.0),
    "cup": (65.0, 50.0, 60.0),
    "hex_bolt_m10x30": (ACROSS_CORNERS_M10, 16.0, 6.4 + 30.0),
    "hex_bolt_m10x50": (ACROSS_CORNERS_M10, 16.0, 6.4 + 50.0),
    "hex_bolt_m10x80": (ACROSS_CORNERS_M10, 16.0, 6.4 + 80.0),
    "piston": (50.0, 50.0, 45.0 + 40.0),
    "mouse": (115.0, 62.0, 38.0),
    "mug": (105.0, 80.0, 95.0),
    "knife": (150.0 + 90.0, 25.0, 18.0),
}


def _instances(*sets: str) -> list[tuple[str, ObjectSpec, int]]:
    return [
        (name, spec, k)
        for s in sets
        for spec in builtin_objects(s)
        for k, (name, _) in enumerate(spec.instances)
    ]


def test_sets() -> None:
    paper = [s.name for s in builtin_objects("paper")]
    novel = [s.name for s in builtin_objects("novel")]
    parts = [s.name for s in builtin_objects("parts")]
    extended = [s.name for s in builtin_objects("extended")]
    assert paper == ["polyhedral_block", "cup", "hex_bolt", "piston"]
    assert novel == ["mouse", "mug", "knife"]
    assert len(parts) >= 20
    assert extended == paper + parts
    assert len(set(extended + novel)) == len(extended) + len(novel)  # unique, and no novel object is known
    with pytest.raises(KeyError):
        builtin_objects("everything")


@pytest.mark.parametrize(
    ("name", "spec", "k"),
    _instances("paper", "novel", "parts"),
    ids=lambda v: v if isinstance(v, str) else "",
)
def test_meshes_are_closed_volumes_of_plausible_size(name: str, spec: ObjectSpec, k: int) -> None:
    mesh = spec.instances[k][1]
    assert mesh.is_watertight and mesh.is_volume
    extents = np.sort(np.asarray(mesh.extents))
    assert extents[0] >= 1.0 and extents[-1] <= 250.0  # hand-sized parts, in mm (not m, not inches)
    # dense enough to be a solid part: mass fraction of the bounding box between 5 and 100 %
    assert 0.05 <= mesh.volume / np.prod(extents) <= 1.0


@pytest.mark.parametrize("name", sorted(EXPECTED_EXTENTS))
def test_paper_and_novel_dimensions(name: str) -> None:
    meshes = {n: m for s in builtin_objects("paper") + builtin_objects("novel") for n, m in s.instances}
    # the mouse's footprint is egg-shaped: its widest point is slightly off the middle (62.4 mm)
    np.testing.assert_allclose(meshes[name].extents, EXPECTED_EXTENTS[name], atol=0.5)
