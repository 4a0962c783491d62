"""Save -> load gives the same arrays bit for bit, and identical saves give identical files."""

from __future__ import annotations

import hashlib
import tempfile
import zipfile
from datetime import UTC, datetime, timedelta, timezone
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from app.errors import InvalidInputError, InvalidNameError
from app.store import ModelStore, format_created_at
from app.store.files import ZIP_DATE_TIME
from tests.store.conftest import FIXED_TIME, fixed_clock, read_manifest, sample_arrays, sample_metadata


def sha256_file(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def assert_bit_identical(loaded: np.ndarray, original: np.ndarray) -> None:
    assert loaded.dtype == original.dtype
    assert loaded.shape == original.shape
    assert loaded.tobytes() == original.tobytes()  # NaN payloads and -0.0 included


def test_round_trip_keeps_arrays_dtypes_and_metadata(store: ModelStore) -> None:
    arrays, metadata = sample_arrays(), sample_metadata()
    version = store.save(arrays, metadata)
    loaded = store.load(version)
    assert version == "v0001" and loaded.version == version
    assert loaded.arrays.keys() == arrays.keys()
    for name, array in arrays.items():
        assert_bit_identical(loaded.arrays[name], array)
    assert loaded.metadata == metadata
    assert loaded.created_at == "2025-01-02T03:04:05.678Z"
    assert loaded.manifest["schema_version"] == 1


def test_loaded_arrays_are_read_only(store: ModelStore) -> None:
    loaded = store.load(store.save(sample_arrays(), {}))
    with pytest.raises(ValueError, match="read-only"):
        loaded.arrays["L"][0, 0] = 1.0


array_dtypes = st.one_of(
    hnp.scalar_dtypes(),
    hnp.integer_dtypes(endianness="?"),
    hnp.floating_dtypes(endianness="?"),
    hnp.complex_number_dtypes(endianness="?"),
    hnp.byte_string_dtypes(),
    hnp.unicode_string_dtypes(),
)


@settings(max_examples=60, deadline=None)
@given(
    arrays=st.dictionaries(
        st.from_regex(r"[A-Za-z][A-Za-z0-9_]{0,10}", fullmatch=True),
        hnp.arrays(array_dtypes, hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=5)),
        max_size=4,
    ),
    fortran=st.booleans(),
)
def test_round_trip_is_bit_identical_for_any_dtype_and_shape(
    arrays: dict[str, np.ndarray], fortran: bool
) -> None:
    if fortran:
        arrays = {k: np.array(v, order="F") for k, v in arrays.items()}
    with tempfile.TemporaryDirectory() as root:
        store = ModelStore(root, clock=fixed_clock)
        loaded = store.load(store.save(arrays, {"n": len(arrays)}))
    assert loaded.arrays.keys() == arrays.keys()
    for name, array in arrays.items():
        assert_bit_identical(loaded.arrays[name], array)


json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(min_value=-(2**80), max_value=2**80)
    | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
    max_leaves=20,
)


@settings(max_examples=60, deadline=None)
@given(metadata=st.dictionaries(st.text(max_size=6), json_values, max_size=5))
def test_metadata_round_trips_exactly(metadata: dict[str, Any]) -> None:
    with tempfile.TemporaryDirectory() as root:
        store = ModelStore(root, clock=fixed_clock)
        loaded = store.load(store.save({}, metadata))
    assert_same_json(loaded.metadata, metadata)


def assert_same_json(actual: Any, expected: Any) -> None:
    """Equal with the same types all the way down; floats equal to the bit (-0.0 is not 0.0)."""
    assert type(actual) is type(expected)
    if isinstance(expected, dict):
        assert actual.keys() == expected.keys()
        for key in expected:
            assert_same_json(actual[key], expected[key])
    elif isinstance(expected, list):
        assert len(actual) == len(expected)
        for a, e in zip(actual, expected, strict=True):
            assert_same_json(a, e)
    elif isinstance(expected, float):
        assert np.float64(actual).tobytes() == np.float64(expected).tobytes()
    else:
        assert actual == expected


def test_numpy_scalars_in_metadata_become_python_numbers(store: ModelStore) -> None:
    version = store.save({}, {"iou": np.float32(0.8), "k": np.int64(3), "ok": np.bool_(True), "t": (1, 2)})
    metadata = store.load(version).metadata
    assert metadata == {"iou": float(np.float32(0.8)), "k": 3, "ok": True, "t": [1, 2]}
    assert type(metadata["k"]) is int and type(metadata["ok"]) is bool


# --------------------------------------------------------------------------------------------------
# reproducibility


def test_identical_saves_give_byte_identical_files(tmp_path: Path) -> None:
    a = ModelStore(tmp_path / "a", clock=fixed_clock)
    b = ModelStore(tmp_path / "b", clock=lambda: FIXED_TIME + timedelta(days=1))
    va = a.save(sample_arrays(), sample_metadata())
    vb = b.save(sample_arrays(), sample_metadata(), created_at=FIXED_TIME)
    assert va == vb == "v0001"
    for name in ("manifest.json", "arrays.npz"):
        assert sha256_file(a.versions_dir / va / name) == sha256_file(b.versions_dir / vb / name)


def test_same_arrays_in_one_store_give_the_same_npz(store: ModelStore) -> None:
    first = store.save(sample_arrays(), sample_metadata())
    arrays = {k: np.array(v, order="F") for k, v in reversed(sample_arrays().items())}  # other order, layout
    second = store.save(arrays, dict(reversed(sample_metadata().items())))
    assert sha256_file(store.versions_dir / first / "arrays.npz") == sha256_file(
        store.versions_dir / second / "arrays.npz"
    )
    m1, m2 = read_manifest(store, first), read_manifest(store, second)
    differing = {k for k in m1 if m1[k] != m2[k]}
    assert differing == {"version", "manifest_sha256"}


