"""Labels of views by the exact core, cached on disk by content, computed in parallel (SPEC §6).

A view's label is its primary caging set (``app.core.caging.caging_set``) on the view's canonical
polygon, with feature x and label y (``app.core.learning.features``) and the encoding's own loss: the
IoU, in the normalised plane (x / l, theta), of decode(encode(section)) with the exact section (all
pieces, holes kept).

Cache: one JSON file per label, ``<cache_dir>/<key[:2]>/<key>.json``, where the key is the sha256 of
the exact float64 bytes of the canonical polygon, the pin radius, the grid setting, m_x, m_y and
``LABEL_VERSION`` (bump it whenever the caging core or the encoding changes what they compute). JSON
floats are written with Python's shortest round-trip repr, so a cached label reads back bit for bit.
Files are written to a temporary name and renamed, so concurrent builders never see half a file; an
unreadable or mismatched file is recomputed and replaced.

Parallel: labels are computed once per distinct key, in worker processes (``spawn`` context, each
worker pinned to one numba thread), and collected by key: the result does not depend on the worker
count or the completion order.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import os
import tempfile
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from shapely.geometry import Polygon

from app.core.caging import CageStatus, caging_set
from app.core.geometry import FloatArray
from app.core.learning.features import DEFAULT_M_X, DEFAULT_M_Y, decode_label, encode_caging, feature_x
from app.errors import InvalidInputError
from app.knowledge.progress import Progress

__all__ = [
    "LABEL_SCHEMA",
    "LABEL_VERSION",
    "Label",
    "LabelSettings",
    "compute_label",
    "compute_labels",
    "default_cache_dir",
    "encoding_iou",
    "label_key",
]

LABEL_VERSION = "3"  # bump when caging_set or the feature/label encoding change their output
LABEL_SCHEMA = 1  # the JSON layout of a cached label


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/cagenet/labels`` (``~/.cache/cagenet/labels`` by default)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "cagenet" / "labels"


@dataclass(frozen=True)
class LabelSettings:
    """What a label depends on besides the polygon.

    ``grid_shape`` None is the project's default grid (81 x 81 x 180 refined for thin parts, see
    ``app.core.caging.make_grid``); an explicit (nx, ny, nt) is used as is (tests use coarse ones).
    """

    pin_radius_mm: float = 0.0
    grid_shape: tuple[int, int, int] | None = None
    m_x: int = DEFAULT_M_X
    m_y: int = DEFAULT_M_Y

    def token(self) -> dict[str, Any]:
        return {
            "pin_radius_mm": float(self.pin_radius_mm).hex(),
            "grid": "default" if self.grid_shape is None else [int(v) for v in self.grid_shape],
            "m_x": int(self.m_x),
            "m_y": int(self.m_y),
        }


@dataclass(frozen=True)
class Label:
    """The exact label of one canonical polygon.

    ``x`` (m_x,) feature; ``y`` (5 + m_y,) label or None without a cage; ``X0`` (x mm, y mm, theta rad)
    of the primary basin in the canonical frame; ``section`` its pieces, each a tuple (exterior,
    *holes) of (K, 2) [x mm, theta rad]; ``encoding_iou`` the IoU of decode(y) with the section in the
    normalised plane (None without a cage); ``grid_shape`` the grid actually used.
    """

    key: str
    status: str
    reason: str
    scale_mm: float
    x: FloatArray = field(repr=False)
    y: FloatArray | None = field(repr=False)
    X0: tuple[float, float, float] | None
    g0: float | None
    sigma: float | None
    volume: float | None
    section: tuple[tuple[FloatArray, ...], ...] = field(repr=False)
    encoding_iou: float | None
    grid_shape: tuple[int, int, int]
    tolerance: float
    compute_ms: float

    @property
    def caged(self) -> bool:
        return self.status == CageStatus.CAGED.value

    @property
    def depth(self) -> float | None:
        return None if self.sigma is None or self.g0 is None else self.sigma - self.g0


def label_key(polygon_canonical: FloatArray, settings: LabelSettings) -> str:
    """sha256 (hex) of the polygon's exact float64 bytes, the settings and ``LABEL_VERSION``."""
    poly = np.ascontiguousarray(polygon_canonical, dtype="<f8")
    digest = hashlib.sha256()
    digest.update(json.dumps({"version": LABEL_VERSION, **settings.token()}, sort_keys=True).encode())
    digest.update(str(poly.shape).encode())
    digest.update(poly.tobytes())
    return digest.hexdigest()


