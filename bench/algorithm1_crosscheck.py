"""Algorithm 1 on the 2-D slice against the 3-D caging set, over the reference and test shapes.

Prints a markdown table: per shape the 3-D spill level sigma*, and for the paper's Algorithm 1 as
printed and for the "flood the 2-D slice" variant their level and their IoU with the 3-D section at
y = y0 (SPEC §3). Grid 81 x 81 x 180, pin radius 0, delta = dx + dy.

Run from the repository root: ``python bench/algorithm1_crosscheck.py``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
# the test shapes live in the tests package, which is not installed: reach it from the checkout
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from app.core.algorithm1 import crosscheck  # noqa: E402
from app.core.caging import CageStatus, caging_set  # noqa: E402
from tests.shapes import GOLDEN, FloatArray  # noqa: E402

GRID = (81, 81, 180)
REFERENCE_SHAPES = ROOT / "tests" / "golden" / "reference_caging" / "shapes"


def shapes_mm() -> dict[str, FloatArray]:
    """The 11 reference shapes, then tests/shapes.GOLDEN; (N, 2) float64 mm each."""
    out: dict[str, FloatArray] = {}
    for path in sorted(REFERENCE_SHAPES.glob("*.json")):
        out[path.stem] = np.asarray(json.loads(path.read_text())["points"], dtype=np.float64)
    for name, make in GOLDEN.items():
        out[f"{name} (tests)"] = make()
    return out


def main() -> None:
    columns = [
        "shape",
        "3-D sigma*",
        "as-printed sigma",
        "IoU(as printed, 3-D)",
        "flood-slice sigma",
        "IoU(flood slice, 3-D)",
    ]
    print("| " + " | ".join(columns) + " |")
    print("|" + "---|" * len(columns))
    for name, points in shapes_mm().items():
        result = caging_set(points, 0.0, GRID)
        if result.status is CageStatus.NO_CAGE:
            print(f"| {name} | no cage | - | - | - | - |")
            continue
        c = crosscheck(result)
        print(
            f"| {name} | {c['sigma_3d']:.2f} | {c['sigma_as_printed']:.2f} | {c['iou_as_printed']:.3f} "
            f"| {c['sigma_flood_slice']:.2f} | {c['iou_flood_slice']:.3f} |"
        )


if __name__ == "__main__":
    main()
