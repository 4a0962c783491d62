"""The knowledge base: objects (tasks), their views and labels (SPEC §6, issue 5).

``build_knowledge_base("paper" | "extended" | "novel" | folder)`` is the one entry point. A built-in
object's views are the distinct top-down silhouettes of its meshes' stable poses (``views``); a
folder holds meshes (STL, OBJ, PLY, in mm) and JSON polygons. Each view carries its polygon in the
canonical frame, its probability within the object, and its label (``labels``).

Probabilities: within one mesh instance, views under ``min_probability`` are dropped (the 1 %
of rare poses: a washer on its rim, a cup balanced on its handle) and the rest renormalised; an object
of n instances gives each instance the weight 1 / n. A view's ``probability`` therefore sums to 1 over
its object; ``KnowledgeObject.dropped_probability`` says how much trimesh's pose probabilities lost.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from numpy.typing import ArrayLike

from app.core.geometry import CanonicalFrame, FloatArray
from app.core.learning.features import DEFAULT_M_X, DEFAULT_M_Y, canonical_polygon
from app.errors import InvalidInputError
from app.knowledge.labels import Label, LabelSettings, compute_labels, default_cache_dir
from app.knowledge.meshes import ObjectSpec, builtin_objects
from app.knowledge.views import (
    DEFAULT_MERGE_IOU,
    DEFAULT_MIN_PROBABILITY,
    MeshView,
    Outline,
    coincide,
    mesh_views,
)

__all__ = [
    "BUILTIN",
    "KnowledgeBase",
    "KnowledgeObject",
    "View",
    "build_knowledge_base",
    "knowledge_base_from_folder",
    "object_from_mesh",
    "object_from_polygons",
]

BUILTIN = ("paper", "extended", "novel")
MESH_SUFFIXES = (".stl", ".obj", ".ply")


@dataclass(frozen=True)
class View:
    """One view of an object.

    ``polygon_mm`` (N, 2) float64 mm, counter-clockwise, in the view's canonical frame (origin at the
    area centroid, principal axis +x): the polygon the label was computed on. ``frame_source`` maps it
    back to the source frame (the table plane for a mesh pose, the given coordinates for a polygon):
    p_source = centroid + R(alpha) p_canonical. ``T_table_mesh`` (4, 4) the representative pose, None for
    a given polygon. ``instances``: the mesh instances showing this silhouette (several when two
    instances of an object look alike from some side, like the heads of two bolt lengths), the
    representative's first; ``pose_count`` the stable poses merged into it over all of them.
    """

    name: str
    instances: tuple[str, ...]
    polygon_mm: FloatArray = field(repr=False)
    probability: float
    label: Label = field(repr=False)
    frame_source: CanonicalFrame = field(repr=False)
    pose_count: int = 1
    T_table_mesh: FloatArray | None = field(default=None, repr=False)

    @property
    def x(self) -> FloatArray:
        """Feature x, (m_x,)."""
        return self.label.x

    @property
    def y(self) -> FloatArray | None:
        """Label y, (5 + m_y,), or None without a cage (not a regression target)."""
        return self.label.y

    @property
    def caged(self) -> bool:
        return self.label.caged

    @property
    def content_hash(self) -> str:
        """The label's cache key: sha256 of polygon, pin radius, grid, m_x, m_y, code version."""
        return self.label.key

    @property
    def scale_mm(self) -> float:
        """l = sqrt(area)."""
        return self.label.scale_mm


@dataclass(frozen=True)
class KnowledgeObject:
    """One object, one task: its views (most probable first) and where it came from.

    ``dimensions_mm``: the extents (x, y, z) of each instance's mesh as built, None for polygons.
    """

    name: str
    description: str
    source: str
    views: tuple[View, ...]
    instances: tuple[str, ...]
    dimensions_mm: tuple[tuple[float, float, float], ...] | None = None
    dropped_probability: float = 0.0


