"""A learned X0 whose pins miss the object is reported, but never as a cage."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from app.core.geometry import polygon_centroid
from app.core.grasping import grasp_function
from app.report import learned_caging_set_document
from app.store import ModelStore
from app.training import load_predictor

ROOT = Path(__file__).resolve().parents[1]


def test_g_at_the_predicted_grasp_is_the_exact_g_there() -> None:
    predictor = load_predictor(ModelStore(ROOT / "model_store")).predictor
    for example in ("mug_top", "knife", "piston"):
        points = np.asarray(json.loads((ROOT / "app" / "examples" / f"{example}.json").read_text())["points"])
        learned = predictor.predict(points)
        expected = grasp_function(points - polygon_centroid(points), learned.stable_config)[0]
        assert learned.g_at_stable == expected or (math.isinf(expected) and math.isinf(learned.g_at_stable))
        doc = learned_caging_set_document(learned)
        assert doc["status"] == ("caged" if math.isfinite(expected) else "no_cage"), example


def test_a_missed_object_is_no_cage_with_its_reason() -> None:
    predictor = load_predictor(ModelStore(ROOT / "model_store")).predictor
    points = json.loads((ROOT / "app" / "examples" / "square.json").read_text())["points"]
    missed = dataclasses.replace(predictor.predict(points), g_at_stable=math.inf)
    doc = learned_caging_set_document(missed)
    assert doc["status"] == "no_cage" and "misses the object" in doc["reason"]
    assert doc["polygon"], "the prediction itself is still reported"
