"""Train an MTKR model on a knowledge base, store it as a version, and load it back as a predictor.

A version holds everything a prediction needs, so that serving never reads the knowledge base: the
MTKR arrays (L, S, task centres), the outlines of the training views (for shape similarity) and which
task each belongs to, and in the manifest the hyperparameters, the zero-shot and label settings, the
training objects with their views' content hashes, and the training metrics.
"""

from __future__ import annotations

import os
import time
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from app.core.learning.mtkr import MTKRHyperparameters, MTKRModel, TaskData, fit_with_report
from app.core.learning.zero_shot import ZeroShotPredictor, ZeroShotSettings
from app.core.shape import ShapeContextSettings
from app.errors import InvalidInputError
from app.knowledge import KnowledgeBase
from app.store import ModelStore, ModelVersion

__all__ = [
    "HYPERPARAMETER_NAMES",
    "StoredPredictor",
    "default_store_path",
    "hyperparameters",
    "load_predictor",
    "train_model",
]

#: The MTKR and zero-shot settings a user may set when training (CLI flags, the API's body).
MTKR_NAMES = ("latent_k", "mu", "lam", "bandwidth_factor", "design", "extrapolate")
ZERO_SHOT_NAMES = ("d_thd", "gamma", "shortlist")
HYPERPARAMETER_NAMES = MTKR_NAMES + ZERO_SHOT_NAMES


def hyperparameters(source: object) -> tuple[MTKRHyperparameters, ZeroShotSettings]:
    """The library's defaults with every attribute of ``source`` named in HYPERPARAMETER_NAMES that is
    not None (parsed CLI arguments, a request body) put in their place."""
    given = {
        name: getattr(source, name) for name in HYPERPARAMETER_NAMES if getattr(source, name) is not None
    }
    return (
        replace(MTKRHyperparameters(), **{k: v for k, v in given.items() if k in MTKR_NAMES}),
        replace(ZeroShotSettings(), **{k: v for k, v in given.items() if k in ZERO_SHOT_NAMES}),
    )


MODEL_KIND = "cagenet-mtkr"


def default_store_path() -> Path:
    """``$CAGENET_STORE``, else ``model_store`` in the working directory (the repository's, with the
    shipped default version, when run from a checkout)."""
    configured = os.environ.get("CAGENET_STORE")
    return Path(configured) if configured else Path("model_store")


def _tasks(kb: KnowledgeBase) -> list[TaskData]:
    tasks = []
    for obj in kb.objects:
        X, Y, w = kb.training_arrays(obj.name)
        if len(X):
            tasks.append(TaskData(obj.name, X, Y, w / w.sum()))
    if len(tasks) < 2:
        raise InvalidInputError(
            f"knowledge base {kb.name!r} has {len(tasks)} object(s) with a caged view: "
            "training needs 2 or more"
        )
    return tasks


def _view_arrays(kb: KnowledgeBase, task_names: list[str]) -> dict[str, np.ndarray]:
    column = {name: k for k, name in enumerate(task_names)}
    outlines, tasks, names = [], [], []
    for obj in kb.objects:
        if obj.name not in column:
            continue  # an object without a single caged view has no task to point to
        for view in obj.views:
            outlines.append(np.asarray(view.polygon_mm, dtype=np.float64))
            tasks.append(column[obj.name])
            names.append(view.name)
    offsets = np.concatenate([[0], np.cumsum([len(o) for o in outlines])]).astype(np.int64)
    return {
        "view_points": np.concatenate(outlines),
        "view_offsets": offsets,
        "view_tasks": np.asarray(tasks, dtype=np.int64),
        "view_names": np.asarray(names, dtype=np.str_),
    }


def train_model(
    kb: KnowledgeBase,
    store: ModelStore,
    hyperparameters: MTKRHyperparameters | None = None,
    zero_shot: ZeroShotSettings | None = None,
    *,
    make_default: bool = False,
    created_at: str | None = None,
) -> str:
    """Fit MTKR on the caged views of ``kb`` and save it; returns the new version's name."""
    hp = hyperparameters or MTKRHyperparameters()
    zs = zero_shot or ZeroShotSettings()
    tasks = _tasks(kb)
    started = time.perf_counter()
    model, report = fit_with_report(tasks, hp)
    fit_s = time.perf_counter() - started
    arrays = {**model.to_arrays(), **_view_arrays(kb, list(model.task_names))}
    metadata: dict[str, Any] = {
        "kind": MODEL_KIND,
        "model": model.metadata(),
        "zero_shot": zs.as_dict(),
        "labels": {
            "pin_radius_mm": kb.settings.pin_radius_mm,
            "grid_shape": None if kb.settings.grid_shape is None else list(kb.settings.grid_shape),
            "m_x": kb.settings.m_x,
            "m_y": kb.settings.m_y,
        },
        "knowledge_base": {
            "name": kb.name,
            "objects": [
                {"name": o.name, "views": [{"name": v.name, "hash": v.content_hash} for v in o.views]}
                for o in kb.objects
            ],
        },
        "metrics": {
            "objective": float(model.objective_history[-1]) if len(model.objective_history) else None,
            "n_iter": model.n_iter,
            "converged": model.converged,
            "n_tasks": len(tasks),
            "n_training_views": int(sum(t.X.shape[0] for t in tasks)),
        },
    }
    del fit_s, report  # wall time and solver details differ run to run: kept out of a reproducible manifest
    return store.save(arrays, metadata, make_default=make_default, created_at=created_at)


@dataclass(frozen=True)
class StoredPredictor:
    """A loaded version: its name, manifest metadata and the ready predictor."""

    version: str
    metadata: Mapping[str, Any]
    predictor: ZeroShotPredictor


def _zero_shot_settings(doc: Mapping[str, Any]) -> ZeroShotSettings:
    shape = dict(doc["shape"])
    return replace(
        ZeroShotSettings(),
        d_thd=float(doc["d_thd"]),
        gamma=float(doc["gamma"]),
        shortlist=None if doc["shortlist"] is None else int(doc["shortlist"]),
        shape=ShapeContextSettings(**shape),
    )


def predictor_from_version(stored: ModelVersion) -> StoredPredictor:
    meta = stored.metadata
    if meta.get("kind") != MODEL_KIND:
        raise InvalidInputError(
            f"model version {stored.version} is not a {MODEL_KIND} model: {meta.get('kind')!r}"
        )
    arrays = stored.arrays
    model = MTKRModel.from_arrays(arrays, meta["model"])
    offsets = arrays["view_offsets"]
    points = arrays["view_points"]
    outlines = [points[offsets[i] : offsets[i + 1]] for i in range(len(offsets) - 1)]
    predictor = ZeroShotPredictor(
        model,
        outlines,
        [int(t) for t in arrays["view_tasks"]],
        [str(n) for n in arrays["view_names"]],
        _zero_shot_settings(meta["zero_shot"]),
    )
    return StoredPredictor(stored.version, meta, predictor)


def load_predictor(store: ModelStore, version: str | None = None) -> StoredPredictor:
    """The predictor of ``version`` (None: the default), verified by the store."""
    return predictor_from_version(store.load(version))
