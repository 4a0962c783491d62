"""Honest evaluation of learned caging sets against the exact answer (issue 5, "Evaluation").

Every number here compares a prediction with the exact caging set of the same silhouette, computed by
the core (``app.core.caging.caging_set``) on the grid its cached label was computed on.

Metrics, per test view, in the normalised plane (x / l, theta) of SPEC §3 (l = sqrt(area)):

* **IoU** of the predicted primary section with the exact one. theta is periodic, so both sets are
  folded onto one turn of the cylinder before they are compared (a window of width 2 pi about the true
  theta0; a prediction wider than a turn covers it once). "Up to symmetry" (SPEC §3): the truth is the
  member of the exact primary basin family whose X0 is nearest to the predicted X0 (distance in
  (x / l, y / l, theta)); each member's own section at its own y0, not only the representative's.
* **precision**: area(predicted n true) / area(predicted), the share of the predicted set inside the
  true one (a start chosen there is inside the cage). A degenerate prediction (zero area) scores 0.
* **X0 error**: |x0_pred - x0_true| / l and |theta0_pred - theta0_true| (wrapped to [0, pi]), against
  the same member; also |y0_pred - y0_true| / l.
* **suggested start**: the pole of inaccessibility of the predicted polygon in the normalised plane
  (x / l, theta) (``shapely.ops.polylabel``; SPEC §4 and ``app.core.pins`` measure "deepest inside"
  in this plane too), placed at the predicted y0. It *succeeds* when (x, theta) lies inside the true
  section (the member's, folded) and the core's quasi-static squeeze from (x, y0_pred, theta)
  (``app.core.squeeze.squeeze``) ends at that member's X0 by ``classify_squeeze``: within two grid
  cells of X0 in each of x, y and theta, or in a cell of the basin's region with g no more than the
  persistence tolerance delta = dx + dy above g(X0). The grid is the label's (default 81 x 81 x 180
  refined for thin parts, so two cells are at most 5 % of the object's radius R and 4 degrees).
* views **without a cage** in truth are counted apart: every method here predicts a cage there (a
  false cage). ``nearest_uncaged`` records whether the most similar stored view has no cage either,
  the signal a rejection rule could use.

Averages: per object, over its caged views weighted by their stable-pose probability (renormalised);
overall, the mean over objects (each object counts once).

Methods (rows). All but the diagnostics use the same task weights w_k = clip(Sv_k, 0, 1) ** gamma, Sv_k
the best similarity (Eq. 11) over task k's views among the shortlist, exactly as
``ZeroShotPredictor`` computes them (including its fallback to the single most similar task when every
weight is 0):

* ``mtkr``: the zero-shot MTKR prediction (Eq. 9, 12), ``MTKRModel.predict_zero_shot``.
* ``nearest_view``: the label of the most similar stored *caged* view (highest Sv among the shortlist),
  decoded with the test view's own l and alpha.
* ``weighted_mean``: sum_k w_k ybar_k / sum_k w_k, ybar_k the task's pose-probability-weighted mean label.
* ``single_task``: each task fit alone by kernel-weighted ridge regression with the same design, bandwidth
  and ridge as MTKR's per-task start (Algorithm 2, step 1: beta^(k) = argmin sum_i a_ki ||y_ki -
  beta^T phi(x_ki - c_k)||^2 + ridge ||beta||_F^2), no shared basis; the per-task predictions
  beta^(k)^T phi(x_new - c_k) are combined as sum_k w_k y_k / sum_k w_k.
* diagnostics: ``oracle_view`` (the stored caged view whose label, decoded on the test view, has the
  highest IoU with the truth: the best any copy-one-view rule could do) and ``encoding`` (the test view's
  own exact label through encode/decode: the label encoding's ceiling).

Protocols: ``loo`` (leave one object out of the knowledge base), ``novel`` (train on the knowledge base,
test on the novel set), ``mpeg7`` (train on the knowledge base, test on MPEG-7 silhouettes scaled to a
realistic size), ``curve`` (mean IoU against the number of training objects: random nested subsets,
several seeds, a fixed held-out group per seed).

Speed: the shape-context matches of a query against the stored views do not depend on which objects a
fold trains on, nor on d_thd or gamma; they are computed once per (query, stored view) pair and reused
(``Evaluator``). The shortlist of ``ZeroShotPredictor`` is reproduced from the cheap distances.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
import shapely
import shapely.affinity
import shapely.ops
from numpy.typing import NDArray
from shapely.geometry import Point, Polygon, box
from shapely.geometry.base import BaseGeometry

from app.core.caging import Basin, CagingResult, basin_section, caging_set
from app.core.geometry import FloatArray
from app.core.learning.features import (
    canonical_polygon,
    decode_label,
    feature_x,
    label_centre,
    label_y0,
    section_to_input,
)
from app.core.learning.mtkr import (
    MTKRHyperparameters,
    MTKRModel,
    TaskData,
    design_matrix,
    fit,
    kernel_weights,
)
from app.core.learning.zero_shot import ZeroShotSettings
from app.core.shape import ShapeContextSettings, ShapeDescriptor, ShapeIndex, ShapeMatch, describe, match
from app.core.shape.similarity import similarity, similarity_weight
from app.core.squeeze import SqueezeOutcome, classify_squeeze, squeeze
from app.errors import InvalidInputError
from app.knowledge import KnowledgeBase, KnowledgeObject, Label, View, compute_labels
from app.knowledge.labels import LabelSettings
from app.knowledge.progress import Progress

__all__ = [
    "DIAGNOSTIC_METHODS",
    "METHODS",
    "PROTOCOLS",
    "CurvePoint",
    "EvaluationReport",
    "Evaluator",
    "MethodSummary",
    "ObjectResult",
    "ViewResult",
    "evaluate",
    "fold_theta",
    "most_tolerant_point",
    "mpeg7_knowledge_base",
    "normalised_section",
    "section_iou",
    "section_precision",
    "x0_error",
]

Protocol = Literal["loo", "novel", "mpeg7", "curve"]
PROTOCOLS: tuple[Protocol, ...] = ("loo", "novel", "mpeg7", "curve")
METHODS = ("mtkr", "nearest_view", "weighted_mean", "single_task")
DIAGNOSTIC_METHODS = ("oracle_view", "encoding")
ALL_METHODS = METHODS + DIAGNOSTIC_METHODS

DEFAULT_MPEG7_SIZE_MM = 60.0
DEFAULT_CURVE_SIZES = (2, 4, 8, 16, 24)
DEFAULT_CURVE_SEEDS = 5
DEFAULT_CURVE_HOLDOUT = 8
POLYLABEL_TOLERANCE = 1e-3  # normalised units (x / l and rad)
TWO_PI = 2.0 * math.pi
IntArray = NDArray[np.int64]


# ---------------------------------------------------------------------------------------------------
# geometry of the normalised plane (public: the tests check these on hand-made polygons)


def normalised_section(pieces: Iterable[Sequence[FloatArray]], scale_mm: float) -> BaseGeometry:
    """A section's pieces as one valid shapely geometry in the normalised plane (x / l, theta).

    Parameters
    ----------
    pieces : iterable of (exterior, *holes)
        Rings (K, 2) [x mm, theta rad] (``Section.pieces`` or ``Label.section``).
    scale_mm : float
        l = sqrt(area) of the silhouette.
    """
    if not (math.isfinite(scale_mm) and scale_mm > 0):
        raise InvalidInputError(f"scale_mm must be a finite number > 0, got {scale_mm!r}")
    polys = []
    for rings in pieces:
        normal = [np.column_stack([np.asarray(r)[:, 0] / scale_mm, np.asarray(r)[:, 1]]) for r in rings]
        polys.append(shapely.make_valid(Polygon(normal[0], normal[1:])))
    if not polys:
        return Polygon()
    return shapely.union_all(polys)


def _polygon(points: FloatArray, scale_mm: float) -> BaseGeometry:
    """A decoded label polygon (K, 2) [x mm, theta rad] as a valid geometry in (x / l, theta)."""
    normal = np.column_stack([points[:, 0] / scale_mm, points[:, 1]])
    return shapely.make_valid(Polygon(normal))


def fold_theta(geometry: BaseGeometry, centre: float) -> BaseGeometry:
    """The geometry wrapped onto one turn of theta, the window [centre - pi, centre + pi).

    A set on the cylinder (theta periodic) is the union of its copies shifted by whole turns, cut to one
    fundamental window; two sets folded onto the same window compare as sets on the cylinder.
    """
    if geometry.is_empty:
        return geometry
    xmin, tmin, xmax, tmax = geometry.bounds
    window = box(xmin - 1.0, centre - math.pi, xmax + 1.0, centre + math.pi)
    k_lo = math.floor((tmin - (centre + math.pi)) / TWO_PI)
    k_hi = math.ceil((tmax - (centre - math.pi)) / TWO_PI)
    pieces = []
    for k in range(k_lo, k_hi + 1):
        shifted = shapely.affinity.translate(geometry, 0.0, -k * TWO_PI)
        cut = shifted.intersection(window)
        if not cut.is_empty and cut.area > 0:
            pieces.append(cut)
    return shapely.union_all(pieces) if pieces else Polygon()


def _fold_point(theta: float, centre: float) -> float:
    return centre - math.pi + (theta - (centre - math.pi)) % TWO_PI


def section_iou(predicted: BaseGeometry, true: BaseGeometry) -> float:
    """Area of intersection over area of union (0 when both are empty)."""
    union = float(predicted.union(true).area)
    return float(predicted.intersection(true).area) / union if union > 0 else 0.0


def section_precision(predicted: BaseGeometry, true: BaseGeometry) -> float:
    """area(predicted n true) / area(predicted); 0 for a prediction of zero area."""
    area = float(predicted.area)
    return float(predicted.intersection(true).area) / area if area > 0 else 0.0


def x0_error(
    predicted: tuple[float, float, float], true: tuple[float, float, float], scale_mm: float
) -> tuple[float, float, float]:
    """(|dx| / l, |dy| / l, |dtheta|) between two stable grasps (x mm, y mm, theta rad); dtheta is
    wrapped, so it lies in [0, pi]."""
    dx = abs(predicted[0] - true[0]) / scale_mm
    dy = abs(predicted[1] - true[1]) / scale_mm
    dtheta = abs(math.remainder(predicted[2] - true[2], TWO_PI))
    return dx, dy, dtheta


def most_tolerant_point(geometry: BaseGeometry) -> tuple[float, float]:
    """The pole of inaccessibility (x / l, theta) of a section in the normalised plane: the point
    farthest from its boundary (of the largest piece). The centroid for a degenerate geometry."""
    if geometry.is_empty:
        raise InvalidInputError("the section is empty: it has no point to start from")
    polys = [g for g in getattr(geometry, "geoms", [geometry]) if isinstance(g, Polygon) and g.area > 0]
    if not polys:
        c = geometry.centroid
        return float(c.x), float(c.y)
    largest = max(polys, key=lambda g: g.area)
    pole = shapely.ops.polylabel(largest, tolerance=POLYLABEL_TOLERANCE)
    return float(pole.x), float(pole.y)


# ---------------------------------------------------------------------------------------------------
# MPEG-7 silhouettes as a novel set


def _max_diameter(points: FloatArray) -> float:
    from scipy.spatial import ConvexHull

    hull = points[ConvexHull(points).vertices]
    d = hull[:, None, :] - hull[None, :, :]
    return float(np.sqrt((d**2).sum(axis=2)).max())


def mpeg7_knowledge_base(
    folder: Path | str,
    settings: LabelSettings,
    *,
    per_class: int = 1,
    size_mm: float = DEFAULT_MPEG7_SIZE_MM,
    cache_dir: Path | None = None,
    workers: int | None = None,
    progress: bool = False,
) -> KnowledgeBase:
    """MPEG-7 CE-Shape-1 silhouettes as objects: one object per class, its first ``per_class`` images
    (by index) its views, each scaled so that its largest extent (the diameter of its outline) is
    ``size_mm``, with exact labels (cached like the knowledge base's, ``app.knowledge.labels``).

    Parameters
    ----------
    folder : the ``png`` folder of the data set (files ``<class>-<index>.png``)
    settings : the label settings of the knowledge base the model was trained on
    """
    import cv2

    from app.core.vision.silhouette import mask_outline

    root = Path(folder)
    if not root.is_dir():
        raise InvalidInputError(f"mpeg7_dir must be a folder of <class>-<index>.png files, got {root}")
    if per_class < 1:
        raise InvalidInputError(f"per_class must be >= 1, got {per_class}")
    if not (math.isfinite(size_mm) and size_mm > 0):
        raise InvalidInputError(f"size_mm must be a finite number > 0, got {size_mm!r}")
    classes: dict[str, list[tuple[int, Path]]] = {}
    for path in root.glob("*.png"):
        name, _, index = path.stem.rpartition("-")
        if name and index.isdigit():
            classes.setdefault(name, []).append((int(index), path))
    if not classes:
        raise InvalidInputError(f"no <class>-<index>.png files in {root}")
    chosen: list[tuple[str, Path]] = []
    for name in sorted(classes, key=str.lower):
        chosen.extend((name, p) for _, p in sorted(classes[name])[:per_class])
    polygons, frames = [], []
    for _, path in chosen:
        image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if image is None:
            raise InvalidInputError(f"{path}: not a readable image")
        outline_px = mask_outline(np.asarray(image) > 127)
        points = np.column_stack([outline_px[:, 0], -outline_px[:, 1]])  # y up
        points = points * (size_mm / _max_diameter(points))
        canonical, frame = canonical_polygon(points)
        polygons.append(canonical)
        frames.append(frame)
    labels = compute_labels(
        polygons, settings, cache_dir=cache_dir, workers=workers, progress=progress, what="mpeg7 labels"
    )
    objects = []
    for name in sorted(classes, key=str.lower):
        members = [i for i, (c, _) in enumerate(chosen) if c == name]
        views = tuple(
            View(
                name=chosen[i][1].stem,
                instances=(chosen[i][1].stem,),
                polygon_mm=polygons[i],
                probability=1.0 / len(members),
                label=labels[i],
                frame_source=frames[i],
            )
            for i in members
        )
        objects.append(
            KnowledgeObject(
                name=name,
                description="MPEG-7 CE-Shape-1 silhouette",
                source=str(root),
                views=views,
                instances=tuple(v.name for v in views),
            )
        )
    return KnowledgeBase("mpeg7", tuple(objects), settings)


# ---------------------------------------------------------------------------------------------------
# report


@dataclass(frozen=True)
class ViewResult:
    """One (test view, method) pair. Metrics are None for a view without a cage in truth.

    ``x0_error_x`` |dx| / l, ``x0_error_theta`` |dtheta| rad, ``y0_error`` |dy| / l; ``squeeze`` the
    outcome of the squeeze from the suggested start (None when not checked); ``success`` inside and
    squeezed to X0; ``false_cage`` a cage predicted where there is none. ``top_task`` / ``top_score``:
    the most similar task and its Sv; ``nearest_uncaged``: the most similar stored view has no cage.
    ``detail``: the copied view of ``nearest_view`` / ``oracle_view``, "extrapolated" for a fallback.
    """

    fold: str
    object: str
    view: str
    probability: float
    method: str
    caged: bool
    iou: float | None
    precision: float | None
    x0_error_x: float | None
    x0_error_theta: float | None
    y0_error: float | None
    start_inside: bool | None
    squeeze: str | None
    success: bool | None
    false_cage: bool
    top_task: str
    top_score: float
    nearest_uncaged: bool
    detail: str


@dataclass(frozen=True)
class ObjectResult:
    """Pose-weighted means over one object's caged views, for one method."""

    object: str
    method: str
    n_views: int
    n_caged: int
    iou: float | None
    precision: float | None
    x0_error_x: float | None
    x0_error_theta: float | None
    start_inside: float | None
    success: float | None
    n_success: int
    n_checked: int
    false_cages: int


@dataclass(frozen=True)
class MethodSummary:
    """Means over objects (each object once) of the per-object results, for one method."""

    method: str
    n_objects: int
    n_views: int
    n_caged_views: int
    iou: float | None
    precision: float | None
    x0_error_x: float | None
    x0_error_theta: float | None
    start_inside: float | None
    success: float | None
    n_success: int
    n_checked: int
    no_cage_views: int
    false_cages: int


@dataclass(frozen=True)
class CurvePoint:
    """Mean IoU and precision over the test objects of one (training size, seed) of the curve."""

    method: str
    n_objects: int
    seed: int
    test_set: str
    n_test_objects: int
    iou: float
    precision: float


def _clean(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    return value


def _fmt(value: float | None, digits: int = 3) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def _pct(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.0f} %"


@dataclass(frozen=True)
class EvaluationReport:
    """Everything one protocol measured: per-view rows, per-object means, overall means, the curve."""

    protocol: str
    knowledge_base: str
    test_set: str
    methods: tuple[str, ...]
    views: tuple[ViewResult, ...]
    objects: tuple[ObjectResult, ...]
    overall: tuple[MethodSummary, ...]
    curve: tuple[CurvePoint, ...]
    hyperparameters: Mapping[str, Any]
    zero_shot: Mapping[str, Any]
    settings: Mapping[str, Any]
    timings_s: Mapping[str, float] = field(compare=False)

    def summary(self, method: str) -> MethodSummary:
        for s in self.overall:
            if s.method == method:
                return s
        raise KeyError(method)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready (NaN and inf become null)."""
        doc: dict[str, Any] = _clean(asdict(self))
        return doc

    def curve_table(self) -> list[tuple[str, str, int, float, float, int]]:
        """(method, test set, n_objects, mean IoU over seeds, std, seeds)."""
        groups: dict[tuple[str, str, int], list[float]] = {}
        for p in self.curve:
            groups.setdefault((p.method, p.test_set, p.n_objects), []).append(p.iou)
        return [
            (m, t, n, float(np.mean(v)), float(np.std(v)), len(v)) for (m, t, n), v in sorted(groups.items())
        ]

    def markdown(self) -> str:
        """The tables: overall (methods x metrics), per object (IoU / success), no-cage views, curve."""
        out = [f"### {self.protocol}: train {self.knowledge_base}, test {self.test_set}", ""]
        if self.overall and self.views:  # the curve has no per-view rows
            out += [
                "| method | objects | views (caged) | IoU | precision | abs dx / l | abs dθ (deg) "
                "| start inside | success | false cages |",
                "|---|---|---|---|---|---|---|---|---|---|",
            ]
            for s in self.overall:
                dtheta = None if s.x0_error_theta is None else math.degrees(s.x0_error_theta)
                out.append(
                    f"| {s.method} | {s.n_objects} | {s.n_views} ({s.n_caged_views}) | {_fmt(s.iou)} "
                    f"| {_fmt(s.precision)} | {_fmt(s.x0_error_x)} | {_fmt(dtheta, 1)} "
                    f"| {_pct(s.start_inside)} | {_pct(s.success)} ({s.n_success}/{s.n_checked}) "
                    f"| {s.false_cages}/{s.no_cage_views} |"
                )
            out.append("")
        if self.objects:
            names = list(dict.fromkeys(o.object for o in self.objects))
            by = {(o.object, o.method): o for o in self.objects}
            out += [
                "| object | " + " | ".join(self.methods) + " |",
                "|---|" + "---|" * len(self.methods),
            ]
            for name in names:
                cells = []
                for m in self.methods:
                    o = by.get((name, m))
                    if o is None or o.iou is None:
                        cells.append("no cage" if o is not None else "-")
                    else:
                        succ = "" if o.success is None else f" / {_pct(o.success)}"
                        cells.append(f"{_fmt(o.iou, 2)}{succ}")
                out.append(f"| {name} | " + " | ".join(cells) + " |")
            out += ["", "(cells: pose-weighted IoU / suggested-start success)", ""]
        if self.curve:
            out += ["| method | test set | training objects | mean IoU | std over seeds | seeds |"]
            out += ["|---|---|---|---|---|---|"]
            for m, t, n, mean, std, k in self.curve_table():
                out.append(f"| {m} | {t} | {n} | {mean:.3f} | {std:.3f} | {k} |")
            out.append("")
        return "\n".join(out)


# ---------------------------------------------------------------------------------------------------
# internals: test cases, truths, folds


@dataclass(frozen=True)
class _Case:
    """A test view: its polygon (the frame its label and truth live in) and the query quantities."""

    key: str
    object: str
    view: str
    probability: float
    polygon: FloatArray
    label: Label
    x: FloatArray
    alpha: float
    scale: float


@dataclass(frozen=True)
class _Member:
    X0: tuple[float, float, float]
    folded: BaseGeometry
    basin: Basin


@dataclass(frozen=True)
class _Truth:
    members: tuple[_Member, ...]


@dataclass(frozen=True)
class _Prediction:
    y: FloatArray
    alpha: float  # theta in the truth frame = theta of the label's frame - alpha
    detail: str


@dataclass(frozen=True)
class _Weights:
    weights: FloatArray
    extrapolated: bool
    top_task: int
    top_score: float
    nearest_caged: int  # stored-view index
    nearest_uncaged: bool


@dataclass
class _Fold:
    tasks: tuple[str, ...]
    model: MTKRModel
    task_data: tuple[TaskData, ...]
    stored: IntArray  # (n,): stored-view indices of every view of a task object
    stored_task: IntArray  # (n,): their task columns
    mean_labels: FloatArray  # (T, 5 + m_y)
    _single: list[tuple[FloatArray, FloatArray]] | None = None

    def single(self, ridge: float) -> list[tuple[FloatArray, FloatArray]]:
        """(beta (p, m_y), centre) of each task fit alone (the per-task ridge of Algorithm 2, step 1)."""
        if self._single is None:
            hp = self.model.hyperparameters
            assert hp.bandwidth is not None
            out = []
            for t in self.task_data:
                c = t.centre
                a = t.weights * kernel_weights(t.X, c, hp.bandwidth)
                root = np.sqrt(a)[:, None]
                Phi = root * design_matrix(t.X, c, hp.design)
                Y = root * t.Y
                gram = Phi @ Phi.T + ridge * np.eye(len(Phi))
                beta = Phi.T @ np.linalg.solve(gram, Y)
                out.append((beta, c))
            self._single = out
        return self._single


def _weighted_mean(values: Sequence[float], weights: Sequence[float]) -> float:
    w = np.asarray(weights, dtype=np.float64)
    return float(np.dot(w, np.asarray(values, dtype=np.float64)) / w.sum())


class Evaluator:
    """Caches shared by the protocols and by hyperparameter sweeps: similarity matches, exact truths,
    fitted folds.

    Parameters
    ----------
    kb : KnowledgeBase
        The stored (training) views: every protocol trains on objects of this knowledge base.
    shape : ShapeContextSettings
        The descriptors' settings (those of the ``ZeroShotSettings`` to evaluate).
    progress : bool
        Progress bars on stderr.
    """

    def __init__(
        self, kb: KnowledgeBase, shape: ShapeContextSettings | None = None, *, progress: bool = False
    ):
        self.kb = kb
        self.shape = shape or ShapeContextSettings()
        self.progress = progress
        views: list[tuple[str, View]] = [(o.name, v) for o in kb.objects for v in o.views]
        self._stored_object = [o for o, _ in views]
        self._stored_views = [v for _, v in views]
        self._stored_index = {(o, v.name): i for i, (o, v) in enumerate(views)}
        self._index = ShapeIndex(
            [describe(np.asarray(v.polygon_mm, dtype=np.float64), self.shape) for v in self._stored_views],
            self.shape,
        )
        self._queries: dict[str, tuple[ShapeDescriptor, FloatArray]] = {}  # key -> descriptor, cheap
        self._matches: dict[tuple[str, int], ShapeMatch] = {}
        self._truths: dict[str, _Truth] = {}
        self._folds: dict[tuple[tuple[str, ...], MTKRHyperparameters], _Fold] = {}

    # -- cases --------------------------------------------------------------------------------------

    def cases(self, kb: KnowledgeBase, prefix: str) -> list[_Case]:
        out = []
        for obj in kb.objects:
            for view in obj.views:
                canonical, frame = canonical_polygon(view.polygon_mm)
                key = f"{prefix}:{obj.name}:{view.name}"
                if key not in self._queries:
                    descriptor = describe(canonical, self.shape)
                    self._queries[key] = (descriptor, self._index.cheap_distances(descriptor))
                out.append(
                    _Case(
                        key=key,
                        object=obj.name,
                        view=view.name,
                        probability=view.probability,
                        polygon=np.asarray(view.polygon_mm, dtype=np.float64),
                        label=view.label,
                        x=feature_x(canonical, kb.settings.m_x),
                        alpha=frame.alpha,
                        scale=frame.scale_mm,
                    )
                )
        return out

    # -- similarity -----------------------------------------------------------------------------------

    def _match(self, key: str, stored: int) -> ShapeMatch:
        found = self._matches.get((key, stored))
        if found is None:
            found = match(self._queries[key][0], self._index.descriptors[stored], self.shape)
            self._matches[(key, stored)] = found
        return found

    def distances(self, case: _Case, stored: Sequence[int], shortlist: int | None) -> dict[int, float]:
        """d_p of the shortlisted stored views (for the calibration of d_thd)."""
        return {i: self._match(case.key, i).distance for i in self._shortlist(case, stored, shortlist)}

    def _shortlist(self, case: _Case, stored: Sequence[int], shortlist: int | None) -> list[int]:
        cheap = self._queries[case.key][1]
        candidates = np.asarray(stored, dtype=np.int64)
        order = candidates[np.argsort(cheap[candidates], kind="stable")]
        return [int(i) for i in (order if shortlist is None else order[:shortlist])]

    def _weights(self, case: _Case, fold: _Fold, zs: ZeroShotSettings) -> _Weights:
        """Task weights as ``ZeroShotPredictor.predict`` computes them, and the nearest views."""
        stored = [int(i) for i in fold.stored]
        task_of = {int(i): int(t) for i, t in zip(fold.stored, fold.stored_task, strict=True)}
        best = np.full(len(fold.tasks), -np.inf)
        nearest_caged, nearest_caged_sv = -1, -np.inf
        nearest_any, nearest_any_sv = -1, -np.inf
        for i in self._shortlist(case, stored, zs.shortlist):
            sv = similarity(self._match(case.key, i), zs.d_thd)
            t = task_of[i]
            best[t] = max(best[t], sv)
            if sv > nearest_any_sv:
                nearest_any, nearest_any_sv = i, sv
            if self._stored_views[i].caged and sv > nearest_caged_sv:
                nearest_caged, nearest_caged_sv = i, sv
        if nearest_caged < 0:  # no caged view in the shortlist: the cheapest caged one
            caged = [i for i in self._shortlist(case, stored, None) if self._stored_views[i].caged]
            nearest_caged = caged[0]
        weights = similarity_weight(np.where(np.isfinite(best), best, 0.0), zs.gamma)
        extrapolated = not np.any(weights > 0)
        if extrapolated:
            weights = np.zeros(len(fold.tasks))
            weights[int(np.argmax(best))] = 1.0
        top = int(np.argmax(best))
        return _Weights(
            np.asarray(weights, dtype=np.float64),
            extrapolated,
            top,
            float(best[top]),
            nearest_caged,
            not self._stored_views[nearest_any].caged,
        )

    # -- truth ----------------------------------------------------------------------------------------

    def _exact(self, case: _Case) -> CagingResult:
        settings = self.kb.settings
        result = caging_set(case.polygon, pin_radius=settings.pin_radius_mm, grid_shape=case.label.grid_shape)
        if case.label.X0 is not None and (
            result.primary is None or not np.allclose(result.primary.X0, case.label.X0, atol=1e-9)
        ):
            raise RuntimeError(
                f"{case.key}: recomputed primary X0 {None if result.primary is None else result.primary.X0} "
                f"differs from the cached label's {case.label.X0}: stale label cache?"
            )
        return result

    def _truth(self, case: _Case, result: CagingResult | None = None) -> _Truth:
        found = self._truths.get(case.key)
        if found is not None:
            return found
        result = result if result is not None else self._exact(case)
        members: list[_Member] = []
        if result.families:
            for basin in result.families[0].members:
                section = basin_section(basin, result.grid, result.landscape, result.tolerance)
                geom = normalised_section(((p.exterior, *p.holes) for p in section.pieces), case.scale)
                light = replace(basin, region=np.empty(0, dtype=np.int64))
                members.append(_Member(basin.X0, fold_theta(geom, basin.X0[2]), light))
        truth = _Truth(tuple(members))
        self._truths[case.key] = truth
        return truth

    # -- folds ----------------------------------------------------------------------------------------

    def fold(self, train_objects: Sequence[str], hp: MTKRHyperparameters) -> _Fold:
        """MTKR fitted on the caged views of ``train_objects`` (cached); latent_k is clamped to the
        number of tasks."""
        names = tuple(n for n in (o.name for o in self.kb.objects) if n in set(train_objects))
        key = (names, hp)
        found = self._folds.get(key)
        if found is not None:
            return found
        tasks = []
        for name in names:
            X, Y, w = self.kb.training_arrays(name)
            if len(X):
                tasks.append(TaskData(name, X, Y, w / w.sum()))
        if len(tasks) < 2:
            raise InvalidInputError(f"a fold needs 2 or more objects with a caged view, got {len(tasks)}")
        model = fit(tasks, replace(hp, latent_k=min(hp.latent_k, len(tasks))))
        column = {t.name: k for k, t in enumerate(tasks)}
        stored = [i for i, o in enumerate(self._stored_object) if o in column]
        means = np.array([t.weights @ t.Y / t.weights.sum() for t in tasks])
        fold = _Fold(
            tasks=tuple(t.name for t in tasks),
            model=model,
            task_data=tuple(tasks),
            stored=np.asarray(stored, dtype=np.int64),
            stored_task=np.asarray([column[self._stored_object[i]] for i in stored], dtype=np.int64),
            mean_labels=means,
        )
        self._folds[key] = fold
        return fold

    # -- predictions ----------------------------------------------------------------------------------

    def _predictions(
        self, case: _Case, fold: _Fold, zs: ZeroShotSettings, methods: Sequence[str], ridge: float
    ) -> tuple[dict[str, _Prediction], _Weights]:
        w = self._weights(case, fold, zs)
        out: dict[str, _Prediction] = {}
        note = "extrapolated" if w.extrapolated else ""
        norm = w.weights / w.weights.sum()
        for m in methods:
            if m == "mtkr":
                out[m] = _Prediction(fold.model.predict_zero_shot(w.weights, case.x), case.alpha, note)
            elif m == "nearest_view":
                view = self._stored_views[w.nearest_caged]
                assert view.y is not None
                out[m] = _Prediction(
                    view.y, case.alpha, f"{self._stored_object[w.nearest_caged]}/{view.name}"
                )
            elif m == "weighted_mean":
                out[m] = _Prediction(norm @ fold.mean_labels, case.alpha, note)
            elif m == "single_task":
                design = fold.model.hyperparameters.design
                ys = [design_matrix(case.x, c, design)[0] @ beta for beta, c in fold.single(ridge)]
                out[m] = _Prediction(norm @ np.array(ys), case.alpha, note)
            elif m == "encoding" and case.label.y is not None:
                out[m] = _Prediction(case.label.y, 0.0, "")  # the label lives in the truth frame
        return out, w

    def _oracle(self, case: _Case, fold: _Fold, truth: _Truth) -> _Prediction | None:
        best: tuple[float, int] | None = None
        for i in (int(j) for j in fold.stored):
            view = self._stored_views[i]
            if view.y is None:
                continue
            iou = self._geometry(_Prediction(view.y, case.alpha, ""), case, truth)[0]
            if best is None or iou > best[0]:
                best = (iou, i)
        if best is None:
            return None
        view = self._stored_views[best[1]]
        assert view.y is not None
        return _Prediction(view.y, case.alpha, f"{self._stored_object[best[1]]}/{view.name}")

    def _geometry(
        self, pred: _Prediction, case: _Case, truth: _Truth
    ) -> tuple[float, float, tuple[float, float, float], int, BaseGeometry, tuple[float, float, float]]:
        """(IoU, precision, X0 errors, member, predicted geometry, predicted X0 (mm, mm, rad))."""
        scale = case.scale
        polygon = section_to_input(decode_label(pred.y, scale), pred.alpha)
        x0, theta0 = label_centre(pred.y, scale)
        X0 = (x0, label_y0(pred.y, scale), float(math.remainder(theta0 - pred.alpha, TWO_PI)))
        geom = _polygon(polygon, scale)
        errors = [x0_error(X0, m.X0, scale) for m in truth.members]
        k = int(np.argmin([math.hypot(*e) for e in errors]))
        member = truth.members[k]
        folded = fold_theta(geom, member.X0[2])
        return (
            section_iou(folded, member.folded),
            section_precision(folded, member.folded),
            errors[k],
            k,
            geom,
            X0,
        )

    # -- one fold's test views ------------------------------------------------------------------------

    def _evaluate_cases(
        self,
        fold_name: str,
        cases: Sequence[_Case],
        fold: _Fold,
        zs: ZeroShotSettings,
        hp: MTKRHyperparameters,
        methods: Sequence[str],
        check_starts: bool,
        bar: Progress | None,
    ) -> list[ViewResult]:
        rows = []
        for case in cases:
            result = self._exact(case) if check_starts and case.label.caged else None
            truth = self._truth(case, result)
            preds, w = self._predictions(case, fold, zs, methods, hp.ridge)
            if "oracle_view" in methods and truth.members:
                oracle = self._oracle(case, fold, truth)
                if oracle is not None:
                    preds["oracle_view"] = oracle
            top = fold.tasks[w.top_task]
            for method in methods:
                pred = preds.get(method)
                base = ViewResult(
                    fold=fold_name,
                    object=case.object,
                    view=case.view,
                    probability=case.probability,
                    method=method,
                    caged=bool(truth.members),
                    iou=None,
                    precision=None,
                    x0_error_x=None,
                    x0_error_theta=None,
                    y0_error=None,
                    start_inside=None,
                    squeeze=None,
                    success=None,
                    false_cage=not truth.members and pred is not None,
                    top_task=top,
                    top_score=w.top_score,
                    nearest_uncaged=w.nearest_uncaged,
                    detail="" if pred is None else pred.detail,
                )
                if not truth.members:
                    rows.append(base)
                    continue
                if pred is None:
                    continue
                iou, precision, (dx, dy, dtheta), k, geom, X0 = self._geometry(pred, case, truth)
                inside: bool | None = None
                squeezed: str | None = None
                success: bool | None = None
                if result is not None and not geom.is_empty:
                    u, theta = most_tolerant_point(geom)
                    member = truth.members[k]
                    inside = bool(member.folded.covers(Point(u, _fold_point(theta, member.X0[2]))))
                    start = (u * case.scale, X0[1], theta)
                    descent = squeeze(result.polygon, start, result.grid, result.pin_radius)
                    outcome = classify_squeeze(
                        descent, result.families[0].members[k], result.grid, result.tolerance
                    )
                    squeezed = outcome.value
                    success = inside and outcome is SqueezeOutcome.CAGED
                elif result is not None:
                    inside, success = False, False
                rows.append(
                    replace(
                        base,
                        iou=iou,
                        precision=precision,
                        x0_error_x=dx,
                        x0_error_theta=dtheta,
                        y0_error=dy,
                        start_inside=inside,
                        squeeze=squeezed,
                        success=success,
                    )
                )
            if bar is not None:
                bar.advance()
        return rows

    # -- protocols ------------------------------------------------------------------------------------

    def run(
        self,
        protocol: Protocol,
        *,
        novel: KnowledgeBase | None = None,
        hyperparameters: MTKRHyperparameters | None = None,
        zero_shot_settings: ZeroShotSettings | None = None,
        methods: Sequence[str] = METHODS,
        check_starts: bool = True,
        curve_sizes: Sequence[int] = DEFAULT_CURVE_SIZES,
        curve_seeds: int = DEFAULT_CURVE_SEEDS,
        curve_holdout: int = DEFAULT_CURVE_HOLDOUT,
    ) -> EvaluationReport:
        """One protocol (see the module docstring). ``novel`` is the test set of "novel" and "mpeg7"
        (for "mpeg7" pass ``mpeg7_knowledge_base(...)``) and an extra test set of "curve"."""
        t0 = time.perf_counter()
        hp = hyperparameters or MTKRHyperparameters()
        zs = zero_shot_settings or ZeroShotSettings(shape=self.shape)
        if zs.shape != self.shape:
            raise InvalidInputError("zero_shot_settings.shape differs from the Evaluator's shape settings")
        unknown = sorted(set(methods) - set(ALL_METHODS))
        if unknown or not methods:
            raise InvalidInputError(
                f"methods must be a non-empty subset of {ALL_METHODS}, got {list(methods)}"
            )
        methods = tuple(methods)
        if protocol not in PROTOCOLS:
            raise InvalidInputError(f"protocol must be one of {PROTOCOLS}, got {protocol!r}")
        rows: list[ViewResult] = []
        curve: list[CurvePoint] = []
        test_name = self.kb.name
        if protocol == "loo":
            cases = self.cases(self.kb, "kb")
            bar = Progress(len(cases), "loo", enabled=self.progress)
            for obj in self.kb.objects:
                fold = self.fold([n for n in self.kb.names() if n != obj.name], hp)
                assert obj.name not in fold.tasks
                mine = [c for c in cases if c.object == obj.name]
                rows += self._evaluate_cases(
                    f"without {obj.name}", mine, fold, zs, hp, methods, check_starts, bar
                )
            bar.close()
        elif protocol in ("novel", "mpeg7"):
            if novel is None:
                raise InvalidInputError(f"protocol {protocol!r} needs a test set (novel)")
            test_name = novel.name
            cases = self.cases(novel, novel.name)
            fold = self.fold(self.kb.names(), hp)
            bar = Progress(len(cases), protocol, enabled=self.progress)
            rows += self._evaluate_cases("all", cases, fold, zs, hp, methods, check_starts, bar)
            bar.close()
        else:
            curve = self._curve(novel, hp, zs, methods, curve_sizes, curve_seeds, curve_holdout)
            test_name = f"held-out {self.kb.name}" + ("" if novel is None else f" and {novel.name}")
        objects, overall = _aggregate(rows, methods)
        return EvaluationReport(
            protocol=protocol,
            knowledge_base=self.kb.name,
            test_set=test_name,
            methods=methods,
            views=tuple(rows),
            objects=tuple(objects),
            overall=tuple(overall),
            curve=tuple(curve),
            hyperparameters=hp.as_dict(),
            zero_shot=zs.as_dict(),
            settings={
                "label_settings": self.kb.settings.token(),
                "metric_plane": "(x / l, theta), theta folded onto one turn",
                "start": "pole of inaccessibility of the predicted polygon in (x / l, theta), at the "
                "predicted y0",
                "squeeze_tolerance": "classify_squeeze: within 2 grid cells of the member's X0 in x, y and "
                "theta, or in its basin region with g <= g0 + delta (delta = dx + dy)",
                "check_starts": check_starts,
                "curve": {"sizes": list(curve_sizes), "seeds": curve_seeds, "holdout": curve_holdout},
            },
            timings_s={"total": time.perf_counter() - t0},
        )

    def _curve(
        self,
        novel: KnowledgeBase | None,
        hp: MTKRHyperparameters,
        zs: ZeroShotSettings,
        methods: Sequence[str],
        sizes: Sequence[int],
        seeds: int,
        holdout: int,
    ) -> list[CurvePoint]:
        names = self.kb.names()
        if holdout < 1 or holdout > len(names) - 2:
            raise InvalidInputError(f"curve_holdout must be in [1, {len(names) - 2}], got {holdout}")
        kb_cases = self.cases(self.kb, "kb")
        novel_cases = [] if novel is None else self.cases(novel, novel.name)
        points: list[CurvePoint] = []
        plan: list[tuple[int, int, list[str], list[str]]] = []
        for seed in range(seeds):
            order = [names[i] for i in np.random.default_rng(seed).permutation(len(names))]
            test, pool = order[:holdout], order[holdout:]
            plan.extend((seed, n, test, pool[:n]) for n in sizes if 2 <= n <= len(pool))
        bar = Progress(len(plan), "curve", enabled=self.progress)
        for seed, n, test, train in plan:
            try:
                fold = self.fold(train, hp)
            except InvalidInputError:
                bar.advance()
                continue  # fewer than two caged objects among the first n
            sets = [("held-out", [c for c in kb_cases if c.object in set(test)])]
            if novel_cases:
                sets.append((novel.name if novel is not None else "novel", novel_cases))
            for set_name, cases in sets:
                rows = self._evaluate_cases(
                    f"seed {seed}, {n} objects", cases, fold, zs, hp, methods, False, None
                )
                objects, _ = _aggregate(rows, methods)
                for m in methods:
                    mine = [o for o in objects if o.method == m and o.iou is not None]
                    if mine:
                        points.append(
                            CurvePoint(
                                m,
                                n,
                                seed,
                                set_name,
                                len(mine),
                                float(np.mean([o.iou for o in mine if o.iou is not None])),
                                float(np.mean([o.precision for o in mine if o.precision is not None])),
                            )
                        )
            bar.advance()
        bar.close()
        return points


def _pose_mean(rows: Sequence[ViewResult], attr: str) -> float | None:
    """Stable-pose-probability-weighted mean of a metric over views that have it."""
    vals = [(float(getattr(r, attr)), r.probability) for r in rows if getattr(r, attr) is not None]
    if not vals or sum(p for _, p in vals) <= 0:
        return None
    return _weighted_mean([v for v, _ in vals], [p for _, p in vals])


def _object_mean(objects: Sequence[ObjectResult], attr: str) -> float | None:
    vals = [float(getattr(o, attr)) for o in objects if getattr(o, attr) is not None]
    return float(np.mean(vals)) if vals else None


def _aggregate(
    rows: Sequence[ViewResult], methods: Sequence[str]
) -> tuple[list[ObjectResult], list[MethodSummary]]:
    """Per-object pose-weighted means, then per-method means over objects."""
    objects: list[ObjectResult] = []
    overall: list[MethodSummary] = []
    names = list(dict.fromkeys(r.object for r in rows))
    for method in methods:
        mine = [r for r in rows if r.method == method]
        per_object = []
        for name in names:
            views = [r for r in mine if r.object == name]
            if not views:
                continue
            caged = [r for r in views if r.caged]
            checked = [r for r in caged if r.success is not None]
            per_object.append(
                ObjectResult(
                    object=name,
                    method=method,
                    n_views=len(views),
                    n_caged=len(caged),
                    iou=_pose_mean(caged, "iou"),
                    precision=_pose_mean(caged, "precision"),
                    x0_error_x=_pose_mean(caged, "x0_error_x"),
                    x0_error_theta=_pose_mean(caged, "x0_error_theta"),
                    start_inside=_pose_mean(checked, "start_inside"),
                    success=_pose_mean(checked, "success"),
                    n_success=sum(bool(r.success) for r in checked),
                    n_checked=len(checked),
                    false_cages=sum(r.false_cage for r in views),
                )
            )
        objects += per_object
        overall.append(
            MethodSummary(
                method=method,
                n_objects=sum(o.n_caged > 0 for o in per_object),
                n_views=sum(o.n_views for o in per_object),
                n_caged_views=sum(o.n_caged for o in per_object),
                iou=_object_mean(per_object, "iou"),
                precision=_object_mean(per_object, "precision"),
                x0_error_x=_object_mean(per_object, "x0_error_x"),
                x0_error_theta=_object_mean(per_object, "x0_error_theta"),
                start_inside=_object_mean(per_object, "start_inside"),
                success=_object_mean(per_object, "success"),
                n_success=sum(o.n_success for o in per_object),
                n_checked=sum(o.n_checked for o in per_object),
                no_cage_views=sum(o.n_views - o.n_caged for o in per_object),
                false_cages=sum(o.false_cages for o in per_object),
            )
        )
    return objects, overall


def evaluate(
    protocol: Protocol,
    *,
    kb: KnowledgeBase,
    novel: KnowledgeBase | None = None,
    mpeg7_dir: Path | None = None,
    hyperparameters: MTKRHyperparameters | None = None,
    zero_shot_settings: ZeroShotSettings | None = None,
    methods: Sequence[str] = METHODS,
    progress: bool = False,
    check_starts: bool = True,
    mpeg7_per_class: int = 1,
    mpeg7_size_mm: float = DEFAULT_MPEG7_SIZE_MM,
    curve_sizes: Sequence[int] = DEFAULT_CURVE_SIZES,
    curve_seeds: int = DEFAULT_CURVE_SEEDS,
    curve_holdout: int = DEFAULT_CURVE_HOLDOUT,
    cache_dir: Path | None = None,
    workers: int | None = None,
) -> EvaluationReport:
    """Evaluate learned caging on one protocol (module docstring).

    Parameters
    ----------
    protocol : "loo", "novel", "mpeg7" or "curve"
    kb : the knowledge base to train on ("loo" and "curve" also test on it)
    novel : the test set of "novel" (e.g. ``build_knowledge_base("novel")``); optional extra test set of
        "curve"
    mpeg7_dir : the MPEG-7 ``png`` folder, for "mpeg7"
    hyperparameters, zero_shot_settings : the MTKR fit and the similarity weighting (defaults: the
        classes' defaults)
    methods : rows; any of ``METHODS`` and ``DIAGNOSTIC_METHODS``
    check_starts : run the squeeze check of the suggested starts (the curve never does)
    mpeg7_per_class, mpeg7_size_mm : MPEG-7 images per class and their size (largest extent)
    curve_sizes, curve_seeds, curve_holdout : training sizes, seeds and held-out objects per seed
    cache_dir, workers : label cache and label processes for the MPEG-7 labels (defaults: the knowledge
        base's cache, all cores)
    """
    zs = zero_shot_settings or ZeroShotSettings()
    test = novel
    if protocol == "mpeg7":
        if mpeg7_dir is None:
            raise InvalidInputError("protocol 'mpeg7' needs mpeg7_dir (the MPEG-7 png folder)")
        from app.knowledge import default_cache_dir

        test = mpeg7_knowledge_base(
            mpeg7_dir,
            kb.settings,
            per_class=mpeg7_per_class,
            size_mm=mpeg7_size_mm,
            cache_dir=cache_dir if cache_dir is not None else default_cache_dir(),
            workers=workers,
            progress=progress,
        )
    evaluator = Evaluator(kb, zs.shape, progress=progress)
    return evaluator.run(
        protocol,
        novel=test,
        hyperparameters=hyperparameters,
        zero_shot_settings=zs,
        methods=methods,
        check_starts=check_starts,
        curve_sizes=curve_sizes,
        curve_seeds=curve_seeds,
        curve_holdout=curve_holdout,
    )