@dataclass(frozen=True)
class KnowledgeBase:
    """Objects with labelled views, and the settings the labels were computed with."""

    name: str
    objects: tuple[KnowledgeObject, ...]
    settings: LabelSettings
    timings_s: dict[str, float] = field(default_factory=dict, compare=False)

    @property
    def tasks(self) -> tuple[KnowledgeObject, ...]:
        return self.objects

    @property
    def views(self) -> tuple[View, ...]:
        return tuple(v for o in self.objects for v in o.views)

    def object(self, name: str) -> KnowledgeObject:
        for obj in self.objects:
            if obj.name == name:
                return obj
        raise KeyError(f"no object {name!r} in knowledge base {self.name!r}")

    def names(self) -> list[str]:
        return [o.name for o in self.objects]

    def training_arrays(self, name: str) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(X (n, m_x), Y (n, 5 + m_y), w (n,)) of an object's caged views: its regression targets,
        with the views' probabilities (no-cage views are left out)."""
        caged = [(v.x, v.y, v.probability) for v in self.object(name).views if v.y is not None]
        m_x, m_y = self.settings.m_x, self.settings.m_y
        X = np.array([c[0] for c in caged], dtype=np.float64).reshape(-1, m_x)
        Y = np.array([c[1] for c in caged], dtype=np.float64).reshape(-1, 5 + m_y)
        w = np.array([c[2] for c in caged], dtype=np.float64)
        return X, Y, w


# ---------------------------------------------------------------------------------------------------
# view discovery (cached: stable poses and silhouettes cost about a second on a faceted mesh)

VIEWS_VERSION = "1"


def _mesh_key(mesh: trimesh.Trimesh, merge_iou: float) -> str:
    digest = hashlib.sha256()
    digest.update(
        json.dumps(
            {"views": VIEWS_VERSION, "trimesh": trimesh.__version__, "merge_iou": merge_iou.hex()}
        ).encode()
    )
    for arr in (
        np.ascontiguousarray(mesh.vertices, dtype="<f8"),
        np.ascontiguousarray(mesh.faces, dtype="<i8"),
    ):
        digest.update(str(arr.shape).encode())
        digest.update(arr.tobytes())
    return digest.hexdigest()


def _views_path(cache_dir: Path, key: str) -> Path:
    return cache_dir / "views" / f"{key}.json"


