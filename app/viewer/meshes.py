"""Triangle meshes of the view: the extruded object, filled sections, the basin and the g landscape.

Inputs in mm (and rad); outputs in the units the caller scales to. Nothing here knows viser.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import trimesh
from numpy.typing import NDArray

from app.core.geometry import FloatArray
from app.viewer.model import Photo

__all__ = [
    "basin_surface",
    "box_edges",
    "colour_ramp",
    "extruded_object",
    "filled_rings",
    "landscape_surface",
    "ring_segments",
]

IntArray = NDArray[np.int64]

# viridis at five stops: dark low, yellow high (matplotlib's values)
_RAMP = np.array(
    [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]], dtype=np.float64
)


def colour_ramp(t: FloatArray) -> NDArray[np.uint8]:
    """Colours (N, 3) uint8 for values t in [0, 1]."""
    t = np.clip(np.nan_to_num(t, nan=1.0), 0.0, 1.0) * (len(_RAMP) - 1)
    lo = np.minimum(np.floor(t).astype(int), len(_RAMP) - 2)
    w = (t - lo)[:, None]
    rgb = _RAMP[lo] * (1 - w) + _RAMP[lo + 1] * w
    out: NDArray[np.uint8] = np.round(rgb).astype(np.uint8)
    return out


def _shapely_polygon(exterior: FloatArray, holes: Sequence[FloatArray] = ()) -> object:
    import shapely

    poly = shapely.Polygon(exterior, [h for h in holes if len(h) >= 3])
    if not poly.is_valid:
        poly = poly.buffer(0)
    if poly.geom_type == "MultiPolygon":
        poly = max(poly.geoms, key=lambda p: p.area)
    return poly


def extruded_object(
    polygon: FloatArray,
    height: float,
    colour: tuple[int, int, int],
    photo: Photo | None = None,
    scale: float = 1.0,
) -> trimesh.Trimesh:
    """The silhouette extruded from z = 0 to ``height`` (mm), every vertex times ``scale``.

    With a photo the solid carries it as a texture, mapped straight down onto the top face (the walls
    repeat the outline's pixels); otherwise it has ``colour``. Faces keep their own vertices, so the
    walls shade flat.
    """
    poly = _shapely_polygon(polygon)
    mesh = trimesh.creation.extrude_polygon(poly, height)
    mesh.unmerge_vertices()
    if photo is not None:
        from PIL import Image

        uv = photo.uv(np.asarray(mesh.vertices[:, :2], dtype=np.float64))
        material = trimesh.visual.material.PBRMaterial(  # type: ignore[no-untyped-call]
            baseColorTexture=Image.fromarray(photo.rgb), metallicFactor=0.0, roughnessFactor=0.9
        )
        mesh.visual = trimesh.visual.TextureVisuals(uv=uv, material=material)  # type: ignore[no-untyped-call]
    else:
        mesh.visual = trimesh.visual.ColorVisuals(mesh, face_colors=[*colour, 255])
    mesh.vertices = np.asarray(mesh.vertices, dtype=np.float64) * scale
    return mesh


def filled_rings(exterior: FloatArray, holes: Sequence[FloatArray] = ()) -> tuple[FloatArray, IntArray]:
    """A triangulation (vertices (V, 2), faces (F, 3)) of a ring with holes."""
    poly = _shapely_polygon(exterior, holes)
    if poly.is_empty:  # type: ignore[attr-defined]
        return np.zeros((0, 2)), np.zeros((0, 3), dtype=np.int64)
    vertices, faces = trimesh.creation.triangulate_polygon(poly)
    return np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64)


def ring_segments(ring: FloatArray) -> FloatArray:
    """The closed ring (K, D) as K segments (K, 2, D)."""
    return np.stack([ring, np.roll(ring, -1, axis=0)], axis=1)


def box_edges(lo: Sequence[float], hi: Sequence[float]) -> FloatArray:
    """The 12 edges of an axis-aligned box, (12, 2, 3)."""
    corners = np.array([[hi[i] if (k >> i) & 1 else lo[i] for i in range(3)] for k in range(8)])
    edges = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]
    return np.array([[corners[a], corners[b]] for a, b in edges])


def basin_surface(
    mask: NDArray[np.bool_], origin: Sequence[float], spacing: Sequence[float]
) -> tuple[FloatArray, IntArray]:
    """The boundary of a 3-D cell mask by marching cubes, cell (i, j, k) at origin + (i, j, k) spacing.

    The mask is padded by one empty cell on every side, so the surface closes where the basin meets the
    domain's edge.
    """
    from skimage.measure import marching_cubes

    if not mask.any():
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    padded = np.pad(mask.astype(np.float32), 1)
    verts, faces, _, _ = marching_cubes(  # type: ignore[no-untyped-call]
        padded, level=0.5, spacing=tuple(float(s) for s in spacing)
    )
    offset = np.asarray(origin, dtype=np.float64) - np.asarray(spacing, dtype=np.float64)
    return np.asarray(verts, dtype=np.float64) + offset, np.asarray(faces, dtype=np.int64)


def landscape_surface(
    us: FloatArray, vs: FloatArray, heights: FloatArray, colours_t: FloatArray, max_side: int = 121
) -> tuple[FloatArray, IntArray, NDArray[np.uint8]]:
    """A height field z = heights[i, j] over (us[i], vs[j]) as vertices, faces and vertex colours
    (``colours_t`` in [0, 1] on the ramp); subsampled to at most ``max_side`` vertices a side."""
    step_u = max(1, math.ceil(len(us) / max_side))
    step_v = max(1, math.ceil(len(vs) / max_side))
    iu = np.unique(np.r_[np.arange(0, len(us), step_u), len(us) - 1])
    iv = np.unique(np.r_[np.arange(0, len(vs), step_v), len(vs) - 1])
    U, V = np.meshgrid(us[iu], vs[iv], indexing="ij")
    Z = heights[np.ix_(iu, iv)]
    T = colours_t[np.ix_(iu, iv)]
    nu, nv = U.shape
    verts = np.stack([U.ravel(), V.ravel(), Z.ravel()], axis=1)
    idx = np.arange(nu * nv).reshape(nu, nv)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
    c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, c], axis=1), np.stack([a, c, d], axis=1)])
    return verts, faces.astype(np.int64), colour_ramp(T.ravel())
