"""train_model / load_predictor: a knowledge base in, a stored version out, the same predictions back."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from app.core.learning import MTKRHyperparameters
from app.errors import CorruptVersionError, InvalidInputError
from app.knowledge import KnowledgeBase, build_knowledge_base
from app.store import ModelStore
from app.training import load_predictor, train_model
from tests.knowledge.conftest import COARSE_GRID

FIXED_DATE = "2026-01-01T00:00:00.000Z"
HP = MTKRHyperparameters(latent_k=3, design="linear")


@pytest.fixture(scope="module")
def kb(tmp_path_factory: pytest.TempPathFactory) -> KnowledgeBase:
    cache = tmp_path_factory.mktemp("labels")
    return build_knowledge_base("paper", cache_dir=cache, workers=1, grid_shape=COARSE_GRID, progress=False)


def test_trained_version_loads_and_predicts_like_the_fitted_model(kb: KnowledgeBase, tmp_path: Path) -> None:
    store = ModelStore(tmp_path / "store")
    version = train_model(kb, store, HP, make_default=True, created_at=FIXED_DATE)
    assert store.default_version() == version
    loaded = load_predictor(store)
    assert loaded.version == version
    assert loaded.predictor.n_views == len(kb.views)
    meta = loaded.metadata
    assert [o["name"] for o in meta["knowledge_base"]["objects"]] == kb.names()
    assert meta["model"]["hyperparameters"]["latent_k"] == 3
    # a training view is its own best match, and the prediction is a finite polygon
    view = kb.object("cup").views[0]
    result = loaded.predictor.predict(view.polygon_mm)
    assert result.similarities[0].task == "cup"
    assert result.similarities[0].score == pytest.approx(1.0, abs=1e-6)
    assert np.isfinite(result.polygon).all() and result.area > 0


def test_training_twice_gives_identical_arrays(kb: KnowledgeBase, tmp_path: Path) -> None:
    digests = []
    for k in range(2):
        store = ModelStore(tmp_path / f"store{k}")
        version = train_model(kb, store, HP, created_at=FIXED_DATE)
        files = store.versions_dir / version
        digests.append(
            tuple(
                hashlib.sha256((files / name).read_bytes()).hexdigest()
                for name in ("arrays.npz", "manifest.json")
            )
        )
    assert digests[0] == digests[1]


def test_a_tampered_version_is_refused_and_the_default_still_serves(
    kb: KnowledgeBase, tmp_path: Path
) -> None:
    store = ModelStore(tmp_path / "store")
    good = train_model(kb, store, HP, make_default=True, created_at=FIXED_DATE)
    bad = train_model(kb, store, HP, created_at=FIXED_DATE)
    arrays = store.versions_dir / bad / "arrays.npz"
    data = bytearray(arrays.read_bytes())
    data[len(data) // 2] ^= 0xFF
    arrays.write_bytes(bytes(data))
    with pytest.raises(CorruptVersionError, match=bad):
        load_predictor(store, bad)
    assert load_predictor(store).version == good


def test_a_knowledge_base_with_one_caged_object_cannot_train(kb: KnowledgeBase, tmp_path: Path) -> None:
    one = KnowledgeBase("one", kb.objects[:1], kb.settings)
    with pytest.raises(InvalidInputError, match="2 or more"):
        train_model(one, ModelStore(tmp_path / "store"), HP)
