"""Zero-shot caging: the caging set of a silhouette the model has never seen (SPEC §6, Eq. 9 and 12).

The pipeline of the paper's Fig. 1, from a polygon to a section a gripper can use:

1. the polygon's canonical frame (centroid, alpha, l) and its feature x (``features.feature_x``);
2. its shape-context similarity Sv (Eq. 11) to every stored view, best over each task's views, mapped to
   a weight w_k = clip(Sv, 0, 1) ** gamma (``shape.similarity_weight``);
3. the MTKR prediction y = beta_new^T phi(x - c_new) with s_new and c_new the w-weighted codes and
   task centres (``mtkr.MTKRModel.predict_zero_shot``);
4. the label decoded to a section polygon in the canonical plane, then carried to the input frame
   (theta_input = theta_canonical - alpha, x and y unchanged: ``features.section_to_input``).

When no stored view is similar at all (every Sv <= 0) the weights would all be 0: the prediction then
uses the single most similar task and says so (``extrapolated``), since a caller must know that the
answer rests on a shape unlike anything the model was trained on.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from app.core.geometry import FloatArray, as_polygon, polygon_area, polygon_centroid
from app.core.grasping import grasp_function
from app.core.learning.features import (
    canonical_polygon,
    decode_label,
    feature_x,
    label_centre,
    label_y0,
    section_to_input,
)
from app.core.learning.mtkr import MTKRModel
from app.core.shape import ShapeContextSettings, ShapeDescriptor, ShapeIndex, describe, similarity
from app.core.shape.similarity import similarity_weight
from app.errors import InvalidInputError

__all__ = ["LearnedCaging", "SimilarityScore", "ZeroShotPredictor", "ZeroShotSettings"]


@dataclass(frozen=True)
class ZeroShotSettings:
    """How similarity becomes task weights: Sv's threshold d_thd (Eq. 11), the weight exponent gamma,
    the shape-context settings and the cascade's shortlist (views fully matched per query)."""

    d_thd: float = 0.25
    gamma: float = 4.0
    shortlist: int | None = 50
    shape: ShapeContextSettings = field(default_factory=ShapeContextSettings)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.d_thd) and self.d_thd > 0):
            raise InvalidInputError(f"d_thd must be a finite number > 0, got {self.d_thd!r}")
        if not (math.isfinite(self.gamma) and self.gamma > 0):
            raise InvalidInputError(f"gamma must be a finite number > 0, got {self.gamma!r}")
        if self.shortlist is not None and self.shortlist < 1:
            raise InvalidInputError(f"shortlist must be >= 1 or None, got {self.shortlist!r}")

    def as_dict(self) -> dict[str, object]:
        return {
            "d_thd": self.d_thd,
            "gamma": self.gamma,
            "shortlist": self.shortlist,
            "shape": self.shape.as_dict(),
        }


@dataclass(frozen=True)
class SimilarityScore:
    """A stored view's similarity to the query: ``task`` and ``view`` names, Sv and d_p."""

    task: str
    view: str
    score: float
    distance: float


@dataclass(frozen=True)
class LearnedCaging:
    """A predicted primary caging section, in the frame of the polygon the caller gave.

    ``polygon`` (m_y, 2) [x mm, theta rad]: the section at y = ``stable_config[1]``; ``stable_config``
    (x mm, y mm, theta rad) the predicted stable grasp X0; ``label`` the raw prediction (canonical
    frame, SPEC §6); ``weights`` (T,) the task weights used, for ``task_names``; ``similarities`` every
    task's best view, most similar first. ``g_at_stable`` is the exact g (mm, zero pin radius) of the
    object at the predicted X0: infinite when the predicted grasp misses the object, which no learned
    section can be a cage around.
    """

    polygon: FloatArray = field(repr=False)
    stable_config: tuple[float, float, float]
    area: float
    label: FloatArray = field(repr=False)
    weights: FloatArray = field(repr=False)
    task_names: tuple[str, ...]
    similarities: tuple[SimilarityScore, ...]
    extrapolated: bool
    scale_mm: float
    alpha: float
    timings_ms: dict[str, float]
    g_at_stable: float = math.inf

    @property
    def grasps_object(self) -> bool:
        """The predicted X0 puts all four pins on the object (finite g)."""
        return math.isfinite(self.g_at_stable)


@dataclass(frozen=True)
class _StoredView:
    task: int
    name: str


