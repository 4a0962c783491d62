"""build_knowledge_base and folders of meshes and polygons."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from app.core.geometry import canonical_frame
from app.errors import InvalidInputError
from app.knowledge import KnowledgeBase, build_knowledge_base, object_from_polygons
from app.knowledge import labels as labels_module
from app.knowledge.base import knowledge_base_from_folder
from app.knowledge.labels import Label, label_key
from app.knowledge.meshes import carton
from tests import shapes
from tests.conftest import REFERENCE_DIR
from tests.knowledge.conftest import COARSE, COARSE_GRID


def test_views_carry_feature_label_flag_and_hash(paper_kb: KnowledgeBase) -> None:
    m_x, m_y = paper_kb.settings.m_x, paper_kb.settings.m_y
    hashes = [v.content_hash for v in paper_kb.views]
    assert len(set(hashes)) == len(hashes)
    for view in paper_kb.views:
        assert view.x.shape == (m_x,)
        assert (view.y is not None) == view.caged
        if view.y is not None:
            assert view.y.shape == (5 + m_y,)
        assert view.content_hash == label_key(view.polygon_mm, paper_kb.settings)
        # the polygon is canonical: centroid at the origin, canonical axis on +x (the principal axis, or
        # for a hexagon the harmonic axis; a disc has neither and keeps alpha = 0)
        frame = canonical_frame(view.polygon_mm)
        assert frame.centroid == pytest.approx([0.0, 0.0], abs=1e-9 * view.scale_mm)
        assert math.remainder(frame.alpha, 2 * math.pi) == pytest.approx(0.0, abs=1e-6)
        assert frame.area == pytest.approx(view.frame_source.area)
        assert view.T_table_mesh is not None and view.T_table_mesh.shape == (4, 4)
    X, Y, w = paper_kb.training_arrays("piston")
    n = sum(v.caged for v in paper_kb.object("piston").views)
    assert X.shape == (n, m_x) and Y.shape == (n, 5 + m_y) and w.shape == (n,)


def test_warm_build_is_read_from_the_cache(
    paper_kb: KnowledgeBase, kb_cache: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def refuse(*args: object) -> Label:
        raise AssertionError("recomputed")

    monkeypatch.setattr(labels_module, "compute_label", refuse)
    again = build_knowledge_base(
        "paper", cache_dir=kb_cache, workers=1, grid_shape=COARSE_GRID, progress=False
    )
    assert [v.content_hash for v in again.views] == [v.content_hash for v in paper_kb.views]
    assert all(np.array_equal(a.x, b.x) for a, b in zip(again.views, paper_kb.views, strict=True))
    assert [v.probability for v in again.views] == [v.probability for v in paper_kb.views]


def test_subset_and_unknown_names(kb_cache: Path) -> None:
    kb = build_knowledge_base(
        "novel", cache_dir=kb_cache, workers=1, grid_shape=COARSE_GRID, objects=["knife"], progress=False
    )
    assert kb.names() == ["knife"]
    with pytest.raises(ValueError, match="no objects"):
        build_knowledge_base("novel", cache_dir=kb_cache, objects=["spoon"], progress=False)
    with pytest.raises(ValueError, match="paper, extended, novel or a folder"):
        build_knowledge_base("kitchen", cache_dir=kb_cache, progress=False)


def test_folder_of_meshes_and_polygons(tmp_path: Path, kb_cache: Path) -> None:
    folder = tmp_path / "objects"
    folder.mkdir()
    carton().export(folder / "carton.stl")
    views = {
        "name": "plates",
        "views": [
            {"polygon_mm": shapes.square(40.0).tolist(), "probability": 3.0},
            {"polygon_mm": shapes.rectangle(60.0, 30.0).tolist(), "probability": 1.0},
        ],
    }
    (folder / "plates.json").write_text(json.dumps(views))
    (folder / "star5.json").write_text((REFERENCE_DIR / "shapes" / "star5.json").read_text())
    (folder / "notes.txt").write_text("ignored")
    kb = build_knowledge_base(folder, cache_dir=kb_cache, workers=1, grid_shape=COARSE_GRID, progress=False)
    assert kb.name == "objects" and kb.names() == ["carton", "plates", "star5"]
    box = kb.object("carton")
    assert len(box.views) == 3 and sum(v.probability for v in box.views) == pytest.approx(1.0)
    assert box.dimensions_mm == ((120.0, 80.0, 50.0),)
    assert [v.probability for v in kb.object("plates").views] == [0.75, 0.25]
    assert len(kb.object("star5").views) == 1


def test_object_from_polygons_checks_probabilities() -> None:
    obj = object_from_polygons("sq", [shapes.square()], settings=COARSE)
    assert obj.views[0].probability == 1.0 and obj.views[0].caged
    with pytest.raises(ValueError, match="probabilities"):
        object_from_polygons("sq", [shapes.square()], [0.0], settings=COARSE)


def test_a_malformed_polygons_file_is_a_clear_error(tmp_path: Path, kb_cache: Path) -> None:
    (tmp_path / "broken.json").write_text("{nope")
    with pytest.raises(InvalidInputError, match=r"broken\.json: not a JSON object file"):
        knowledge_base_from_folder(tmp_path, cache_dir=kb_cache, progress=False)
