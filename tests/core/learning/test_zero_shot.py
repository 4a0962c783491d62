"""ZeroShotPredictor: similarity to stored views -> task weights -> MTKR -> section in the input frame."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.core.geometry import rotation
from app.core.learning import MTKRHyperparameters, MTKRModel, TaskData, fit
from app.core.learning.features import DEFAULT_M_X, canonical_polygon, feature_x
from app.core.learning.zero_shot import ZeroShotPredictor, ZeroShotSettings
from app.core.shape import ShapeContextSettings
from app.errors import InvalidInputError
from tests import shapes

# no symmetry at all, so its canonical frame is unique (an equal-armed L is symmetric about its diagonal)
ASYMMETRIC_L = np.array([[0, 0], [40, 0], [40, 10], [10, 10], [10, 30], [0, 30]], float)
FAST = ZeroShotSettings(shape=ShapeContextSettings(n_points=40, tps_iterations=1), shortlist=None)
M_Y = 8


def _views() -> dict[str, list[np.ndarray]]:
    return {
        "rectangle": [shapes.rectangle(60, 30), shapes.rectangle(50, 30)],
        "l_shape": [shapes.l_shape(50, 15), shapes.l_shape(40, 15)],
        "star": [shapes.star(5, 30, 12), shapes.star(5, 30, 16)],
    }


def _label(polygon: np.ndarray) -> np.ndarray:
    # a made-up smooth label of the canonical shape: only the plumbing is under test here
    x = feature_x(canonical_polygon(polygon)[0], DEFAULT_M_X)
    head = [0.05 * x[0], 0.1 * x[6], 0.0, 0.0, 0.02 * x[3]]
    return np.concatenate([head, 0.2 + 0.05 * x[: M_Y * 3 : 3]])


@pytest.fixture(scope="module")
def predictor() -> ZeroShotPredictor:
    views = _views()
    tasks = []
    for name, polys in views.items():
        X = np.array([feature_x(canonical_polygon(p)[0], DEFAULT_M_X) for p in polys])
        Y = np.array([_label(p) for p in polys])
        tasks.append(TaskData(name, X, Y))
    model = fit(tasks, MTKRHyperparameters(latent_k=2, design="linear"))
    outlines = [canonical_polygon(p)[0] for polys in views.values() for p in polys]
    names = [f"{n}/{i}" for n, polys in views.items() for i in range(len(polys))]
    task_of = [k for k, polys in enumerate(views.values()) for _ in polys]
    return ZeroShotPredictor(model, outlines, task_of, names, FAST)


def test_a_training_view_finds_its_own_task_first(predictor: ZeroShotPredictor) -> None:
    for shape, task in ((shapes.rectangle(60, 30), "rectangle"), (shapes.star(5, 30, 12), "star")):
        result = predictor.predict(shape)
        assert result.similarities[0].task == task
        assert result.similarities[0].score == pytest.approx(1.0, abs=1e-6)  # Sv of a shape with itself
        assert not result.extrapolated
        assert result.weights[predictor.model.task_index(task)] == max(result.weights)


def test_prediction_equals_the_model_with_the_same_weights(predictor: ZeroShotPredictor) -> None:
    polygon = shapes.l_shape(45, 15)
    result = predictor.predict(polygon)
    x = feature_x(canonical_polygon(polygon)[0], DEFAULT_M_X)
    np.testing.assert_allclose(result.label, predictor.model.predict_zero_shot(result.weights, x))


@settings(max_examples=15, deadline=None)
@given(angle=st.floats(-math.pi, math.pi), shift=st.tuples(st.floats(-50, 50), st.floats(-50, 50)))
def test_section_turns_against_the_object_and_ignores_where_it_lies(
    predictor: ZeroShotPredictor, angle: float, shift: tuple[float, float]
) -> None:
    # theta_input = theta_canonical - alpha: turning the object by phi turns its caging section by -phi;
    # x and y are offsets from the centroid and do not change. Tolerance 1e-2: the turned outline's
    # canonical copy equals the original's only to rounding, and the assignment in shape-context
    # matching can swap near-tied pairs, so the similarities (and through the weights the label) move
    # by up to about 1e-3; a frame error would move theta by the turn itself
    base = ASYMMETRIC_L
    ref = predictor.predict(base)
    moved = predictor.predict(base @ rotation(angle).T + np.asarray(shift))
    np.testing.assert_allclose(moved.label, ref.label, atol=1e-2)
    np.testing.assert_allclose(moved.polygon[:, 0], ref.polygon[:, 0], atol=1e-2 * ref.scale_mm)
    dtheta = moved.polygon[:, 1] - ref.polygon[:, 1]
    turns = np.remainder(dtheta + angle + math.pi, 2 * math.pi) - math.pi
    np.testing.assert_allclose(turns, 0.0, atol=2e-2)
    assert moved.stable_config[:2] == pytest.approx(ref.stable_config[:2], abs=1e-2 * ref.scale_mm)


def test_nothing_similar_falls_back_to_the_nearest_task_and_says_so() -> None:
    views = _views()
    tasks = [
        TaskData(
            n, np.array([feature_x(canonical_polygon(p)[0]) for p in v]), np.array([_label(p) for p in v])
        )
        for n, v in views.items()
    ]
    model = fit(tasks, MTKRHyperparameters(latent_k=2, design="linear"))
    outlines = [canonical_polygon(p)[0] for v in views.values() for p in v]
    task_of = [k for k, v in enumerate(views.values()) for _ in v]
    strict = ZeroShotSettings(d_thd=1e-6, shape=FAST.shape, shortlist=None)  # every Sv far below 0
    result = ZeroShotPredictor(model, outlines, task_of, [str(i) for i in task_of], strict).predict(
        shapes.knife()
    )
    assert result.extrapolated
    assert np.count_nonzero(result.weights) == 1


def test_inconsistent_views_are_refused(predictor: ZeroShotPredictor) -> None:
    with pytest.raises(InvalidInputError, match="one length"):
        ZeroShotPredictor(predictor.model, [shapes.square()], [0, 1], ["a"], FAST)
    with pytest.raises(InvalidInputError, match="index the model"):
        ZeroShotPredictor(predictor.model, [shapes.square()], [7], ["a"], FAST)
    with pytest.raises(InvalidInputError, match="gamma"):
        ZeroShotSettings(gamma=0.0)


def test_model_type_is_the_learning_core() -> None:
    assert MTKRModel.__module__ == "app.core.learning.mtkr"