class ZeroShotPredictor:
    """A trained model with the outlines of the views it was trained on, ready to predict.

    Parameters
    ----------
    model : MTKRModel
    view_outlines : sequence of (N_i, 2) float64
        The training views' outlines (any frame and unit: shape context is invariant to both).
    view_tasks : sequence of int
        For each view, its task's column in ``model.S``.
    view_names : sequence of str
    settings : ZeroShotSettings

    Attributes
    ----------
    match_threads : int
        Threads for the shape-context matches of one prediction (a runtime choice of the caller, not
        a hyperparameter: the result is the same). 1 by default; a service answering one request at a
        time on idle cores sets 2 to nearly halve the latency.
    """

    match_threads: int = 1

    def __init__(
        self,
        model: MTKRModel,
        view_outlines: Sequence[ArrayLike],
        view_tasks: Sequence[int],
        view_names: Sequence[str],
        settings: ZeroShotSettings | None = None,
    ) -> None:
        if not (len(view_outlines) == len(view_tasks) == len(view_names)) or not view_outlines:
            raise InvalidInputError(
                "view_outlines, view_tasks and view_names must be non-empty and of one length, got "
                f"{len(view_outlines)}, {len(view_tasks)}, {len(view_names)}"
            )
        bad = [t for t in view_tasks if not 0 <= int(t) < model.n_tasks]
        if bad:
            raise InvalidInputError(f"view_tasks must index the model's {model.n_tasks} tasks, got {bad[:3]}")
        self.model = model
        self.settings = settings or ZeroShotSettings()
        self._views = [_StoredView(int(t), str(n)) for t, n in zip(view_tasks, view_names, strict=True)]
        descriptors = [describe(np.asarray(o, dtype=np.float64), self.settings.shape) for o in view_outlines]
        self._index = ShapeIndex(descriptors, self.settings.shape)

    @property
    def n_views(self) -> int:
        return len(self._views)

    def similarities(self, descriptor: ShapeDescriptor) -> tuple[FloatArray, list[SimilarityScore]]:
        """Per task the best Sv over its views (-inf for a task none of whose views was shortlisted),
        and the best view of every task, most similar first."""
        hits = self._index.query(descriptor, shortlist=self.settings.shortlist, threads=self.match_threads)
        best = np.full(self.model.n_tasks, -np.inf)
        best_hit: dict[int, SimilarityScore] = {}
        for hit in hits:
            if hit.match is None:
                continue
            view = self._views[hit.index]
            sv = similarity(hit.match, self.settings.d_thd)
            if sv > best[view.task]:
                best[view.task] = sv
                best_hit[view.task] = SimilarityScore(
                    self.model.task_names[view.task], view.name, float(sv), float(hit.distance)
                )
        ranked = sorted(best_hit.values(), key=lambda s: -s.score)
        return best, ranked

    def predict(self, polygon: ArrayLike) -> LearnedCaging:
        """The predicted primary section of ``polygon`` (N, 2) mm, counter-clockwise or not."""
        t0 = time.perf_counter()
        points = as_polygon(polygon)
        canonical, frame = canonical_polygon(points)
        x = feature_x(canonical, self.model.m_x)
        t1 = time.perf_counter()
        scores, ranked = self.similarities(describe(canonical, self.settings.shape))
        t2 = time.perf_counter()
        weights = similarity_weight(np.where(np.isfinite(scores), scores, 0.0), self.settings.gamma)
        extrapolated = not np.any(weights > 0)
        if extrapolated:
            weights = np.zeros(self.model.n_tasks)
            weights[int(np.argmax(scores))] = 1.0
        label = self.model.predict_zero_shot(weights, x)
        t3 = time.perf_counter()
        scale = frame.scale_mm
        section_canonical = decode_label(label, scale)
        x0, theta0 = label_centre(label, scale)
        y0 = label_y0(label, scale)
        polygon_input = section_to_input(section_canonical, frame.alpha)
        theta_input = float(math.remainder(theta0 - frame.alpha, 2 * math.pi))
        # the canonical offset (x0, y0) of the gripper from the centroid is the same in the input frame:
        # configurations are relative to the object's centroid in both (features.section_to_input)
        area = abs(polygon_area(polygon_input))
        # A check the regression cannot make: do the pins at the predicted X0 touch the object at all?
        centred = points - polygon_centroid(points)
        g_x0 = float(grasp_function(centred, (x0, y0, theta_input))[0])
        t4 = time.perf_counter()
        return LearnedCaging(
            polygon=polygon_input,
            stable_config=(x0, y0, theta_input),
            area=area,
            label=label,
            weights=np.asarray(weights, dtype=np.float64),
            task_names=self.model.task_names,
            similarities=tuple(ranked),
            extrapolated=extrapolated,
            scale_mm=scale,
            alpha=frame.alpha,
            g_at_stable=g_x0,
            timings_ms={
                "features": 1e3 * (t1 - t0),
                "similarity": 1e3 * (t2 - t1),
                "regression": 1e3 * (t3 - t2),
                "decode": 1e3 * (t4 - t3),
            },
        )
