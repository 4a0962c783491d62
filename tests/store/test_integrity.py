"""A damaged or edited version is refused with the file and what failed, and never served."""

from __future__ import annotations

import io
import shutil
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.errors import CorruptStoreError, CorruptVersionError, UnsupportedSchemaError
from app.store import ModelStore
from app.store.files import npz_bytes, sha256_hex
from tests.store.conftest import (
    flip_byte,
    read_manifest,
    sample_arrays,
    sample_metadata,
    version_dir,
    write_manifest,
)


@pytest.fixture
def two(store: ModelStore) -> ModelStore:
    """v0001 the default, v0002 the one the tests damage."""
    store.save(sample_arrays(), sample_metadata(), make_default=True)
    store.save(sample_arrays(), sample_metadata())
    return store


def refused(store: ModelStore, version: str) -> CorruptVersionError:
    with pytest.raises(CorruptVersionError) as info:
        store.load(version)
    return info.value


def assert_still_serving(store: ModelStore) -> None:
    """The default keeps loading and the damaged version is listed as invalid."""
    loaded = store.load(None)
    assert loaded.version == "v0001"
    np.testing.assert_array_equal(loaded.arrays["L"], sample_arrays()["L"])
    rows = {info.version: info for info in store.versions(deep=True)}
    assert rows["v0001"].valid and rows["v0001"].is_default
    assert not rows["v0002"].valid and rows["v0002"].reason


# --------------------------------------------------------------------------------------------------
# arrays.npz


