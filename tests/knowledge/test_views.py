"""Stable poses, top-down silhouettes and the merging of coinciding ones."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh
from shapely.geometry import Polygon

from app.core.geometry import polygon_area
from app.core.learning.features import canonical_polygon
from app.knowledge import KnowledgeBase, mesh_views, pose_silhouette
from app.knowledge.views import rotation_iou


def test_box_rests_on_three_pairs_of_faces() -> None:
    a, b, c = 50.0, 30.0, 20.0
    views = mesh_views(trimesh.creation.box(extents=(a, b, c)))
    assert [v.pose_count for v in views] == [2, 2, 2]
    areas = sorted(abs(polygon_area(v.polygon_table_mm)) for v in views)
    np.testing.assert_allclose(areas, sorted([a * b, a * c, b * c]), rtol=1e-9)
    assert sum(v.probability for v in views) == pytest.approx(1.0)
    # the largest face is the likeliest to land on: its view (seen from above, a x b) comes first
    assert abs(polygon_area(views[0].polygon_table_mm)) == pytest.approx(a * b)


def test_faceted_cylinder_poses_merge_to_its_two_silhouettes() -> None:
    r, h, n = 20.0, 60.0, 64
    mesh = trimesh.creation.cylinder(radius=r, height=h, sections=n)
    transforms, probabilities = trimesh.poses.compute_stable_poses(mesh)
    assert len(transforms) == n + 2  # SPEC §6: two caps and one pose per side facet
    views = mesh_views(mesh)
    assert sorted(v.pose_count for v in views) == [2, n]
    assert sum(v.probability for v in views) == pytest.approx(float(np.sum(probabilities)))
    by_count = {v.pose_count: v for v in views}
    cap = abs(polygon_area(by_count[2].polygon_table_mm))
    assert cap == pytest.approx(0.5 * n * r * r * math.sin(2 * math.pi / n), rel=1e-6)  # the n-gon
    side = np.ptp(canonical_polygon(by_count[n].polygon_table_mm)[0], axis=0)
    # lying on a facet of a 64-gon (n divisible by 4, so the sides are facets too): seen across flats
    np.testing.assert_allclose(side, [h, 2 * r * math.cos(math.pi / n)], rtol=1e-9)


def test_mirror_images_stay_apart() -> None:
    # an L plate with unequal legs is chiral: face up and face down are mirror images, not rotations
    outline = Polygon([(0, 0), (50, 0), (50, 10), (10, 10), (10, 30), (0, 30)])
    views = mesh_views(trimesh.creation.extrude_polygon(outline, 6.0))
    flat = [v for v in views if abs(polygon_area(v.polygon_table_mm)) == pytest.approx(outline.area)]
    assert len(flat) == 2
    a = canonical_polygon(flat[0].polygon_table_mm)[0]
    b = canonical_polygon(flat[1].polygon_table_mm)[0]
    assert max(rotation_iou(a, b, t) for t in np.linspace(-math.pi, math.pi, 721)) < 0.9
    mirrored = canonical_polygon(b * [1.0, -1.0])[0]
    assert max(rotation_iou(a, mirrored, t) for t in np.linspace(-math.pi, math.pi, 721)) > 0.99


def test_silhouette_fills_holes_and_follows_the_pose() -> None:
    washer = trimesh.creation.annulus(r_min=8.5, r_max=15.0, height=3.0, sections=64)
    top = pose_silhouette(washer, np.eye(4))
    assert abs(polygon_area(top)) == pytest.approx(0.5 * 64 * 15.0**2 * math.sin(2 * math.pi / 64), rel=1e-6)
    on_rim = np.array([[1, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]], dtype=float)  # about x
    side = pose_silhouette(washer, on_rim)
    np.testing.assert_allclose(np.ptp(side, axis=0), [30.0, 3.0], rtol=1e-9)


def test_paper_objects_have_four_views_and_probabilities_sum_to_one(paper_kb: KnowledgeBase) -> None:
    assert paper_kb.names() == ["polyhedral_block", "cup", "hex_bolt", "piston"]
    for obj in paper_kb.objects:
        assert len(obj.views) >= 4, obj.name
        assert sum(v.probability for v in obj.views) == pytest.approx(1.0), obj.name
        probabilities = [v.probability for v in obj.views]
        assert probabilities == sorted(probabilities, reverse=True)
        assert 0.0 <= obj.dropped_probability < 0.05
    # the bolt rests two ways only (side, or head / tip, alike from above): its views are 3 lengths'
    # side views and the hexagon all three show
    bolt = paper_kb.object("hex_bolt")
    lengths = ("hex_bolt_m10x30", "hex_bolt_m10x50", "hex_bolt_m10x80")
    assert bolt.instances == lengths
    assert len(bolt.views) == 4
    head_on = [v for v in bolt.views if len(v.instances) == 3]
    assert len(head_on) == 1 and sorted(head_on[0].instances) == list(lengths)
    assert abs(polygon_area(head_on[0].polygon_mm)) == pytest.approx(
        1.5 * math.sqrt(3) * (16.0 / math.sqrt(3)) ** 2, rel=1e-6
    )
    assert sorted(v.instances for v in bolt.views if len(v.instances) == 1) == [(n,) for n in lengths]
