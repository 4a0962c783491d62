"""Store fixtures: a store with a fixed clock, a sample payload, byte-level damage helpers."""

from __future__ import annotations

import json
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.store import ModelStore
from app.store.files import canonical_json
from app.store.manifest import seal

FIXED_TIME = datetime(2025, 1, 2, 3, 4, 5, 678_000, tzinfo=UTC)


def fixed_clock() -> datetime:
    return FIXED_TIME


def sample_arrays() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(7)
    return {
        "L": rng.standard_normal((5, 3)),
        "S": rng.standard_normal((3, 4)).astype(np.float32),
        "views_per_task": np.array([4, 4, 5, 6], dtype=np.int32),
        "mask": np.array([True, False, True]),
        "bandwidth": np.array(0.25),  # 0-d
    }


def sample_metadata() -> dict[str, Any]:
    return {
        "hyperparameters": {"K": 3, "mu": 0.1, "lambda": 1e-3, "H": 0.5, "similarity": "gaussian"},
        "training_objects": [
            {"name": "block", "sha256": "0" * 64},
            {"name": "cup", "sha256": "1" * 64},
        ],
        "metrics": {"objective": 12.5, "iterations": 17, "converged": True, "note": None},
    }


@pytest.fixture
def store(tmp_path: Path) -> ModelStore:
    return ModelStore(tmp_path / "store", clock=fixed_clock)


def version_dir(store: ModelStore, version: str) -> Path:
    return store.versions_dir / version


def flip_byte(path: Path, offset: int, mask: int = 0xFF) -> None:
    data = bytearray(path.read_bytes())
    data[offset] ^= mask
    path.write_bytes(bytes(data))


def read_manifest(store: ModelStore, version: str) -> dict[str, Any]:
    document: dict[str, Any] = json.loads((version_dir(store, version) / "manifest.json").read_bytes())
    return document


def write_manifest(store: ModelStore, version: str, document: dict[str, Any], *, reseal: bool) -> None:
    """Write an edited manifest back, with a recomputed seal (a careful forger) or without (an edit)."""
    if reseal:
        document = {**document, "manifest_sha256": seal(document)}
    (version_dir(store, version) / "manifest.json").write_bytes(canonical_json(document))