def _normalised(ring: FloatArray, scale_mm: float) -> FloatArray:
    return np.stack([ring[:, 0] / scale_mm, ring[:, 1]], axis=1)


def encoding_iou(section: Sequence[Sequence[FloatArray]], y: FloatArray, scale_mm: float) -> float:
    """IoU of decode(y) with the exact section (pieces (exterior, *holes)), in (x / l, theta)."""
    pieces = [
        shapely.make_valid(
            Polygon(_normalised(rings[0], scale_mm), [_normalised(h, scale_mm) for h in rings[1:]])
        )
        for rings in section
    ]
    exact = shapely.union_all(pieces)
    decoded = shapely.make_valid(Polygon(_normalised(decode_label(y, scale_mm), scale_mm)))
    union = float(exact.union(decoded).area)
    return float(exact.intersection(decoded).area) / union if union > 0 else 0.0


def compute_label(polygon_canonical: FloatArray, settings: LabelSettings) -> Label:
    """The label of one canonical polygon (no cache)."""
    t0 = time.perf_counter()
    poly = np.asarray(polygon_canonical, dtype=np.float64)
    result = caging_set(poly, pin_radius=settings.pin_radius_mm, grid_shape=settings.grid_shape)
    x = feature_x(poly, settings.m_x)
    y = encode_caging(result, settings.m_y)
    section: tuple[tuple[FloatArray, ...], ...] = ()
    iou: float | None = None
    X0: tuple[float, float, float] | None = None
    g0 = sigma = volume = None
    if y is not None and result.section is not None and result.primary is not None:
        section = tuple((p.exterior, *p.holes) for p in result.section.pieces)
        iou = encoding_iou(section, y, result.scale_mm)
        x0, y0, theta0 = result.primary.X0
        X0 = (float(x0), float(y0), float(theta0))
        g0, sigma, volume = result.primary.g0, result.primary.sigma, result.primary.volume
    return Label(
        key=label_key(poly, settings),
        status=result.status.value,
        reason=result.reason,
        scale_mm=result.scale_mm,
        x=x,
        y=y,
        X0=X0,
        g0=g0,
        sigma=sigma,
        volume=volume,
        section=section,
        encoding_iou=iou,
        grid_shape=result.grid.shape,
        tolerance=result.tolerance,
        compute_ms=1e3 * (time.perf_counter() - t0),
    )


# ---------------------------------------------------------------------------------------------------
# JSON round trip


def _to_json(label: Label) -> dict[str, Any]:
    return {
        "schema_version": LABEL_SCHEMA,
        "label_version": LABEL_VERSION,
        "key": label.key,
        "status": label.status,
        "reason": label.reason,
        "scale_mm": label.scale_mm,
        "x": label.x.tolist(),
        "y": None if label.y is None else label.y.tolist(),
        "X0": None if label.X0 is None else list(label.X0),
        "g0": label.g0,
        "sigma": label.sigma,
        "volume": label.volume,
        "section": [[ring.tolist() for ring in piece] for piece in label.section],
        "encoding_iou": label.encoding_iou,
        "grid_shape": list(label.grid_shape),
        "tolerance": label.tolerance,
        "compute_ms": label.compute_ms,
    }


def _array(values: Any, width: int | None = None) -> FloatArray:
    arr = np.asarray(values, dtype=np.float64)
    if width is not None and (arr.ndim != 2 or arr.shape[1] != width):
        raise InvalidInputError(f"expected (K, {width}) values, got {arr.shape}")
    return arr


def _optional(value: Any) -> float | None:
    return None if value is None else float(value)