def _read_views(cache_dir: Path | None, key: str) -> list[MeshView] | None:
    if cache_dir is None:
        return None
    try:
        doc = json.loads(_views_path(cache_dir, key).read_text(encoding="utf-8"))
        if doc["key"] != key:
            return None
        return [
            MeshView(
                polygon_table_mm=np.asarray(v["polygon_table_mm"], dtype=np.float64).reshape(-1, 2),
                T_table_mesh=np.asarray(v["T_table_mesh"], dtype=np.float64).reshape(4, 4),
                probability=float(v["probability"]),
                pose_count=int(v["pose_count"]),
            )
            for v in doc["views"]
        ]
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _write_views(cache_dir: Path | None, key: str, views: Sequence[MeshView]) -> None:
    if cache_dir is None:
        return
    import os
    import tempfile

    path = _views_path(cache_dir, key)
    path.parent.mkdir(parents=True, exist_ok=True)
    doc = {
        "key": key,
        "views": [
            {
                "polygon_table_mm": v.polygon_table_mm.tolist(),
                "T_table_mesh": v.T_table_mesh.tolist(),
                "probability": v.probability,
                "pose_count": v.pose_count,
            }
            for v in views
        ],
    }
    fd, tmp = tempfile.mkstemp(suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as out:
            json.dump(doc, out, allow_nan=False, separators=(",", ":"))
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _cached_mesh_views(mesh: trimesh.Trimesh, merge_iou: float, cache_dir: Path | None) -> list[MeshView]:
    key = _mesh_key(mesh, merge_iou)
    views = _read_views(cache_dir, key)
    if views is None:
        views = mesh_views(mesh, merge_iou=merge_iou)
        _write_views(cache_dir, key, views)
    return views


# ---------------------------------------------------------------------------------------------------
# assembling objects


@dataclass(frozen=True)
class _PendingView:
    name: str
    instances: tuple[str, ...]
    polygon_canonical: FloatArray
    frame: CanonicalFrame
    probability: float
    pose_count: int
    T_table_mesh: FloatArray | None


@dataclass(frozen=True)
class _PendingObject:
    name: str
    description: str
    source: str
    views: tuple[_PendingView, ...]
    instances: tuple[str, ...]
    dimensions_mm: tuple[tuple[float, float, float], ...] | None
    dropped_probability: float


def _pending_from_meshes(
    name: str,
    description: str,
    source: str,
    instances: Sequence[tuple[str, trimesh.Trimesh]],
    *,
    merge_iou: float,
    min_probability: float,
    cache_dir: Path | None,
) -> _PendingObject:
    candidates: list[tuple[_PendingView, Outline]] = []
    dropped = 0.0
    dims: list[tuple[float, float, float]] = []
    for instance, mesh in instances:
        ext = np.asarray(mesh.extents, dtype=np.float64)
        dims.append((float(ext[0]), float(ext[1]), float(ext[2])))
        found = _cached_mesh_views(mesh, merge_iou, cache_dir)
        kept = [v for v in found if v.probability >= min_probability]
        if not kept:  # every pose is rare: keep the most probable rather than nothing
            kept = found[:1]
        total = sum(v.probability for v in kept)
        dropped += (1.0 - total) / len(instances)
        for k, mv in enumerate(kept):
            polygon, frame = canonical_polygon(mv.polygon_table_mm)
            view = _PendingView(
                name=f"{instance}/view{k}",
                instances=(instance,),
                polygon_canonical=polygon,
                frame=frame,
                probability=mv.probability / total / len(instances),
                pose_count=mv.pose_count,
                T_table_mesh=mv.T_table_mesh,
            )
            candidates.append((view, Outline.of(mv.polygon_table_mm)))
    # two instances may look alike from some side (two bolt lengths from the head): one view
    candidates.sort(key=lambda c: -c[0].probability)
    merged: list[tuple[_PendingView, Outline]] = []
    for view, outline in candidates:
        for j, (rep, rep_outline) in enumerate(merged):
            if view.instances[0] not in rep.instances and coincide(rep_outline, outline, merge_iou):
                merged[j] = (
                    dataclasses.replace(
                        rep,
                        instances=rep.instances + view.instances,
                        probability=rep.probability + view.probability,
                        pose_count=rep.pose_count + view.pose_count,
                    ),
                    rep_outline,
                )
                break
        else:
            merged.append((view, outline))
    views = sorted((v for v, _ in merged), key=lambda v: -v.probability)
    return _PendingObject(
        name,
        description,
        source,
        tuple(views),
        tuple(i for i, _ in instances),
        tuple(dims),
        max(dropped, 0.0),
    )


def _pending_from_polygons(
    name: str,
    description: str,
    source: str,
    polygons: Sequence[ArrayLike],
    probabilities: Sequence[float] | None,
) -> _PendingObject:
    if not polygons:
        raise InvalidInputError(f"object {name!r} has no views")
    weights = np.ones(len(polygons)) if probabilities is None else np.asarray(probabilities, dtype=np.float64)
    if (
        weights.shape != (len(polygons),)
        or not np.all(np.isfinite(weights))
        or np.any(weights < 0)
        or weights.sum() <= 0
    ):
        raise InvalidInputError(
            f"object {name!r}: probabilities must be {len(polygons)} numbers >= 0, not all 0"
        )
    weights = weights / weights.sum()
    views = []
    for k, (points, p) in enumerate(zip(polygons, weights, strict=True)):
        polygon, frame = canonical_polygon(points)
        views.append(_PendingView(f"{name}/view{k}", (name,), polygon, frame, float(p), 1, None))
    return _PendingObject(name, description, source, tuple(views), (name,), None, 0.0)


def _label_objects(
    pending: Sequence[_PendingObject],
    settings: LabelSettings,
    *,
    cache_dir: Path | None,
    workers: int | None,
    progress: bool,
    on_progress: Callable[[int, int], None] | None = None,
) -> tuple[KnowledgeObject, ...]:
    flat = [v for o in pending for v in o.views]
    labels = compute_labels(
        [v.polygon_canonical for v in flat],
        settings,
        cache_dir=cache_dir,
        workers=workers,
        progress=progress,
        on_progress=on_progress,
    )
    by_view = iter(labels)
    objects = []
    for o in pending:
        views = tuple(
            View(
                name=v.name,
                instances=v.instances,
                polygon_mm=v.polygon_canonical,
                probability=v.probability,
                label=next(by_view),
                frame_source=v.frame,
                pose_count=v.pose_count,
                T_table_mesh=v.T_table_mesh,
            )
            for v in o.views
        )
        objects.append(
            KnowledgeObject(
                o.name, o.description, o.source, views, o.instances, o.dimensions_mm, o.dropped_probability
            )
        )
    return tuple(objects)


def _pending_builtin(
    specs: Sequence[ObjectSpec],
    set_name: str,
    *,
    merge_iou: float,
    min_probability: float,
    cache_dir: Path | None,
) -> list[_PendingObject]:
    return [
        _pending_from_meshes(
            s.name,
            s.description,
            f"builtin:{set_name}",
            s.instances,
            merge_iou=merge_iou,
            min_probability=min_probability,
            cache_dir=cache_dir,
        )
        for s in specs
    ]


def _load_mesh(path: Path) -> trimesh.Trimesh:
    loaded: Any = trimesh.load(str(path), force="mesh")
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise InvalidInputError(f"{path}: no triangle mesh in the file")
    return loaded


def _polygons_from_json(path: Path) -> tuple[str, str, list[Any], list[float] | None]:
    """(name, description, polygons, probabilities) of a JSON object file.

    Accepted: ``{"name", "description"?, "views": [{"polygon_mm": [[x, y], ...], "probability"?}, ...]}``
    or one view as ``{"name"?, "points": [[x, y], ...]}`` (the golden reference-shape format).
    """
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise InvalidInputError(f"{path}: not a JSON object file ({error})") from None
    if not isinstance(doc, dict):
        raise InvalidInputError(f"{path}: expected a JSON object")
    name = str(doc.get("name", path.stem))
    description = str(doc.get("description", ""))
    if "views" in doc:
        views = doc["views"]
        if not isinstance(views, list) or not all(isinstance(v, dict) and "polygon_mm" in v for v in views):
            raise InvalidInputError(f"{path}: 'views' must be a list of objects with 'polygon_mm'")
        polygons = [v["polygon_mm"] for v in views]
        has_p = [("probability" in v) for v in views]
        if any(has_p) and not all(has_p):
            raise InvalidInputError(f"{path}: give a probability for every view or for none")
        probabilities = [float(v["probability"]) for v in views] if all(has_p) else None
        return name, description, polygons, probabilities
    if "points" in doc:
        return name, description, [doc["points"]], None
    raise InvalidInputError(f"{path}: expected 'views' or 'points'")


# ---------------------------------------------------------------------------------------------------
# public entry points


def object_from_mesh(
    name: str,
    mesh: trimesh.Trimesh,
    *,
    description: str = "",
    source: str = "mesh",
    settings: LabelSettings | None = None,
    cache_dir: Path | None = None,
    workers: int | None = 1,
    merge_iou: float = DEFAULT_MERGE_IOU,
    min_probability: float = DEFAULT_MIN_PROBABILITY,
    progress: bool = False,
    on_progress: Callable[[int, int], None] | None = None,
) -> KnowledgeObject:
    """One object from a mesh (mm): its stable-pose views, labelled."""
    pending = _pending_from_meshes(
        name,
        description,
        source,
        [(name, mesh)],
        merge_iou=merge_iou,
        min_probability=min_probability,
        cache_dir=cache_dir,
    )
    return _label_objects(
        [pending],
        settings or LabelSettings(),
        cache_dir=cache_dir,
        workers=workers,
        progress=progress,
        on_progress=on_progress,
    )[0]


def object_from_polygons(
    name: str,
    polygons: Sequence[ArrayLike],
    probabilities: Sequence[float] | None = None,
    *,
    description: str = "",
    source: str = "polygons",
    settings: LabelSettings | None = None,
    cache_dir: Path | None = None,
    workers: int | None = 1,
    progress: bool = False,
    on_progress: Callable[[int, int], None] | None = None,
) -> KnowledgeObject:
    """One object from given silhouettes (N, 2) mm, each a view (equal probabilities by default)."""
    pending = _pending_from_polygons(name, description, source, polygons, probabilities)
    return _label_objects(
        [pending],
        settings or LabelSettings(),
        cache_dir=cache_dir,
        workers=workers,
        progress=progress,
        on_progress=on_progress,
    )[0]


def knowledge_base_from_folder(
    folder: Path | str,
    *,
    name: str | None = None,
    cache_dir: Path | str | None = None,
    workers: int | None = None,
    pin_radius_mm: float = 0.0,
    grid_shape: tuple[int, int, int] | None = None,
    m_x: int = DEFAULT_M_X,
    m_y: int = DEFAULT_M_Y,
    merge_iou: float = DEFAULT_MERGE_IOU,
    min_probability: float = DEFAULT_MIN_PROBABILITY,
    progress: bool = True,
) -> KnowledgeBase:
    """A knowledge base from a folder: every ``*.stl``, ``*.obj``, ``*.ply`` (mm) is an object named
    after its file, every ``*.json`` an object of given polygons (see ``_polygons_from_json``), in file
    name order. Other files are ignored."""
    root = Path(folder)
    if not root.is_dir():
        raise NotADirectoryError(f"{root} is not a folder")
    cache = _cache_path(cache_dir)
    t0 = time.perf_counter()
    pending: list[_PendingObject] = []
    for path in sorted(root.iterdir()):
        suffix = path.suffix.lower()
        if suffix in MESH_SUFFIXES:
            pending.append(
                _pending_from_meshes(
                    path.stem,
                    "",
                    str(path),
                    [(path.stem, _load_mesh(path))],
                    merge_iou=merge_iou,
                    min_probability=min_probability,
                    cache_dir=cache,
                )
            )
        elif suffix == ".json":
            obj_name, description, polygons, probabilities = _polygons_from_json(path)
            pending.append(_pending_from_polygons(obj_name, description, str(path), polygons, probabilities))
    names = [p.name for p in pending]
    if len(set(names)) != len(names):
        raise InvalidInputError(f"{root}: object names must be unique, got {sorted(names)}")
    t1 = time.perf_counter()
    settings = LabelSettings(pin_radius_mm, grid_shape, m_x, m_y)
    objects = _label_objects(pending, settings, cache_dir=cache, workers=workers, progress=progress)
    t2 = time.perf_counter()
    return KnowledgeBase(
        name or root.name, objects, settings, {"views": t1 - t0, "labels": t2 - t1, "total": t2 - t0}
    )


def _cache_path(cache_dir: Path | str | None) -> Path:
    return default_cache_dir() if cache_dir is None else Path(cache_dir)


def build_knowledge_base(
    name: str | Path,
    *,
    cache_dir: Path | str | None = None,
    workers: int | None = None,
    pin_radius_mm: float = 0.0,
    grid_shape: tuple[int, int, int] | None = None,
    m_x: int = DEFAULT_M_X,
    m_y: int = DEFAULT_M_Y,
    merge_iou: float = DEFAULT_MERGE_IOU,
    min_probability: float = DEFAULT_MIN_PROBABILITY,
    objects: Sequence[str] | None = None,
    progress: bool = True,
) -> KnowledgeBase:
    """Build (or read from the cache) a knowledge base.

    Parameters
    ----------
    name : "paper", "extended", "novel", or a folder
        The built-in sets (``app.knowledge.meshes``), or a folder of meshes and JSON polygons.
    cache_dir : folder or None
        Label and view cache; None: ``~/.cache/cagenet/labels`` (``$XDG_CACHE_HOME`` respected).
    workers : int or None
        Label processes; None or 0: all cores, 1: in this process.
    pin_radius_mm, grid_shape, m_x, m_y
        Label settings (``LabelSettings``); ``grid_shape`` None is the project's default grid.
    merge_iou, min_probability
        View merging and the rare-pose cut-off (``views.mesh_views``, module docstring).
    objects : names or None
        Only these objects of the built-in set (for tests and quick looks).
    """
    if isinstance(name, Path) or name not in BUILTIN:
        folder = Path(name)
        if not folder.is_dir():
            raise InvalidInputError(
                f"knowledge base must be one of {', '.join(BUILTIN)} or a folder, got {str(name)!r}"
            )
        return knowledge_base_from_folder(
            folder,
            cache_dir=cache_dir,
            workers=workers,
            pin_radius_mm=pin_radius_mm,
            grid_shape=grid_shape,
            m_x=m_x,
            m_y=m_y,
            merge_iou=merge_iou,
            min_probability=min_probability,
            progress=progress,
        )
    cache = _cache_path(cache_dir)
    t0 = time.perf_counter()
    specs = builtin_objects(name)
    if objects is not None:
        unknown = sorted(set(objects) - {s.name for s in specs})
        if unknown:
            raise InvalidInputError(f"no objects {unknown} in the built-in set {name!r}")
        specs = [s for s in specs if s.name in set(objects)]
    t1 = time.perf_counter()
    pending = _pending_builtin(
        specs, name, merge_iou=merge_iou, min_probability=min_probability, cache_dir=cache
    )
    t2 = time.perf_counter()
    settings = LabelSettings(pin_radius_mm, grid_shape, m_x, m_y)
    built = _label_objects(pending, settings, cache_dir=cache, workers=workers, progress=progress)
    t3 = time.perf_counter()
    timings = {"meshes": t1 - t0, "views": t2 - t1, "labels": t3 - t2, "total": t3 - t0}
    return KnowledgeBase(name, built, settings, timings)
