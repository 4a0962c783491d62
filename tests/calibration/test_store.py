"""The calibration store: named versions, sealed files, refusal of tampered ones, concurrent writers."""

from __future__ import annotations

import json
import multiprocessing
from pathlib import Path

import numpy as np
import pytest

from app.core.calibration import Calibration, fit_table
from app.errors import CalibrationNotFoundError, CorruptStoreError, InvalidInputError, InvalidNameError
from app.store.calibrations import CalibrationStore, parse_reference
from tests.calibration.synthetic import Camera

GRID = np.array([[-100.0, -80], [100, -80], [100, 80], [-100, 80], [0, 10]])


def document(tilt: float = 20.0) -> dict:  # type: ignore[type-arg]
    camera = Camera(tilt_deg=tilt)
    return Calibration(fit_table(camera.project(GRID), GRID, image_size=(640, 480))).document()


def test_save_get_versions_and_delete(tmp_path: Path) -> None:
    store = CalibrationStore(tmp_path / "calibrations")
    assert store.names() == [] and store.latest() == []
    first = store.save("bench", document(10))
    second = store.save("bench", document(30))
    assert (first.version, second.version) == ("v0001", "v0002")
    assert store.versions("bench") == ["v0001", "v0002"]
    assert store.get("bench").version == "v0002" and store.get("bench", "v0001").calibration == document(10)
    again = Calibration.from_document(store.get("bench").calibration)
    assert np.allclose(again.table.H, Calibration.from_document(document(30)).table.H)
    assert [s.name for s in store.latest() if not isinstance(s, CorruptStoreError)] == ["bench"]
    assert store.delete("bench") == ["v0001", "v0002"]
    with pytest.raises(CalibrationNotFoundError, match="no calibration named 'bench'"):
        store.get("bench")
    with pytest.raises(CalibrationNotFoundError):
        store.delete("bench")
    assert not any(p.name.startswith(".trash") for p in (tmp_path / "calibrations").iterdir())


def test_unknown_version_and_bad_names(tmp_path: Path) -> None:
    store = CalibrationStore(tmp_path)
    store.save("cell-1", document())
    with pytest.raises(CalibrationNotFoundError, match=r"has no version 'v0009' \(it has v0001"):
        store.get("cell-1", "v0009")
    for bad in ("../etc", ".hidden", "a/b", "", "x" * 65):
        with pytest.raises(InvalidNameError):
            store.save(bad, document())
    assert parse_reference("cell-1@v0002") == ("cell-1", "v0002") and parse_reference("cell-1") == (
        "cell-1",
        None,
    )
    with pytest.raises(InvalidNameError):
        parse_reference("cell-1@2")
    with pytest.raises(InvalidInputError, match="plain JSON"):
        store.save("x", {"a": object()})


@pytest.mark.parametrize(
    ("edit", "reason"),
    [
        (lambda d: d["calibration"]["table"]["homography_px_to_table"][0].__setitem__(0, 1.5), "hashes to"),
        (lambda d: d.__setitem__("name", "other"), "hashes to"),
        (lambda d: d.__setitem__("schema_version", 2), "schema_version 2"),
        (lambda d: d.pop("created_at"), "exactly the keys"),
    ],
)
def test_a_tampered_file_is_refused(tmp_path: Path, edit: object, reason: str) -> None:
    store = CalibrationStore(tmp_path)
    stored = store.save("bench", document())
    doc = json.loads(stored.path.read_text())
    edit(doc)  # type: ignore[operator]
    stored.path.write_text(json.dumps(doc))
    with pytest.raises(CorruptStoreError, match=reason) as info:
        store.get("bench")
    assert info.value.path == str(stored.path)
    (listed,) = store.latest()
    assert isinstance(listed, CorruptStoreError)


def test_truncated_and_renamed_files_are_refused(tmp_path: Path) -> None:
    store = CalibrationStore(tmp_path)
    stored = store.save("bench", document())
    stored.path.write_bytes(stored.path.read_bytes()[:50])
    with pytest.raises(CorruptStoreError, match="not valid JSON"):
        store.get("bench")
    fresh = store.save("cell", document())
    fresh.path.rename(fresh.path.with_name("v0007.json"))
    with pytest.raises(CorruptStoreError, match="names 'cell' 'v0001', not 'cell' 'v0007'"):
        store.get("cell")


def _writer(root: str, n: int) -> None:
    store = CalibrationStore(root)
    for _ in range(n):
        store.save("shared", document())


def test_concurrent_writers_take_distinct_versions(tmp_path: Path) -> None:
    ctx = multiprocessing.get_context("spawn")
    procs = [ctx.Process(target=_writer, args=(str(tmp_path), 3)) for _ in range(3)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
        assert p.exitcode == 0
    store = CalibrationStore(tmp_path)
    assert store.versions("shared") == [f"v{i:04d}" for i in range(1, 10)]
    for version in store.versions("shared"):
        store.get("shared", version)  # every file complete and sealed
