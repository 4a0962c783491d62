"""Evaluation: the metrics on hand-made polygons, the protocols' bookkeeping, and the report's rows.

The knowledge bases are labelled on the coarse grid of tests/knowledge (about 10 ms a view): these tests
check what is compared with what, not how well the model does (docs/learning.md has the numbers).
"""

from __future__ import annotations

import json
import math
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from shapely.geometry import Polygon, box

from app.core.learning import MTKRHyperparameters
from app.core.learning.zero_shot import ZeroShotPredictor, ZeroShotSettings
from app.knowledge import KnowledgeBase, build_knowledge_base
from app.training.evaluation import (
    ALL_METHODS,
    METHODS,
    Evaluator,
    evaluate,
    fold_theta,
    most_tolerant_point,
    mpeg7_knowledge_base,
    normalised_section,
    section_iou,
    section_precision,
    x0_error,
)
from tests.knowledge.conftest import COARSE_GRID

# small and quick: the bookkeeping does not depend on the fit's quality
HP = MTKRHyperparameters(latent_k=2, design="linear", max_iter=20)
MPEG7_PNG = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "mpeg7" / "png"


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("labels")


@pytest.fixture(scope="module")
def paper(cache: Path) -> KnowledgeBase:
    return build_knowledge_base("paper", cache_dir=cache, workers=1, grid_shape=COARSE_GRID, progress=False)


@pytest.fixture(scope="module")
def novel(cache: Path) -> KnowledgeBase:
    return build_knowledge_base("novel", cache_dir=cache, workers=1, grid_shape=COARSE_GRID, progress=False)


# ---------------------------------------------------------------------------------------------------
# metrics


def test_iou_of_a_polygon_with_itself_is_one() -> None:
    p = Polygon([(0, 0), (2, 0), (2, 1), (0, 1)])
    assert section_iou(p, p) == pytest.approx(1.0)
    assert section_precision(p, p) == pytest.approx(1.0)


def test_overlap_formulas() -> None:
    a, b = box(0, 0, 1, 1), box(0.5, 0, 1.5, 1)
    inter, union = 0.5, 1.5
    assert section_iou(a, b) == pytest.approx(inter / union)
    assert section_precision(a, b) == pytest.approx(inter / 1.0)
    assert section_iou(a, box(3, 3, 4, 4)) == 0.0


def test_precision_of_a_subset_is_one_and_its_iou_the_area_ratio() -> None:
    true = box(-1, -1, 1, 1)
    inner = box(-0.5, -0.5, 0.5, 0.5)
    assert section_precision(inner, true) == pytest.approx(1.0)
    assert section_iou(inner, true) == pytest.approx(inner.area / true.area)
    assert section_precision(Polygon(), true) == 0.0


def test_theta_is_periodic_a_whole_turn_changes_nothing() -> None:
    p = box(-0.2, 2.5, 0.2, 3.6)  # straddles theta = pi: the window about 0 cuts it in two
    shifted = box(-0.2, 2.5 - 2 * math.pi, 0.2, 3.6 - 2 * math.pi)
    a, b = fold_theta(p, 0.0), fold_theta(shifted, 0.0)
    assert a.area == pytest.approx(p.area)
    assert section_iou(a, b) == pytest.approx(1.0)
    assert a.bounds[1] >= -math.pi - 1e-12 and a.bounds[3] <= math.pi + 1e-12


def test_a_prediction_wider_than_a_turn_covers_the_cylinder_once() -> None:
    wide = box(0, -5, 1, 5)  # 10 rad > 2 pi
    assert fold_theta(wide, 0.3).area == pytest.approx(2 * math.pi)


def test_x0_error_formula() -> None:
    scale = 40.0
    dx, dy, dtheta = x0_error((3.0, -1.0, 3.0), (1.0, 1.0, -3.0), scale)
    assert dx == pytest.approx(2.0 / scale)
    assert dy == pytest.approx(2.0 / scale)
    assert dtheta == pytest.approx(2 * math.pi - 6.0)  # 3 and -3 rad are 0.28 rad apart, not 6


def test_normalised_section_divides_x_by_l() -> None:
    scale = 25.0
    ring = np.array([[0.0, 0.0], [50.0, 0.0], [50.0, 1.0], [0.0, 1.0]])  # 50 mm x 1 rad
    hole = np.array([[10.0, 0.25], [10.0, 0.75], [20.0, 0.75], [20.0, 0.25]])
    geom = normalised_section([(ring, hole)], scale)
    assert geom.area == pytest.approx((50.0 - 10.0 * 0.5) / scale)


def test_most_tolerant_point_of_a_square_is_its_centre() -> None:
    u, theta = most_tolerant_point(box(1.0, -0.2, 2.0, 0.8))  # a square: one deepest point
    assert u == pytest.approx(1.5, abs=2e-3) and theta == pytest.approx(0.3, abs=2e-3)


# ---------------------------------------------------------------------------------------------------
# protocols


