"""replace_file: atomic always, durable unless the caller holds only a cache."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from app.store import files


@pytest.mark.parametrize(("durable", "fsyncs"), [(True, 2), (False, 0)])
def test_replace_file_fsyncs_only_when_durable(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, durable: bool, fsyncs: int
) -> None:
    synced: list[int] = []
    real = os.fsync

    def fsync(fd: int) -> None:
        synced.append(fd)
        real(fd)

    monkeypatch.setattr(os, "fsync", fsync)  # app.store.files calls it through the module
    target = tmp_path / "result.json"
    target.write_bytes(b"old")
    files.replace_file(target, b"new bytes", durable=durable)
    assert target.read_bytes() == b"new bytes"
    assert len(synced) == fsyncs  # the file and its directory, or neither
    assert [p.name for p in tmp_path.iterdir()] == ["result.json"], "no temporary left behind"


def test_a_failed_write_leaves_the_old_file_and_no_temporary(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    target = tmp_path / "result.json"
    target.write_bytes(b"old")

    def no_replace(src: object, dst: object) -> None:
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", no_replace)
    with pytest.raises(OSError, match="disk full"):
        files.replace_file(target, b"new", durable=False)
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["result.json"]
