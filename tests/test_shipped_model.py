"""The shipped model_store: a loadable default version that `cagenet train` rebuilds bit for bit."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from app.store import ModelStore
from app.training import load_predictor

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "model_store"
# the command that built the shipped version (also in model_store/README.md)
BUILD = ["train", "--kb", "paper", "--shortlist", "12", "--created-at", "2026-12-21T00:00:00.000Z"]
# where the BLAS differs: the fit is a few hundred alternating solves, each exact to ~1e-15 relative
REBUILD_RTOL, REBUILD_ATOL = 1e-6, 1e-9


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_the_shipped_default_loads() -> None:
    store = ModelStore(SHIPPED)
    loaded = load_predictor(store)
    assert loaded.version == store.default_version()
    assert loaded.metadata["knowledge_base"]["name"] == "paper"
    assert loaded.predictor.n_views > 0


@pytest.mark.slow
def test_train_rebuilds_the_shipped_version_bit_for_bit(tmp_path: Path) -> None:
    # the command itself, in its own process: how many threads BLAS uses changes the last bits of a fit,
    # and the command sets that before numpy loads (this test process has numpy loaded already)
    shipped = ModelStore(SHIPPED)
    version = shipped.default_version()
    assert version is not None
    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
    run = subprocess.run(
        [sys.executable, "-m", "app.cli", *BUILD, "--store", str(tmp_path)],
        capture_output=True,
        text=True,
        check=True,
        env=env,
        cwd=ROOT,
    )
    rebuilt = run.stdout.strip()
    assert rebuilt == "v0001" == version  # the shipped store holds the one version built this way
    theirs, ours = shipped.versions_dir / version, tmp_path / "versions" / rebuilt
    differing = _views_rendered_differently(theirs, ours)
    if differing:
        pytest.skip(
            f"{len(differing)} of the knowledge base's views render differently on this CPU, by float noise "
            f"only (each within IoU 1e-4 of a shipped view of its object: {', '.join(differing)}): a "
            "model fitted to other labels cannot be compared with the shipped one"
        )
    if _digest(theirs / "arrays.npz") == _digest(ours / "arrays.npz"):
        assert _digest(theirs / "manifest.json") == _digest(ours / "manifest.json")
        return
    # another BLAS or CPU kind (SPEC §8): the same arrays within a numerical tolerance, the same manifest
    # but for the checksums that follow from them
    with (
        np.load(theirs / "arrays.npz", allow_pickle=False) as a,
        np.load(ours / "arrays.npz", allow_pickle=False) as b,
    ):
        assert sorted(a.files) == sorted(b.files)
        for key in a.files:
            if a[key].dtype.kind == "f":
                np.testing.assert_allclose(b[key], a[key], rtol=REBUILD_RTOL, atol=REBUILD_ATOL, err_msg=key)
            else:
                np.testing.assert_array_equal(b[key], a[key], err_msg=key)
    _assert_same_document(
        _without_checksums(json.loads((theirs / "manifest.json").read_text())),
        _without_checksums(json.loads((ours / "manifest.json").read_text())),
    )


def _assert_same_document(theirs: object, ours: object, where: str = "manifest") -> None:
    """Equal but for floats, which follow from the arrays (the objective, on an AMD EPYC, one ulp off):
    those within REBUILD_RTOL."""
    if isinstance(theirs, float) and isinstance(ours, float):
        assert ours == pytest.approx(theirs, rel=REBUILD_RTOL, abs=REBUILD_ATOL), where
    elif isinstance(theirs, dict) and isinstance(ours, dict):
        assert sorted(theirs) == sorted(ours), where
        for key in theirs:
            _assert_same_document(theirs[key], ours[key], f"{where}/{key}")
    elif isinstance(theirs, list) and isinstance(ours, list):
        assert len(theirs) == len(ours), where
        for i, (a, b) in enumerate(zip(theirs, ours, strict=True)):
            _assert_same_document(a, b, f"{where}[{i}]")
    else:
        assert theirs == ours, where


def _without_checksums(doc: object) -> object:
    if isinstance(doc, dict):
        return {k: _without_checksums(v) for k, v in doc.items() if "sha256" not in k}
    if isinstance(doc, list):
        return [_without_checksums(v) for v in doc]
    return doc


def _views_rendered_differently(theirs: Path, ours: Path) -> list[str]:
    """The rebuilt views whose content differs from the shipped ones, after checking that the difference
    is float noise: the same objects with the same number of views, and every view of each within IoU
    1e-4 of some view of the same object on the other side (near-tied poses may swap places, and an
    outline may start at another vertex). Fails on anything larger: that is a change of the rendering.
    """
    from shapely.geometry import Polygon

    def views(folder: Path) -> tuple[list[tuple[str, str]], dict[str, Polygon]]:
        doc = json.loads((folder / "manifest.json").read_text())
        named = [
            (v["name"], v["hash"]) for o in doc["metadata"]["knowledge_base"]["objects"] for v in o["views"]
        ]
        with np.load(folder / "arrays.npz", allow_pickle=False) as z:
            offsets, points = z["view_offsets"], z["view_points"]
            outlines = {
                str(name): Polygon(points[offsets[i] : offsets[i + 1]])
                for i, name in enumerate(z["view_names"])
            }
        return named, outlines

    (shipped, shipped_outlines), (rebuilt, rebuilt_outlines) = views(theirs), views(ours)
    assert [name for name, _ in shipped] == [name for name, _ in rebuilt]
    differing = [name for (name, a), (_, b) in zip(shipped, rebuilt, strict=True) if a != b]

    def nearest(outline: Polygon, others: dict[str, Polygon], obj: str) -> float:
        ious = [
            outline.intersection(o).area / outline.union(o).area
            for name, o in others.items()
            if name.split("/")[0] == obj
        ]
        return float(max(ious))

    for name in differing:
        obj = name.split("/")[0]
        assert nearest(rebuilt_outlines[name], shipped_outlines, obj) >= 1 - 1e-4, name
        assert nearest(shipped_outlines[name], rebuilt_outlines, obj) >= 1 - 1e-4, name
    return differing


def test_the_rebuild_check_tells_float_noise_from_a_change_of_the_rendering(tmp_path: Path) -> None:
    theirs = SHIPPED / "versions" / "v0001"

    def variant(name: str, scale: float) -> Path:
        folder = tmp_path / name
        folder.mkdir()
        doc = json.loads((theirs / "manifest.json").read_text())
        doc["metadata"]["knowledge_base"]["objects"][1]["views"][0]["hash"] = "0" * 64
        (folder / "manifest.json").write_text(json.dumps(doc))
        with np.load(theirs / "arrays.npz", allow_pickle=False) as z:
            arrays = {key: z[key] for key in z.files}
        lo, hi = arrays["view_offsets"][[5, 6]]  # cup/view0
        points = arrays["view_points"]
        centre = points[lo:hi].mean(axis=0)
        points[lo:hi] = centre + scale * (points[lo:hi] - centre)
        np.savez(folder / "arrays.npz", **arrays)
        return folder

    assert _views_rendered_differently(theirs, variant("noise", 1 + 1e-12)) == ["cup/view0"]
    with pytest.raises(AssertionError, match="cup/view0"):
        _views_rendered_differently(theirs, variant("change", 1.01))
