"""Labels: content-keyed cache, identical round trips, parallel equals serial."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from app.core.learning.features import canonical_polygon
from app.knowledge import labels as labels_module
from app.knowledge.labels import Label, LabelSettings, compute_labels, label_key, read_cached
from tests import shapes
from tests.conftest import reference_points
from tests.knowledge.conftest import COARSE, COARSE_GRID


def _canonical(points: np.ndarray) -> np.ndarray:
    return canonical_polygon(points)[0]


POLYGONS = [
    _canonical(shapes.square(40.0)),
    _canonical(shapes.rectangle(60.0, 30.0)),
    _canonical(shapes.l_shape()),
    _canonical(shapes.star()),
    _canonical(reference_points("mug_top")),
    _canonical(reference_points("knife")),
]


def _same(a: Label, b: Label) -> bool:
    """Field by field, arrays bit for bit; the compute time is not part of the label."""
    for f in dataclasses.fields(Label):
        if f.name == "compute_ms":
            continue
        u, v = getattr(a, f.name), getattr(b, f.name)
        if f.name == "section":
            if len(u) != len(v) or any(
                len(p) != len(q) or not all(np.array_equal(r, s) for r, s in zip(p, q, strict=True))
                for p, q in zip(u, v, strict=True)
            ):
                return False
        elif isinstance(u, np.ndarray) or isinstance(v, np.ndarray):
            if u is None or v is None or not np.array_equal(u, v):
                return False
        elif u != v:
            return False
    return True


def test_cache_returns_identical_labels(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    first = compute_labels(POLYGONS, COARSE, cache_dir=tmp_path, workers=1, progress=False)
    assert len(list(tmp_path.rglob("*.json"))) == len(POLYGONS)
    assert not list(tmp_path.rglob("*.tmp"))  # written by rename, nothing half-written left behind

    def refuse(*args: object) -> Label:
        raise AssertionError("a cached label was recomputed")

    monkeypatch.setattr(labels_module, "compute_label", refuse)
    second = compute_labels(POLYGONS, COARSE, cache_dir=tmp_path, workers=1, progress=False)
    assert all(_same(a, b) for a, b in zip(first, second, strict=True))
    assert [a.compute_ms for a in first] == [b.compute_ms for b in second]


def test_labels_hold_feature_label_and_flag() -> None:
    square, *_, knife = compute_labels(
        [POLYGONS[0], POLYGONS[-1]], COARSE, cache_dir=None, workers=1, progress=False
    )
    assert square.caged and square.y is not None and square.y.shape == (5 + COARSE.m_y,)
    assert square.x.shape == (COARSE.m_x,) and square.grid_shape == COARSE_GRID
    assert square.encoding_iou is not None and 0.9 < square.encoding_iou <= 1.0
    assert square.depth is not None and square.depth > 0
    assert not knife.caged and knife.y is None and knife.section == () and knife.reason
    assert knife.x.shape == (COARSE.m_x,)  # a no-cage view still has its feature


def test_key_is_the_content(tmp_path: Path) -> None:
    poly = POLYGONS[2]
    key = label_key(poly, COARSE)
    assert label_key(poly.copy(), COARSE) == key  # the bytes, not the object
    nudged = poly.copy()
    nudged[0, 0] += 1e-9
    others = {
        label_key(nudged, COARSE),
        label_key(poly, dataclasses.replace(COARSE, pin_radius_mm=2.0)),
        label_key(poly, dataclasses.replace(COARSE, grid_shape=(33, 33, 60))),
        label_key(poly, LabelSettings()),  # the default grid
        label_key(poly, dataclasses.replace(COARSE, m_y=12)),
        label_key(poly, dataclasses.replace(COARSE, m_x=12)),
    }
    assert key not in others and len(others) == 6
    # the same polygon twice (two objects with one silhouette) is computed and stored once
    out = compute_labels([poly, poly.copy()], COARSE, cache_dir=tmp_path, workers=1, progress=False)
    assert out[0] is out[1]
    assert len(list(tmp_path.rglob("*.json"))) == 1


def test_code_version_is_part_of_the_key(monkeypatch: pytest.MonkeyPatch) -> None:
    key = label_key(POLYGONS[0], COARSE)
    monkeypatch.setattr(labels_module, "LABEL_VERSION", "next")
    assert label_key(POLYGONS[0], COARSE) != key


def test_damaged_or_foreign_cache_files_are_recomputed(tmp_path: Path) -> None:
    (label,) = compute_labels(POLYGONS[:1], COARSE, cache_dir=tmp_path, workers=1, progress=False)
    (path,) = tmp_path.rglob("*.json")
    path.write_text(path.read_text()[:100])
    assert read_cached(tmp_path, label.key) is None
    (again,) = compute_labels(POLYGONS[:1], COARSE, cache_dir=tmp_path, workers=1, progress=False)
    assert _same(again, label)
    doc = json.loads(path.read_text())
    doc["key"] = "0" * 64  # a file under the wrong name
    path.write_text(json.dumps(doc))
    assert read_cached(tmp_path, label.key) is None


def test_parallel_equals_serial() -> None:
    serial = compute_labels(POLYGONS, COARSE, cache_dir=None, workers=1, progress=False)
    parallel = compute_labels(POLYGONS, COARSE, cache_dir=None, workers=2, progress=False)
    assert all(_same(a, b) for a, b in zip(serial, parallel, strict=True))


def test_progress_bar_on_stderr(capsys: pytest.CaptureFixture[str]) -> None:
    compute_labels(POLYGONS[:3], COARSE, cache_dir=None, workers=1, progress=True)
    err = capsys.readouterr().err
    assert "labels: [" in err and "3/3" in err