@pytest.mark.parametrize("where", ["first", "npy header", "data", "last"])
def test_flipped_byte_in_arrays_is_refused(where: str, two: ModelStore) -> None:
    path = version_dir(two, "v0002") / "arrays.npz"
    size = path.stat().st_size
    offset = {"first": 0, "npy header": 40, "data": size // 2, "last": size - 1}[where]
    flip_byte(path, offset, 0x01)
    error = refused(two, "v0002")
    assert error.version == "v0002" and error.path == str(path)
    assert "arrays.npz: sha256 is" in str(error) and "changed or damaged" in str(error)
    assert_still_serving(two)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_any_changed_byte_in_arrays_is_refused(data: st.DataObject, two: ModelStore) -> None:
    path = version_dir(two, "v0002") / "arrays.npz"
    original = path.read_bytes()
    offset = data.draw(st.integers(0, len(original) - 1))
    mask = data.draw(st.integers(1, 255))
    try:
        flip_byte(path, offset, mask)
        assert "sha256" in refused(two, "v0002").reason
        assert two.load(None).version == "v0001"
    finally:
        path.write_bytes(original)


def test_truncated_arrays_are_refused(two: ModelStore) -> None:
    path = version_dir(two, "v0002") / "arrays.npz"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    error = refused(two, "v0002")
    assert f"{len(data) // 2} bytes but the manifest records {len(data)} (truncated?)" in str(error)
    rows = {info.version: info for info in two.versions()}  # the cheap listing sees a wrong size too
    assert not rows["v0002"].valid and "arrays.npz" in (rows["v0002"].reason or "")
    assert_still_serving(two)


@pytest.mark.parametrize("name", ["arrays.npz", "manifest.json"])
def test_missing_file_is_refused(name: str, two: ModelStore) -> None:
    (version_dir(two, "v0002") / name).unlink()
    error = refused(two, "v0002")
    assert error.reason == "missing" and error.path.endswith(f"v0002/{name}")
    assert f"model version v0002 is refused: {version_dir(two, 'v0002') / name}: missing" == str(error)
    assert_still_serving(two)


def test_cheap_listing_reads_manifests_only(two: ModelStore) -> None:
    """versions() does not hash arrays.npz (a same-size flip shows only with deep=True or on load)."""
    flip_byte(version_dir(two, "v0002") / "arrays.npz", 100)
    assert all(info.valid for info in two.versions())
    assert [info.valid for info in two.versions(deep=True)] == [True, False]


def test_npz_with_extra_member_is_refused_even_with_consistent_hashes(two: ModelStore) -> None:
    folder = version_dir(two, "v0002")
    with zipfile.ZipFile(folder / "arrays.npz") as zf:
        members = {n.removesuffix(".npy"): zf.read(n) for n in zf.namelist()}
    members["extra"] = members["L"]
    data = npz_bytes(members)
    (folder / "arrays.npz").write_bytes(data)
    manifest = read_manifest(two, "v0002")
    manifest["arrays_file"] = {"name": "arrays.npz", "size": len(data), "sha256": sha256_hex(data)}
    write_manifest(two, "v0002", manifest, reseal=True)
    assert "holds arrays ['L', 'S', 'bandwidth', 'extra', 'mask', 'views_per_task']" in str(
        refused(two, "v0002")
    )


def test_member_of_wrong_dtype_is_refused_even_with_consistent_hashes(two: ModelStore) -> None:
    folder = version_dir(two, "v0002")
    manifest = read_manifest(two, "v0002")
    manifest["arrays"]["S"]["dtype"] = "<f8"
    write_manifest(two, "v0002", manifest, reseal=True)
    assert "member S.npy is float32 (3, 4) but the manifest records <f8 (3, 4)" in str(refused(two, "v0002"))
    assert folder.exists()


# --------------------------------------------------------------------------------------------------
# manifest.json


def test_edited_manifest_value_is_refused(two: ModelStore) -> None:
    manifest = read_manifest(two, "v0002")
    manifest["metadata"]["metrics"]["objective"] = 0.5  # a better-looking number
    write_manifest(two, "v0002", manifest, reseal=False)
    error = refused(two, "v0002")
    assert "manifest.json: manifest_sha256 is" in str(error) and "edited or damaged" in str(error)
    assert_still_serving(two)


def test_resealed_manifest_with_a_swapped_array_hash_is_refused(two: ModelStore) -> None:
    manifest = read_manifest(two, "v0002")
    manifest["arrays_file"]["sha256"] = "ab" * 32
    write_manifest(two, "v0002", manifest, reseal=True)
    assert "arrays.npz: sha256 is" in str(refused(two, "v0002"))
    assert_still_serving(two)


def test_copied_or_renamed_folder_is_refused(two: ModelStore) -> None:
    shutil.copytree(version_dir(two, "v0002"), version_dir(two, "v0007"))
    assert "version is 'v0002' but the folder is 'v0007'" in str(refused(two, "v0007"))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_any_changed_byte_in_manifest_is_refused_or_harmless(data: st.DataObject, two: ModelStore) -> None:
    """Either refused, or the change was JSON whitespace and the document read is the same."""
    path = version_dir(two, "v0002") / "manifest.json"
    original = path.read_bytes()
    before = two.load("v0002").manifest
    offset = data.draw(st.integers(0, len(original) - 1))
    value = data.draw(st.integers(0, 255).filter(lambda b: b != original[offset]))
    try:
        path.write_bytes(original[:offset] + bytes([value]) + original[offset + 1 :])
        outcome: CorruptVersionError | dict[str, Any]
        try:
            outcome = two.load("v0002").manifest
        except CorruptVersionError as error:
            outcome = error
        if isinstance(outcome, CorruptVersionError):
            assert outcome.path == str(path) and outcome.reason
        else:
            assert outcome == before  # e.g. one JSON whitespace character for another
    finally:
        path.write_bytes(original)


@pytest.mark.parametrize(
    ("raw", "match"),
    [
        (b"", "not valid JSON"),
        (b"\xff\xfe{}", "not UTF-8"),
        (b"[1, 2]", "must be a JSON object, got list"),
        (b'{"schema_version": 1, "schema_version": 1}', r"duplicate keys \['schema_version'\]"),
        (b'{"schema_version": NaN}', "non-standard JSON constant NaN"),
        (b'{"schema_version": "1"}', "schema_version must be an integer, got '1'"),
        (b'{"schema_version": true}', "schema_version must be an integer, got True"),
        (b'{"schema_version": 0}', "schema_version must be >= 1, got 0"),
        (b'{"schema_version": 1, "x": 1e400}', "not canonical JSON"),
        (b'{"schema_version": 1}', "manifest_sha256 is None"),
        (b"[" * 100_000, "nested too deeply|not valid JSON"),
    ],
)
def test_malformed_manifest_is_refused(raw: bytes, match: str, two: ModelStore) -> None:
    (version_dir(two, "v0002") / "manifest.json").write_bytes(raw)
    with pytest.raises(CorruptVersionError, match=match) as info:
        two.load("v0002")
    assert info.value.path.endswith("manifest.json")
    assert_still_serving(two)


def test_resealed_manifest_missing_keys_is_refused(two: ModelStore) -> None:
    manifest = read_manifest(two, "v0002")
    del manifest["arrays"], manifest["created_at"]
    write_manifest(two, "v0002", manifest, reseal=True)
    assert "missing keys ['arrays', 'created_at']" in str(refused(two, "v0002"))


def test_newer_schema_is_refused_with_upgrade_hint(two: ModelStore) -> None:
    manifest = read_manifest(two, "v0002")
    manifest["schema_version"] = 7
    write_manifest(two, "v0002", manifest, reseal=True)
    with pytest.raises(UnsupportedSchemaError, match="schema_version 7 is newer than this cagenet reads"):
        two.load("v0002")
    row = two.versions()[1]
    assert not row.valid and row.reason is not None and "upgrade cagenet" in row.reason
    assert_still_serving(two)


def test_version_that_is_not_a_folder_is_refused(two: ModelStore, tmp_path: Path) -> None:
    elsewhere = tmp_path / "elsewhere"
    shutil.move(version_dir(two, "v0002"), elsewhere)
    version_dir(two, "v0002").symlink_to(elsewhere, target_is_directory=True)
    assert "not a directory" in str(refused(two, "v0002"))
    version_dir(two, "v0002").unlink()
    version_dir(two, "v0002").write_bytes(b"")
    assert "not a directory" in str(refused(two, "v0002"))


# --------------------------------------------------------------------------------------------------
# the default pointer and a damaged default


def test_damaged_default_is_refused_not_replaced(two: ModelStore) -> None:
    """No silent fall-back to another version: the caller (which may hold the model loaded) decides."""
    two.set_default("v0002")
    flip_byte(version_dir(two, "v0002") / "arrays.npz", 10)
    with pytest.raises(CorruptVersionError, match="v0002"):
        two.load(None)
    assert two.load("v0001").version == "v0001"


def test_default_naming_a_missing_version_is_refused(two: ModelStore) -> None:
    shutil.rmtree(version_dir(two, "v0001"))  # by hand: the store itself refuses to delete the default
    with pytest.raises(CorruptVersionError, match="missing, but the default pointer names it"):
        two.load(None)


@pytest.mark.parametrize("content", [b"", b"../v0001\n", b"v0001\n\n", b"\x00", b"v1\n"])
def test_damaged_default_pointer_is_refused(content: bytes, two: ModelStore) -> None:
    (two.root / "default").write_bytes(content)
    with pytest.raises(CorruptStoreError, match=r"the default pointer .* not a version name"):
        two.load(None)
    with pytest.raises(CorruptStoreError):
        two.default_version()
    assert [info.is_default for info in two.versions()] == [False, False]


def test_forged_pickle_member_is_refused(two: ModelStore) -> None:
    """A forged member that holds a pickle is refused by np.load(allow_pickle=False)."""
    folder = version_dir(two, "v0002")
    buffer = io.BytesIO()
    np.lib.format.write_array(buffer, np.array([1, None], dtype=object), allow_pickle=True)
    members = {"L": buffer.getvalue()}
    data = npz_bytes(members)
    (folder / "arrays.npz").write_bytes(data)
    manifest = read_manifest(two, "v0002")
    manifest["arrays_file"] = {"name": "arrays.npz", "size": len(data), "sha256": sha256_hex(data)}
    manifest["arrays"] = {"L": {"dtype": "|O", "shape": [2], "sha256": sha256_hex(members["L"])}}
    write_manifest(two, "v0002", manifest, reseal=True)
    assert "member L.npy: not a readable .npy array" in str(refused(two, "v0002"))
