"""Manifests of older schemas are migrated in order on load; newer ones are refused."""

from __future__ import annotations

from typing import Any

import pytest

from app.errors import UnsupportedSchemaError
from app.store import MIGRATIONS, SCHEMA_VERSION, ModelStore
from app.store import manifest as manifest_module
from tests.store.conftest import sample_arrays, sample_metadata, version_dir


def test_current_schema() -> None:
    """Schema 1 is the first ever written, so no real migration exists yet."""
    assert SCHEMA_VERSION == 1
    assert MIGRATIONS == {}


def test_registered_migrations_run_in_order_on_a_copy(
    store: ModelStore, monkeypatch: pytest.MonkeyPatch
) -> None:
    version = store.save(sample_arrays(), sample_metadata(), make_default=True)
    on_disk = (version_dir(store, version) / "manifest.json").read_bytes()
    calls: list[int] = []

    def one_to_two(document: dict[str, Any]) -> dict[str, Any]:
        calls.append(document["schema_version"])
        document["metadata"]["license"] = "MIT"
        return document

    def two_to_three(document: dict[str, Any]) -> dict[str, Any]:
        calls.append(document["schema_version"])
        assert document["metadata"]["license"] == "MIT"  # sees the previous step's result
        document["metrics_version"] = 2
        return document

    monkeypatch.setattr(manifest_module, "SCHEMA_VERSION", 3)
    monkeypatch.setitem(MIGRATIONS, 2, two_to_three)
    monkeypatch.setitem(MIGRATIONS, 1, one_to_two)

    loaded = store.load(None)
    assert calls == [1, 2]
    assert loaded.manifest["schema_version"] == 3
    assert loaded.metadata == {**sample_metadata(), "license": "MIT"}
    assert loaded.manifest["metrics_version"] == 2
    assert (version_dir(store, version) / "manifest.json").read_bytes() == on_disk  # files never rewritten
    assert store.versions()[0].valid


def test_missing_migration_is_refused(store: ModelStore, monkeypatch: pytest.MonkeyPatch) -> None:
    version = store.save(sample_arrays(), {})
    monkeypatch.setattr(manifest_module, "SCHEMA_VERSION", 2)
    with pytest.raises(UnsupportedSchemaError, match="no migration from schema 1 to 2 is registered"):
        store.load(version)


def test_files_written_by_a_newer_schema_are_refused_by_older_code(
    store: ModelStore, monkeypatch: pytest.MonkeyPatch
) -> None:
    with monkeypatch.context() as m:
        m.setattr(manifest_module, "SCHEMA_VERSION", 2)
        version = store.save(sample_arrays(), {})
        assert store.load(version).manifest["schema_version"] == 2
    with pytest.raises(
        UnsupportedSchemaError, match="schema_version 2 is newer than this cagenet reads \\(1\\)"
    ):
        store.load(version)
