"""Rendered views go back through the image path (decode, segment, outline) to the same silhouette."""

from __future__ import annotations

import math

import numpy as np
import pytest
from shapely.geometry import Polygon

from app.core.geometry import polygon_area
from app.core.vision.pipeline import image_silhouette
from app.knowledge import KnowledgeBase, render_view
from app.knowledge.base import _pending_builtin
from app.knowledge.meshes import builtin_objects


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    pa, pb = Polygon(a), Polygon(b)
    return float(pa.intersection(pb).area / pa.union(pb).area)


def test_paper_views_segment_back(paper_kb: KnowledgeBase) -> None:
    for k, view in enumerate(paper_kb.views):
        image = render_view(view.polygon_mm, angle_rad=0.4 * k, seed=k)
        result = image_silhouette(image.png, image.mm_per_px)
        assert _iou(result.silhouette.contour_px, image.polygon_px) >= 0.97, view.name
        area = abs(polygon_area(result.silhouette.polygon_mm))
        assert area == pytest.approx(view.scale_mm**2, rel=0.02), view.name


def test_novel_views_segment_back() -> None:
    pending = _pending_builtin(
        builtin_objects("novel"), "novel", merge_iou=0.98, min_probability=0.01, cache_dir=None
    )
    for obj in pending:
        for k, view in enumerate(obj.views):
            image = render_view(view.polygon_canonical, mm_per_px=0.5, angle_rad=1.0 + k, seed=k)
            result = image_silhouette(image.png, image.mm_per_px)
            assert _iou(result.silhouette.contour_px, image.polygon_px) >= 0.97, view.name


def test_render_is_deterministic_and_states_its_scale() -> None:
    square = np.array([[0.0, 0.0], [40.0, 0.0], [40.0, 40.0], [0.0, 40.0]])
    a = render_view(square, seed=3)
    b = render_view(square, seed=3)
    assert a.png == b.png
    assert a.mm_per_px == pytest.approx(40.0 / 320, rel=1e-2)
    assert np.ptp(a.polygon_px, axis=0) == pytest.approx([40.0 / a.mm_per_px] * 2)
    assert render_view(square, seed=4).png != a.png
    turned = render_view(square, mm_per_px=0.25, angle_rad=math.pi / 4)
    assert np.ptp(turned.polygon_px, axis=0) == pytest.approx([40.0 * math.sqrt(2) / 0.25] * 2)
