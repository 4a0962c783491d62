"""Regenerate the pictures in docs/img/ used by docs/method.md: `python docs/figures.py`."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from app.core.algorithm1 import algorithm1_as_printed, flood_slice  # noqa: E402
from app.core.caging import caging_set  # noqa: E402
from app.core.pins import pin_configurations  # noqa: E402
from app.plotting import save_caging_plot  # noqa: E402

OUT = ROOT / "docs" / "img"
SHAPES = ROOT / "app" / "examples"


def points(name: str) -> np.ndarray:
    return np.asarray(json.loads((SHAPES / f"{name}.json").read_text())["points"], dtype=np.float64)


def caging_pictures() -> None:
    for name in ("mug_top", "square", "piston", "knife"):
        result = caging_set(points(name), grid_shape=(81, 81, 180))
        save_caging_plot(result, pin_configurations(result), OUT / f"caging_{name}.png")


def algorithm1_picture() -> None:
    fig = Figure(figsize=(12, 4), layout="tight")
    axes = fig.subplots(1, 3)
    result = caging_set(points("piston"), grid_shape=(81, 81, 180))
    assert result.section is not None
    extent = [
        float(result.grid.xs[0]),
        float(result.grid.xs[-1]),
        float(np.degrees(result.section.thetas[0])),
        float(np.degrees(result.section.thetas[-1])),
    ]
    masks = [
        ("3-D flood section (SPEC)", result.section.mask),
        ("flood the 2-D slice", flood_slice(result).mask),
        ("Algorithm 1 as printed", algorithm1_as_printed(result).mask),
    ]
    for ax, (title, mask) in zip(axes, masks, strict=True):
        ax.imshow(mask.T, origin="lower", extent=extent, aspect="auto", cmap="Blues")
        ax.set_title(f"piston: {title}")
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("theta (deg)")
    fig.savefig(OUT / "algorithm1_piston.png", dpi=90)


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    caging_pictures()
    algorithm1_picture()
    print(f"wrote {sorted(p.name for p in OUT.glob('*.png'))}")


if __name__ == "__main__":
    main()