def _from_json(doc: dict[str, Any]) -> Label:
    if doc.get("schema_version") != LABEL_SCHEMA or doc.get("label_version") != LABEL_VERSION:
        raise InvalidInputError("other schema or label version")
    X0 = doc["X0"]
    grid = tuple(int(v) for v in doc["grid_shape"])
    if len(grid) != 3:
        raise InvalidInputError("grid_shape must have 3 entries")
    return Label(
        key=str(doc["key"]),
        status=str(doc["status"]),
        reason=str(doc["reason"]),
        scale_mm=float(doc["scale_mm"]),
        x=_array(doc["x"]),
        y=None if doc["y"] is None else _array(doc["y"]),
        X0=None if X0 is None else (float(X0[0]), float(X0[1]), float(X0[2])),
        g0=_optional(doc["g0"]),
        sigma=_optional(doc["sigma"]),
        volume=_optional(doc["volume"]),
        section=tuple(tuple(_array(ring, 2) for ring in piece) for piece in doc["section"]),
        encoding_iou=_optional(doc["encoding_iou"]),
        grid_shape=(grid[0], grid[1], grid[2]),
        tolerance=float(doc["tolerance"]),
        compute_ms=float(doc["compute_ms"]),
    )


def _path(cache_dir: Path, key: str) -> Path:
    return cache_dir / key[:2] / f"{key}.json"


def read_cached(cache_dir: Path, key: str) -> Label | None:
    """The cached label of ``key``, or None when absent, unreadable or of another version."""
    try:
        doc = json.loads(_path(cache_dir, key).read_text(encoding="utf-8"))
        label = _from_json(doc)
    except (OSError, ValueError, KeyError, TypeError, IndexError):
        return None
    return label if label.key == key else None


def write_cached(cache_dir: Path, label: Label) -> None:
    """Write atomically: a temporary file in the same folder, then a rename."""
    path = _path(cache_dir, label.key)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(_to_json(label), allow_nan=False, separators=(",", ":"))
    fd, tmp = tempfile.mkstemp(prefix=f".{label.key[:8]}-", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as out:
            out.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


# ---------------------------------------------------------------------------------------------------
# parallel computation


def _init_worker() -> None:
    import numba

    # the workers already use the cores: one thread each, no oversubscription (results do not depend
    # on the thread count: the parallel kernels are cell-wise)
    numba.set_num_threads(1)


def _work(polygon: FloatArray, settings: LabelSettings) -> Label:
    return compute_label(polygon, settings)


def resolve_workers(workers: int | None) -> int:
    """None or 0: all cores (``os.cpu_count()``); otherwise at least 1."""
    if workers is None or workers == 0:
        return max(1, os.cpu_count() or 1)
    if workers < 0:
        raise InvalidInputError(f"workers must be >= 0 or None, got {workers!r}")
    return int(workers)


def compute_labels(
    polygons: Sequence[FloatArray],
    settings: LabelSettings,
    *,
    cache_dir: Path | None,
    workers: int | None = None,
    progress: bool = True,
    what: str = "labels",
    on_progress: Callable[[int, int], None] | None = None,
) -> list[Label]:
    """Labels of canonical polygons, in input order; cached ones are read, the others computed.

    ``cache_dir`` None disables the cache. ``workers`` 1 computes in this process. ``on_progress``
    is called with (computed, to compute) after each computed label (a service's job reports it).
    """
    keys = [label_key(p, settings) for p in polygons]
    found: dict[str, Label] = {}
    todo: dict[str, FloatArray] = {}
    for key, poly in zip(keys, polygons, strict=True):
        if key in found or key in todo:
            continue
        cached = read_cached(cache_dir, key) if cache_dir is not None else None
        if cached is not None:
            found[key] = cached
        else:
            todo[key] = np.asarray(poly, dtype=np.float64)
    n_workers = min(resolve_workers(workers), max(1, len(todo)))
    bar = Progress(len(todo), what, enabled=progress and bool(todo))

    def keep(label: Label) -> None:
        if cache_dir is not None:
            write_cached(cache_dir, label)
        found[label.key] = label
        bar.advance()
        if on_progress is not None:
            on_progress(bar.done, len(todo))

    try:
        if n_workers == 1:
            for poly in todo.values():
                keep(compute_label(poly, settings))
        else:
            context = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(n_workers, mp_context=context, initializer=_init_worker) as pool:
                # biggest polygons first: they tend to be the slow ones, and the tail stays short
                order = sorted(todo, key=lambda k: (-len(todo[k]), k))
                futures = [pool.submit(_work, todo[k], settings) for k in order]
                for future in as_completed(futures):
                    keep(future.result())
    finally:
        bar.close()
    return [found[k] for k in keys]
