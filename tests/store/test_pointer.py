"""The layout, the default pointer, deletion, numbering, leftovers of killed writes, the lock."""

from __future__ import annotations

from pathlib import Path

import filelock
import numpy as np
import pytest

from app.errors import (
    CorruptVersionError,
    NoDefaultModelError,
    StoreBusyError,
    StoreConflictError,
    VersionNotFoundError,
)
from app.store import ModelStore
from tests.store.conftest import fixed_clock, flip_byte, sample_arrays, sample_metadata, version_dir


def save(store: ModelStore, tag: int, *, make_default: bool = False) -> str:
    return store.save({"x": np.full(3, tag)}, {"tag": tag}, make_default=make_default)


def test_layout_is_created(tmp_path: Path) -> None:
    store = ModelStore(tmp_path / "new" / "store")
    assert store.versions_dir == tmp_path / "new" / "store" / "versions" and store.versions_dir.is_dir()
    assert store.kb_dir == tmp_path / "new" / "store" / "kb" and store.kb_dir.is_dir()
    assert store.versions() == [] and store.default_version() is None
    ModelStore(store.root)  # opening an existing store changes nothing
    assert sorted(p.name for p in store.root.iterdir()) == ["kb", "versions"]


def test_empty_store_has_no_default(store: ModelStore) -> None:
    with pytest.raises(NoDefaultModelError, match="has no default version"):
        store.load()
    save(store, 1)
    with pytest.raises(NoDefaultModelError):
        store.load(None)


def test_make_default_and_set_default(store: ModelStore) -> None:
    v1 = save(store, 1, make_default=True)
    v2 = save(store, 2)
    assert (v1, v2, store.default_version()) == ("v0001", "v0002", "v0001")
    assert (store.root / "default").read_bytes() == b"v0001\n"
    store.set_default(v2)
    assert store.default_version() == v2 and store.load().metadata == {"tag": 2}
    assert [(i.version, i.is_default, i.valid) for i in store.versions()] == [
        ("v0001", False, True),
        ("v0002", True, True),
    ]
    v3 = save(store, 3, make_default=True)
    assert store.default_version() == v3


def test_set_default_refuses_missing_and_corrupt_versions(store: ModelStore) -> None:
    save(store, 1, make_default=True)
    save(store, 2)
    with pytest.raises(VersionNotFoundError, match="'v0005' does not exist"):
        store.set_default("v0005")
    flip_byte(version_dir(store, "v0002") / "arrays.npz", 5)
    with pytest.raises(CorruptVersionError, match=r"v0002 is refused: .*arrays.npz: sha256"):
        store.set_default("v0002")
    assert store.default_version() == "v0001"
    assert store.load().version == "v0001"


def test_delete_refuses_the_default(store: ModelStore) -> None:
    save(store, 1, make_default=True)
    with pytest.raises(StoreConflictError, match="v0001 is the default: promote another version"):
        store.delete("v0001")
    assert store.load().version == "v0001"


def test_delete_removes_a_version_and_never_reuses_its_number(store: ModelStore) -> None:
    save(store, 1, make_default=True)
    save(store, 2)
    save(store, 3)
    store.delete("v0003")
    store.delete("v0002")
    assert [i.version for i in store.versions()] == ["v0001"]
    with pytest.raises(VersionNotFoundError):
        store.load("v0003")
    with pytest.raises(VersionNotFoundError):
        store.delete("v0003")
    assert save(store, 4) == "v0004"
    assert sorted(p.name for p in store.versions_dir.iterdir()) == [".high-water", "v0001", "v0004"]


def test_delete_removes_a_corrupt_version(store: ModelStore) -> None:
    save(store, 1, make_default=True)
    save(store, 2)
    (version_dir(store, "v0002") / "manifest.json").write_text("{")
    store.delete("v0002")
    assert [i.version for i in store.versions()] == ["v0001"]


def test_leftovers_of_killed_writes_are_ignored_then_cleaned(store: ModelStore) -> None:
    save(store, 1, make_default=True)
    tmp = store.versions_dir / ".tmp-0123456789abcdef"
    tmp.mkdir()
    (tmp / "arrays.npz").write_bytes(b"PK half written")
    trash = store.versions_dir / ".trash-v0001-0123456789abcdef"
    trash.mkdir()
    (trash / "manifest.json").write_text("{")
    (store.root / ".default.tmp-0123456789abcdef").write_text("v00")
    (store.versions_dir / ".high-water.tmp-0123456789abcdef").write_text("v9")
    (store.root / "kb" / ".tmp-not-ours").write_text("kb's own")

    assert [i.version for i in store.versions()] == ["v0001"]
    assert store.load().version == "v0001"
    assert save(store, 2) == "v0002"
    assert sorted(p.name for p in store.versions_dir.iterdir()) == ["v0001", "v0002"]
    assert sorted(p.name for p in store.root.iterdir()) == ["default", "kb", "store.lock", "versions"]
    assert (store.root / "kb" / ".tmp-not-ours").exists()


def test_unrelated_entries_in_versions_are_not_versions(store: ModelStore) -> None:
    save(store, 1)
    (store.versions_dir / "notes.txt").write_text("hello")
    (store.versions_dir / "v1").mkdir()
    assert [i.version for i in store.versions()] == ["v0001"]


def test_versions_are_listed_in_numeric_order(store: ModelStore) -> None:
    (store.versions_dir / ".high-water").write_text("v9998\n")
    names = [save(store, i) for i in range(3)]
    assert names == ["v9999", "v10000", "v10001"]
    assert [i.version for i in store.versions()] == names


def test_versions_lists_metadata_and_created_at(store: ModelStore) -> None:
    store.save(sample_arrays(), sample_metadata(), make_default=True)
    (info,) = store.versions()
    assert info.valid and info.reason is None and info.is_default
    assert info.created_at == "2025-01-02T03:04:05.678Z" and info.metadata == sample_metadata()


def test_a_held_lock_makes_writers_wait_then_give_up(tmp_path: Path) -> None:
    store = ModelStore(tmp_path, clock=fixed_clock, lock_timeout_s=0.05)
    save(store, 1, make_default=True)
    other = filelock.FileLock(tmp_path / "store.lock")
    with other:
        with pytest.raises(StoreBusyError, match="locked by another writer"):
            save(store, 2)
        with pytest.raises(StoreBusyError):
            store.set_default("v0001")
        assert store.load().version == "v0001"  # readers take no lock
    assert save(store, 2) == "v0002"