def test_leave_one_out_never_trains_on_the_held_out_object(
    paper: KnowledgeBase, monkeypatch: pytest.MonkeyPatch
) -> None:
    evaluator = Evaluator(paper)
    calls: list[tuple[str, ...]] = []
    original = Evaluator.fold

    def spy(self: Evaluator, train: Sequence[str], hp: MTKRHyperparameters) -> Any:
        fold = original(self, train, hp)
        calls.append(fold.tasks)
        return fold

    monkeypatch.setattr(Evaluator, "fold", spy)
    report = evaluator.run("loo", hyperparameters=HP, check_starts=False)
    assert len(calls) == len(paper.objects)
    folds = {r.fold for r in report.views}
    assert folds == {f"without {n}" for n in paper.names()}
    for row in report.views:
        assert row.fold == f"without {row.object}"
    for held_out, tasks in zip(paper.names(), calls, strict=True):
        assert held_out not in tasks
        assert set(tasks) == {
            o.name for o in paper.objects if o.name != held_out and any(v.caged for v in o.views)
        }
    # every view of every object is tested exactly once per method
    for method in METHODS:
        tested = sorted((r.object, r.view) for r in report.views if r.method == method)
        assert tested == sorted((o.name, v.name) for o in paper.objects for v in o.views)


def test_evaluate_returns_rows_for_every_method(paper: KnowledgeBase, novel: KnowledgeBase) -> None:
    report = evaluate("novel", kb=paper, novel=novel, hyperparameters=HP, methods=ALL_METHODS, progress=False)
    assert report.methods == ALL_METHODS
    assert [s.method for s in report.overall] == list(ALL_METHODS)
    for method in METHODS:
        rows = [r for r in report.views if r.method == method]
        assert len(rows) == len(novel.views)
        caged = [r for r in rows if r.caged]
        assert all(r.iou is not None and 0.0 <= r.iou <= 1.0 for r in caged)
        assert all(r.success is not None for r in caged)  # the squeeze ran on every caged view
        # the learned rows always predict a cage: every view without one is a false cage
        assert sum(r.false_cage for r in rows) == sum(not v.caged for v in novel.views)
    assert {o.object for o in report.objects} == set(novel.names())
    encoding = report.summary("encoding")
    assert encoding.iou is not None and encoding.iou > 0.8  # the exact label through encode / decode
    text = report.markdown()
    assert all(m in text for m in ALL_METHODS)
    json.dumps(report.as_dict(), allow_nan=False)


def test_the_mtkr_row_is_what_zero_shot_predictor_predicts(
    paper: KnowledgeBase, novel: KnowledgeBase
) -> None:
    zs = ZeroShotSettings(shortlist=5, d_thd=0.2, gamma=2.0)
    evaluator = Evaluator(paper, zs.shape)
    fold = evaluator.fold(paper.names(), HP)
    stored = [(fold.tasks.index(o.name), v) for o in paper.objects if o.name in fold.tasks for v in o.views]
    predictor = ZeroShotPredictor(
        fold.model, [v.polygon_mm for _, v in stored], [t for t, _ in stored], [v.name for _, v in stored], zs
    )
    for case in evaluator.cases(novel, "novel"):
        predictions, weights = evaluator._predictions(case, fold, zs, ["mtkr"], HP.ridge)
        expected = predictor.predict(case.polygon)
        np.testing.assert_array_equal(predictions["mtkr"].y, expected.label)
        np.testing.assert_array_equal(weights.weights, expected.weights)


def test_curve_trains_on_nested_subsets_disjoint_from_its_test_objects(paper: KnowledgeBase) -> None:
    report = evaluate(
        "curve",
        kb=paper,
        hyperparameters=HP,
        methods=("mtkr", "nearest_view"),
        curve_sizes=(2, 3),
        curve_seeds=2,
        curve_holdout=1,
    )
    assert {(p.n_objects, p.seed) for p in report.curve} <= {(2, 0), (3, 0), (2, 1), (3, 1)}
    assert all(p.test_set == "held-out" and p.n_test_objects == 1 for p in report.curve)
    assert all(0.0 <= p.iou <= 1.0 for p in report.curve)
    for m, _, _, mean, std, _ in report.curve_table():
        assert m in ("mtkr", "nearest_view") and std >= 0 and 0 <= mean <= 1


@pytest.mark.skipif(not MPEG7_PNG.is_dir(), reason="the MPEG-7 data set is not next to the repository")
def test_mpeg7_silhouettes_are_scaled_and_labelled(paper: KnowledgeBase, tmp_path: Path, cache: Path) -> None:
    folder = tmp_path / "png"
    folder.mkdir()
    for name in ("apple-1.png", "apple-2.png", "bell-1.png"):
        shutil.copy(MPEG7_PNG / name, folder / name)
    kb = mpeg7_knowledge_base(folder, paper.settings, per_class=1, size_mm=60.0, cache_dir=cache, workers=1)
    assert kb.names() == ["apple", "bell"]
    for view in kb.views:
        d = view.polygon_mm[:, None, :] - view.polygon_mm[None, :, :]
        assert np.sqrt((d**2).sum(axis=2)).max() == pytest.approx(60.0)
        assert view.label.grid_shape == COARSE_GRID and view.probability == 1.0
