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
BUILD = ["train", "--kb", "paper", "--shortlist", "12", "--created-at", "2026-12-14T00:00:00.000Z"]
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
    assert _without_checksums(json.loads((theirs / "manifest.json").read_text())) == _without_checksums(
        json.loads((ours / "manifest.json").read_text())
    )


def _without_checksums(doc: object) -> object:
    if isinstance(doc, dict):
        return {k: _without_checksums(v) for k, v in doc.items() if "sha256" not in k}
    if isinstance(doc, list):
        return [_without_checksums(v) for v in doc]
    return doc
