"""Views of a mesh: its stable resting poses on a table and their top-down silhouettes (SPEC §6).

A pose is trimesh's ``poses.compute_stable_poses`` (deterministic: no noise, one sample): a rigid
transform that sets the mesh on the table plane z = 0 and the probability that a random drop ends in
it (quasi-static toppling on the convex hull). Its silhouette is the projection onto the table, the
union of the projected up-facing triangles (a closed surface projects onto the same region as its
up-facing half), with holes filled: the camera sees a washer as a disc, and so does the gripper.

Faceted meshes give many near-identical poses (a 64-facet cylinder has 66: two caps and 64 sides).
Poses whose silhouettes coincide up to a rotation in the table plane are merged, their probabilities
summed: candidate rotations come from the circular cross-correlation of the two radial signatures
(outermost boundary distance from the centroid at 720 angles), and the pair merges when the polygon
IoU at the best of them, refined to 0.01 degree, reaches ``merge_iou``. A mirror image is not a
rotation (a cup's handle on the left is not on the right) and is kept as its own view.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import shapely
import trimesh
from scipy.optimize import minimize_scalar
from shapely.geometry import Polygon

from app.core.geometry import FloatArray, as_polygon, rotation
from app.core.learning.features import canonical_polygon, radial_extent, ray_angles
from app.errors import InvalidInputError

__all__ = [
    "DEFAULT_MERGE_IOU",
    "DEFAULT_MIN_PROBABILITY",
    "MeshView",
    "Outline",
    "coincide",
    "mesh_views",
    "pose_silhouette",
    "rotation_iou",
]

DEFAULT_MERGE_IOU = 0.98
DEFAULT_MIN_PROBABILITY = 0.01
SIGNATURE_ANGLES = 720
SIMPLIFY_REL = 2e-4  # outline simplification tolerance, relative to sqrt(area): 0.01 mm on a 50 mm part


@dataclass(frozen=True)
class MeshView:
    """One distinct top-down silhouette of a mesh.

    ``polygon_table_mm`` (N, 2) float64 mm, counter-clockwise: the silhouette of the representative
    pose (the most probable of the merged ones) in the table frame (x, y of the transformed mesh).
    ``T_table_mesh`` (4, 4): that pose. ``probability``: the merged poses' summed probability as trimesh
    reports it (over all poses of the mesh it sums to 1). ``pose_count``: how many poses merged.
    """

    polygon_table_mm: FloatArray = field(repr=False)
    T_table_mesh: FloatArray = field(repr=False)
    probability: float
    pose_count: int


def pose_silhouette(mesh: trimesh.Trimesh, T_table_mesh: FloatArray) -> FloatArray:
    """Top-down silhouette of ``mesh`` transformed by ``T_table_mesh``: (N, 2) float64 mm, CCW, holes
    filled; the largest piece when the projection falls apart (it does not for a connected mesh)."""
    vertices = trimesh.transform_points(np.asarray(mesh.vertices, dtype=np.float64), T_table_mesh)
    triangles = vertices[np.asarray(mesh.faces)]  # (F, 3, 3)
    planar = triangles[:, :, :2]
    e1, e2 = planar[:, 1] - planar[:, 0], planar[:, 2] - planar[:, 0]
    signed = 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    scale = float(np.ptp(vertices[:, :2], axis=0).max())
    # up-facing triangles of an outward-oriented surface have a positive projected area
    keep = signed > 1e-9 * scale * scale
    rings = np.concatenate([planar[keep], planar[keep, :1]], axis=1)  # (K, 4, 2) closed rings
    union = shapely.union_all(shapely.polygons(rings))
    if union.geom_type == "MultiPolygon":
        union = max(union.geoms, key=lambda g: g.area)
    outline = Polygon(union.exterior)
    outline = outline.simplify(SIMPLIFY_REL * math.sqrt(outline.area), preserve_topology=True)
    return as_polygon(np.asarray(outline.exterior.coords, dtype=np.float64)[:-1], name="silhouette")


def _shapely(polygon: FloatArray) -> Polygon:
    return Polygon(polygon)


def rotation_iou(a: FloatArray, b: FloatArray, angle: float) -> float:
    """IoU of polygon ``a`` and polygon ``b`` turned by ``angle`` (rad), both about their centroids
    (``a`` and ``b`` (N, 2) mm in canonical frames, i.e. centred)."""
    pa, pb = _shapely(a), _shapely(b @ rotation(angle).T)
    union = pa.union(pb).area
    return float(pa.intersection(pb).area / union) if union > 0 else 1.0


def _best_rotation(
    a: FloatArray, b: FloatArray, sig_a: FloatArray, sig_b: FloatArray, good_enough: float
) -> tuple[float, float]:
    """(IoU, angle) of the rotation of ``b`` that best matches ``a``; stops early at ``good_enough``."""
    n = len(sig_a)
    # squared distance for every cyclic shift k (b turned by 2 pi k / n: sig_b[j - k] against sig_a[j])
    spectrum = np.fft.rfft(sig_a) * np.conj(np.fft.rfft(sig_b))
    dist = (sig_a @ sig_a) + (sig_b @ sig_b) - 2 * np.fft.irfft(spectrum, n)
    step = 2 * math.pi / n
    candidates = [float(k) * step for k in np.argsort(dist, kind="stable")[:3]]
    coarse = [rotation_iou(a, b, t) for t in candidates]
    best = int(np.argmax(coarse))
    if coarse[best] >= good_enough:
        return coarse[best], candidates[best]
    # the signature's 0.5 degree steps can cost a large outline a few per mille of IoU: refine
    best_iou, best_angle = -1.0, 0.0
    for centre in candidates:
        res = minimize_scalar(
            lambda t: -rotation_iou(a, b, t),
            bounds=(centre - step, centre + step),
            method="bounded",
            options={"xatol": math.radians(0.01)},
        )
        if -float(res.fun) > best_iou:
            best_iou, best_angle = -float(res.fun), float(res.x)
    return best_iou, best_angle


@dataclass(frozen=True)
class Outline:
    """A silhouette prepared for comparison up to rotation: ``canonical`` (N, 2) mm in its canonical
    frame, its radial ``signature`` (outermost extent at 720 angles) and its ``area`` (mm^2)."""

    canonical: FloatArray = field(repr=False)
    signature: FloatArray = field(repr=False)
    area: float

    @classmethod
    def of(cls, polygon_mm: FloatArray) -> Outline:
        canonical, frame = canonical_polygon(polygon_mm)
        return cls(canonical, radial_extent(canonical, ray_angles(SIGNATURE_ANGLES)), frame.area)


def coincide(a: Outline, b: Outline, merge_iou: float = DEFAULT_MERGE_IOU) -> bool:
    """Whether two silhouettes are the same up to a rotation (and translation): IoU >= ``merge_iou``
    at the best rotation. Mirror images are different; so are sizes (no scaling)."""
    if abs(a.area - b.area) > (1.0 - merge_iou) * max(a.area, b.area):
        return False  # IoU <= min / max area: this pair cannot reach merge_iou
    return _best_rotation(a.canonical, b.canonical, a.signature, b.signature, merge_iou)[0] >= merge_iou


@dataclass
class _Group:
    """Poses merged so far: the representative's silhouette (table frame, outline), the summed
    probability and the count."""

    table: FloatArray
    T: FloatArray
    outline: Outline
    probability: float
    count: int


def mesh_views(
    mesh: trimesh.Trimesh,
    *,
    merge_iou: float = DEFAULT_MERGE_IOU,
    min_probability: float = 0.0,
) -> list[MeshView]:
    """The distinct top-down silhouettes of a mesh's stable poses, most probable first.

    Parameters
    ----------
    mesh : trimesh.Trimesh, mm
        A closed mesh (its centre of mass sets the poses).
    merge_iou : float
        Poses whose silhouettes reach this IoU at the best rotation merge into one view.
    min_probability : float
        Views whose merged probability is below this are dropped (their probability is not
        redistributed here: ``MeshView.probability`` is trimesh's).
    """
    if not 0.0 < merge_iou <= 1.0:
        raise InvalidInputError(f"merge_iou must be in (0, 1], got {merge_iou!r}")
    transforms, probabilities = trimesh.poses.compute_stable_poses(mesh)
    order = np.argsort(-np.asarray(probabilities), kind="stable")
    groups: list[_Group] = []
    for i in order:
        T = np.asarray(transforms[i], dtype=np.float64)
        p = float(probabilities[i])
        table = pose_silhouette(mesh, T)
        outline = Outline.of(table)
        for group in groups:
            if coincide(group.outline, outline, merge_iou):
                group.probability += p
                group.count += 1
                break
        else:
            groups.append(_Group(table, T, outline, p, 1))
    views = [
        MeshView(g.table, g.T, g.probability, g.count) for g in groups if g.probability >= min_probability
    ]
    views.sort(key=lambda v: -v.probability)
    return views
