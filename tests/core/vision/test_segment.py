"""Segmentation outcomes: one object, or the distinct error that says why not."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.core.geometry import canonical_frame, polygon_area
from app.core.vision import Polarity, decode_image, segment, silhouette
from app.core.vision.pipeline import image_silhouette
from app.errors import (
    InvalidInputError,
    NoObjectError,
    ObjectCutError,
    ObjectTooSmallError,
    SeveralObjectsError,
)

SHARED = Path(__file__).resolve().parents[3] / ".." / "shared" / "data"


def scene(
    polygons: list[np.ndarray],
    size: tuple[int, int] = (640, 480),
    colour: tuple[int, int, int] = (40, 60, 150),
) -> np.ndarray:
    """A light, gently lit background with dark polygons (px) on it."""
    w, h = size
    yy, xx = np.mgrid[0:h, 0:w]
    bg = np.stack([200 - 30 * xx / w, 195 - 20 * yy / h, 185 + 0 * xx], axis=-1)
    rgb = np.clip(bg + np.random.default_rng(1).normal(0, 2, bg.shape), 0, 255).astype(np.uint8)
    for p in polygons:
        cv2.fillPoly(rgb, [np.round(p * 16).astype(np.int32)], colour, cv2.LINE_AA, shift=4)
    blurred: np.ndarray = cv2.GaussianBlur(rgb, (0, 0), 0.8)
    return blurred


def truth(polygons: list[np.ndarray], size: tuple[int, int] = (640, 480)) -> np.ndarray:
    m = np.zeros((size[1], size[0]), np.uint8)
    for p in polygons:
        cv2.fillPoly(m, [np.round(p * 16).astype(np.int32)], 1, cv2.LINE_8, shift=4)
    return m > 0


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / (a | b).sum())


RECT = np.array([[200.0, 150.0], [420.0, 150.0], [420.0, 300.0], [200.0, 300.0]])


def test_one_object() -> None:
    seg = segment(scene([RECT]))
    assert iou(seg.mask, truth([RECT])) >= 0.98
    assert seg.bbox_px == pytest.approx((200, 150, 221, 151), abs=2)


def test_silhouette_in_mm_with_the_v_axis_flipped() -> None:
    s = 0.25
    seg = segment(scene([RECT]))
    sil = silhouette(seg, s)
    # the rectangle's pixels: 221 x 151 centres, each a unit square
    assert sil.area_px == pytest.approx(221 * 151, rel=0.01)
    assert sil.area_mm2 == pytest.approx(221 * 151 * s * s, rel=0.01)
    assert polygon_area(sil.polygon_mm) > 0  # counter-clockwise with y up
    assert sil.centroid_px == pytest.approx((310, 225), abs=0.5)
    # y = -v s: the centroid in mm is the pixel centroid scaled and flipped
    c = sil.polygon_mm.mean(axis=0)
    assert c[1] < 0 and c[0] > 0
    assert math.remainder(sil.alpha_rad, math.pi) == pytest.approx(0.0, abs=0.02)  # long side along u
    assert sil.alpha_rad == pytest.approx(canonical_frame(sil.polygon_mm).alpha)


def test_rotated_object_alpha_follows_the_image_rotation() -> None:
    # rotate the rectangle by +30 deg counter-clockwise as seen with y up (clockwise on screen)
    phi = math.radians(30)
    centre = np.array([310.0, 240.0])
    c, s_ = math.cos(phi), math.sin(phi)
    local = RECT - RECT.mean(axis=0)
    rotated = (
        np.stack([c * local[:, 0] + s_ * local[:, 1], -s_ * local[:, 0] + c * local[:, 1]], axis=1) + centre
    )
    sil = silhouette(segment(scene([rotated])))
    assert math.remainder(sil.alpha_rad - phi, math.pi) == pytest.approx(0.0, abs=0.02)


def test_several_objects_are_reported_with_their_boxes() -> None:
    other = RECT + [0, 170]
    with pytest.raises(SeveralObjectsError) as info:
        segment(scene([RECT - [0, 120], other]))
    assert info.value.count == 2
    assert "region of interest" in str(info.value)


def test_region_of_interest_picks_one() -> None:
    first, second = RECT - [0, 120], RECT + [0, 170]
    seg = segment(scene([first, second]), roi=(150, 0, 340, 200))
    assert iou(seg.mask, truth([first])) >= 0.97


def test_object_cut_by_the_border_and_by_the_roi() -> None:
    cut = RECT - [210, 0]
    with pytest.raises(ObjectCutError, match="image border"):
        segment(scene([cut]))
    with pytest.raises(ObjectCutError, match="region of interest border"):
        segment(scene([RECT]), roi=(300, 100, 300, 300))


def test_too_small_and_nothing_there() -> None:
    tiny = np.array([[300.0, 200.0], [310.0, 200.0], [310.0, 208.0], [300.0, 208.0]])
    with pytest.raises(ObjectTooSmallError, match="too small"):
        segment(scene([tiny]))
    with pytest.raises(NoObjectError):
        segment(scene([]))


def test_polarity_ignores_the_wrong_direction() -> None:
    # a light object on the same background: found in auto and light mode, not in dark mode
    rgb = scene([RECT], colour=(250, 250, 250))
    assert iou(segment(rgb, polarity=Polarity.LIGHT).mask, truth([RECT])) >= 0.97
    with pytest.raises(NoObjectError):
        segment(rgb, polarity=Polarity.DARK)


def test_supplied_mask_and_alpha_skip_segmentation() -> None:
    rgb = np.full((480, 640, 3), 128, np.uint8)  # nothing to see: the mask decides
    m = truth([RECT])
    assert iou(segment(rgb, mask=m).mask, m) == 1.0
    rgba = np.dstack([rgb, np.where(m, 255, 0).astype(np.uint8)])
    _, png = cv2.imencode(".png", rgba)
    found = image_silhouette(bytes(png))
    assert found.segmentation.method == "supplied mask"
    assert iou(found.segmentation.mask, m) == 1.0
    with pytest.raises(InvalidInputError, match="like the image"):
        segment(rgb, mask=m[:, :100])


def test_grabcut_refinement_keeps_the_object() -> None:
    seg = segment(scene([RECT]), grabcut=True)
    assert "GrabCut" in seg.method
    assert iou(seg.mask, truth([RECT])) >= 0.97


@pytest.mark.parametrize("roi", [(-1, 0, 10, 10), (0, 0, 0, 10), (600, 400, 100, 100)])
def test_bad_roi(roi: tuple[int, int, int, int]) -> None:
    with pytest.raises(InvalidInputError, match="roi"):
        segment(scene([RECT]), roi=roi)


def test_horse_silhouette() -> None:
    path = SHARED / "skimage" / "horse.png"
    if not path.exists():
        pytest.skip("../shared/data is absent (a fresh clone): the CC0 horse is not available")
    image = decode_image(path.read_bytes())
    seg = segment(image.rgb)
    dark = image.rgb.max(axis=2) < 128
    assert iou(seg.mask, dark) >= 0.98


@pytest.mark.parametrize(
    "name",
    ["umd/bowl_10_00000001_rgb.jpg", "umd/knife_08_00000001_rgb.jpg", "gt_affkp/fork_02_00000001_rgb.png"],
)
def test_real_photos_on_a_board(name: str) -> None:
    """Objects on a board that the border sees as foreground: found on the board, a few % of the frame."""
    path = SHARED / "photos" / name
    if not path.exists():
        pytest.skip("../shared/data is absent (a fresh clone): the real photos are not available")
    found = image_silhouette(path.read_bytes())
    assert found.segmentation.method == "colour distance on the support surface"
    assert 0.002 < found.silhouette.area_fraction < 0.05


@settings(max_examples=120, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    h=st.integers(1, 120),
    w=st.integers(1, 160),
    density=st.floats(0.01, 0.8),
    blur=st.floats(0.0, 4.0),
)
def test_components_are_opencvs_with_their_stats(
    seed: int, h: int, w: int, density: float, blur: float
) -> None:
    """The components (labels, areas, boxes, border contact) equal cv2.connectedComponentsWithStats',
    on speckle and on blobs (the speckle smoothed and thresholded); those meeting a random ``ignore``
    mask are the labels under it."""
    from app.core.vision.segment import _components

    rng = np.random.default_rng(seed)
    raw = rng.random((h, w)) < density
    if blur > 0.5:
        raw = cv2.GaussianBlur(raw.astype(np.float32), (0, 0), blur) > 0.5 * density
    count, labels, stats, _ = cv2.connectedComponentsWithStats(raw.astype(np.uint8), connectivity=8)
    ignore = rng.random((h, w)) < 0.01
    got_labels, comps = _components(raw, ignore)
    np.testing.assert_array_equal(got_labels, labels)
    assert {c.label for c in comps if c.meets_ignore} == set(labels[ignore].tolist()) - {0}
    assert not any(c.meets_ignore for c in _components(raw)[1])
    assert sorted(c.label for c in comps) == list(range(1, count))
    assert [c.area for c in comps] == sorted((c.area for c in comps), reverse=True)
    for c in comps:
        x, y, cw, ch, area = (int(v) for v in stats[c.label])
        assert (c.bbox, c.area) == ((x, y, cw, ch), area)
        assert c.touches_border == (x == 0 or y == 0 or x + cw == w or y + ch == h)