def test_npz_has_fixed_zip_times_and_reads_with_plain_np_load(store: ModelStore) -> None:
    version = store.save(sample_arrays(), {})
    path = store.versions_dir / version / "arrays.npz"
    with zipfile.ZipFile(path) as zf:
        infos = zf.infolist()
    assert [i.filename for i in infos] == sorted(f"{k}.npy" for k in sample_arrays())
    assert {i.date_time for i in infos} == {ZIP_DATE_TIME}
    assert {i.compress_type for i in infos} == {zipfile.ZIP_STORED}
    with np.load(path, allow_pickle=False) as npz:
        for name, array in sample_arrays().items():
            assert_bit_identical(npz[name], array)


def test_npz_bytes_are_pinned() -> None:
    """The exact bytes of a tiny version: a numpy or Python upgrade that changes the .npy header or the
    zip layout breaks bit-for-bit rebuilds of the shipped model, and shows here first."""
    with tempfile.TemporaryDirectory() as root:
        store = ModelStore(root, clock=fixed_clock)
        version = store.save({"a": np.arange(3, dtype="<f8"), "b": np.array([[1, 2]], dtype="<i4")}, {"k": 1})
        npz = sha256_file(store.versions_dir / version / "arrays.npz")
        manifest = sha256_file(store.versions_dir / version / "manifest.json")
    assert npz == PINNED_NPZ_SHA256
    assert manifest == PINNED_MANIFEST_SHA256


PINNED_NPZ_SHA256 = "0b345e4e3502afe5915ebf403c1503c55c26bb64cef41a1a83fe285f7054eda8"
PINNED_MANIFEST_SHA256 = "3b88259cffb2b1f6cd41eb6cb8decd1d4d91508767cb8d4193a39269091a452d"


# --------------------------------------------------------------------------------------------------
# created_at


def test_created_at_is_utc_with_milliseconds() -> None:
    plus2 = timezone(timedelta(hours=2))
    assert (
        format_created_at(datetime(2025, 6, 1, 14, 0, 0, 123_456, tzinfo=plus2)) == "2025-06-01T12:00:00.123Z"
    )
    assert format_created_at("2025-06-01T12:00:00Z") == "2025-06-01T12:00:00.000Z"
    assert format_created_at(datetime(2025, 6, 1, tzinfo=UTC)) == "2025-06-01T00:00:00.000Z"


@pytest.mark.parametrize("moment", [datetime(2025, 1, 1), "2025-01-01T00:00:00", "yesterday"])
def test_created_at_must_be_aware(moment: datetime | str, store: ModelStore) -> None:
    with pytest.raises(InvalidInputError, match="created_at"):
        store.save({}, {}, created_at=moment)
    assert store.versions() == []


def test_the_clock_is_used_when_no_created_at(tmp_path: Path) -> None:
    store = ModelStore(tmp_path, clock=lambda: datetime(2030, 5, 6, 7, 8, 9, tzinfo=UTC))
    assert store.load(store.save({}, {})).created_at == "2030-05-06T07:08:09.000Z"


def test_default_clock_is_now(tmp_path: Path) -> None:
    before = datetime.now(UTC)
    store = ModelStore(tmp_path)
    created = datetime.fromisoformat(store.load(store.save({}, {})).created_at)
    assert before - timedelta(milliseconds=1) <= created <= datetime.now(UTC)


# --------------------------------------------------------------------------------------------------
# refused on save, before anything is written


@pytest.mark.parametrize(
    ("arrays", "error", "match"),
    [
        ({"objs": np.array([1, "a", None], dtype=object)}, InvalidInputError, "pickle"),
        ({"rec": np.zeros(2, dtype=[("a", "<i4"), ("b", object)])}, InvalidInputError, "pickle"),
        ({"lst": [1.0, 2.0]}, InvalidInputError, "numpy ndarray, got list"),
        ({"m": np.ma.masked_array([1.0, 2.0], mask=[False, True])}, InvalidInputError, "numpy ndarray"),
        ({"../x": np.zeros(1)}, InvalidNameError, "array name"),
        ({"a/b": np.zeros(1)}, InvalidNameError, "array name"),
        ({"": np.zeros(1)}, InvalidNameError, "array name"),
    ],
)
def test_save_refuses_bad_arrays(arrays: Any, error: type[Exception], match: str, store: ModelStore) -> None:
    with pytest.raises(error, match=match):
        store.save(arrays, {})
    assert store.versions() == []
    assert list(store.versions_dir.iterdir()) == []


@pytest.mark.parametrize(
    ("metadata", "match"),
    [
        ({"x": float("nan")}, r"metadata\['x'\] must be a finite number"),
        ({"m": {"iou": float("inf")}}, r"metadata\['m'\]\['iou'\] must be a finite"),
        ({"s": {1, 2}}, r"metadata\['s'\] must be plain JSON .* got builtins.set"),
        ({"a": np.zeros(2)}, "got numpy.ndarray"),
        ({"d": {1: "one"}}, "keys must be str"),
        ([("a", 1)], "metadata must be a mapping"),
    ],
)
def test_save_refuses_non_json_metadata(metadata: Any, match: str, store: ModelStore) -> None:
    with pytest.raises(InvalidInputError, match=match):
        store.save({"a": np.zeros(1)}, metadata)
    assert store.versions() == []
