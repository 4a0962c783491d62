"""mask_outline: the outline of a binary silhouette image (MPEG-7 and the like), cut shapes included."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from app.core.geometry import polygon_area
from app.core.vision.silhouette import mask_outline
from app.errors import InvalidInputError, NoObjectError

MPEG7 = Path(__file__).resolve().parents[3] / ".." / "shared" / "data" / "mpeg7" / "png"


def test_rectangle_outline_has_the_rectangle_area() -> None:
    mask = np.zeros((60, 80), dtype=bool)
    mask[10:40, 20:70] = True  # 30 x 50 pixel centres: the outline runs half a pixel outside them
    outline = mask_outline(mask)
    assert abs(polygon_area(outline)) == pytest.approx(30 * 50, rel=0.02)
    assert outline[:, 0].min() == pytest.approx(19.5, abs=0.3)
    assert outline[:, 1].max() == pytest.approx(39.5, abs=0.3)


def test_shape_cut_by_the_frame_is_closed_along_the_frame() -> None:
    mask = np.zeros((60, 80), dtype=bool)
    mask[0:30, 0:50] = True  # touches the top and left edges
    outline = mask_outline(mask)
    assert abs(polygon_area(outline)) == pytest.approx(30 * 50, rel=0.03)
    assert outline.min() == pytest.approx(-0.5, abs=0.3)  # in the frame of the unpadded image


def test_largest_component_wins_and_holes_are_filled() -> None:
    mask = np.zeros((100, 100), dtype=bool)
    mask[10:60, 10:60] = True
    mask[30:40, 30:40] = False  # a hole
    mask[70:90, 70:90] = True  # a smaller second shape, not an error here
    outline = mask_outline(mask)
    assert abs(polygon_area(outline)) == pytest.approx(50 * 50, rel=0.02)
    assert outline[:, 0].max() < 61


def test_empty_and_malformed_masks() -> None:
    with pytest.raises(NoObjectError):
        mask_outline(np.zeros((20, 20), dtype=bool))
    with pytest.raises(InvalidInputError, match="2-D"):
        mask_outline(np.zeros((4, 4, 3), dtype=bool))


def test_mpeg7_silhouettes_touching_the_border() -> None:
    if not MPEG7.is_dir():
        pytest.skip(f"MPEG-7 silhouettes not found at {MPEG7} (shared data is absent in a user's clone)")
    for name in ("Comma-1.png", "horseshoe-1.png", "device3-11.png", "fork-3.png"):
        grey = cv2.imread(str(MPEG7 / name), cv2.IMREAD_GRAYSCALE)
        assert grey is not None, name
        mask = np.asarray(grey) > 127
        outline = mask_outline(mask)
        # the outline encloses the largest component: within 2 % of its pixel count
        _, _, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
        largest = int(stats[1:, cv2.CC_STAT_AREA].max())
        assert abs(polygon_area(outline)) == pytest.approx(largest, rel=0.02), name
