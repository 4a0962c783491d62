"""Shared fixtures: caging results computed once per session, golden data locations."""

from __future__ import annotations

import json
import os
from functools import cache
from pathlib import Path

import numpy as np

# The tests' in-process apps skip the worker warm-up, whose background caging would make /readyz
# answer 503 for the first second of every app (tests/api/test_warmup.py tests it). Live servers
# (tests/live.py) get no CAGENET_ variable from here and warm up as a deployment does.
os.environ.setdefault("CAGENET_WARM_UP", "false")

from app.core.caging import CagingResult, caging_set

GOLDEN_DIR = Path(__file__).parent / "golden"
REFERENCE_DIR = GOLDEN_DIR / "reference_caging"
REFERENCE_SHAPES = sorted(p.stem for p in (REFERENCE_DIR / "shapes").glob("*.json"))


def reference_points(name: str) -> np.ndarray:
    return np.asarray(json.loads((REFERENCE_DIR / "shapes" / f"{name}.json").read_text())["points"], float)


def reference_result(name: str) -> dict:  # type: ignore[type-arg]
    return json.loads((REFERENCE_DIR / f"{name}.json").read_text())  # type: ignore[no-any-return]


@cache
def cached_caging(
    name: str, grid: tuple[int, int, int] = (81, 81, 180), pin_radius: float = 0.0
) -> CagingResult:
    """Caging set of a reference shape (by name) or a tests.shapes.GOLDEN shape ("golden:<name>")."""
    from tests import shapes

    golden = name.startswith("golden:")
    points = shapes.GOLDEN[name.split(":", 1)[1]]() if golden else reference_points(name)
    return caging_set(points, pin_radius=pin_radius, grid_shape=grid)
