"""Named, versioned calibrations: ``<root>/<name>/v0001.json``, ``v0002.json``, ... (default root:
``model_store/calibrations``).

Each version is one sealed JSON document, immutable once written::

    schema_version   1
    name, version    must equal the file's folder and name (a renamed file is refused)
    created_at       UTC, ISO 8601 with milliseconds
    calibration      the plain-JSON calibration (app.core.calibration.Calibration.document())
    sha256           sha256 of the canonical JSON of every other key (the seal)

Writing a name again adds its next version; the latest is what a name alone refers to. Writes hold
the folder's lock (``.calibrations.lock``, fcntl through filelock, dropped by the kernel when a writer
dies), choose the next number under it and write the file with ``replace_file`` (temporary sibling,
fsync, ``os.replace``): a version file exists complete or not at all, readers need no lock. A file
that fails its seal or schema is refused with CorruptStoreError and never used. A deleted name's
folder is renamed to a hidden trash name before removal; numbering restarts if it is created again
(results embed the calibration they used, so no result depends on an old version staying).
"""

from __future__ import annotations

import json
import os
import re
import secrets
import shutil
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Final

import filelock

from app.errors import CalibrationNotFoundError, CorruptStoreError, InvalidInputError, StoreBusyError
from app.store.files import canonical_json, fsync_dir, replace_file, sha256_hex
from app.store.manifest import plain_json
from app.store.model_store import format_created_at
from app.store.names import format_version, validate_name, validate_version_name, version_number

__all__ = ["CalibrationStore", "StoredCalibration", "parse_reference"]

SCHEMA_VERSION: Final = 1
LOCK_NAME: Final = ".calibrations.lock"
SEAL_KEY: Final = "sha256"
_VERSION_FILE: Final = re.compile(r"v[0-9]{4,12}\.json", re.ASCII)
_KEYS: Final = frozenset({"schema_version", "name", "version", "created_at", "calibration", SEAL_KEY})
MAX_FILE_BYTES: Final = 20_000_000


def parse_reference(reference: str) -> tuple[str, str | None]:
    """``name`` or ``name@v0002`` -> (name, version or None), both validated."""
    name, _, version = reference.partition("@")
    validate_name("calibration", name)
    if version:
        validate_version_name(version)
        return name, version
    return name, None


@dataclass(frozen=True)
class StoredCalibration:
    name: str
    version: str
    created_at: str
    sha256: str
    calibration: dict[str, Any]
    path: Path


class CalibrationStore:
    """The calibrations under ``root``; the folder is created on the first write."""

    def __init__(self, root: Path | str, *, lock_timeout_s: float = 30.0) -> None:
        self.root = Path(root)
        self.lock_timeout_s = lock_timeout_s

    # -- reading ------------------------------------------------------------------------------------

    def names(self) -> list[str]:
        if not self.root.is_dir():
            return []
        return sorted(
            p.name
            for p in self.root.iterdir()
            if p.is_dir() and not p.name.startswith(".") and _safe_name(p.name) and self._versions(p.name)
        )

    def _versions(self, name: str) -> list[str]:
        folder = self.root / name
        if not folder.is_dir():
            return []
        found = [p.stem for p in folder.iterdir() if _VERSION_FILE.fullmatch(p.name)]
        return sorted(found, key=version_number)

    def versions(self, name: str) -> list[str]:
        """The versions of ``name``, oldest first.

        Raises
        ------
        InvalidNameError, CalibrationNotFoundError
        """
        validate_name("calibration", name)
        versions = self._versions(name)
        if not versions:
            raise CalibrationNotFoundError(f"no calibration named {name!r}")
        return versions

    def get(self, name: str, version: str | None = None) -> StoredCalibration:
        """A stored calibration (the latest version when ``version`` is None), checked against its seal.

        Raises
        ------
        InvalidNameError, CalibrationNotFoundError, CorruptStoreError (edited, truncated, renamed).
        """
        versions = self.versions(name)
        if version is None:
            version = versions[-1]
        validate_version_name(version)
        if version not in versions:
            raise CalibrationNotFoundError(
                f"calibration {name!r} has no version {version!r} (it has {', '.join(versions)})"
            )
        return self._read(name, version)

    def _read(self, name: str, version: str) -> StoredCalibration:
        path = self.root / name / f"{version}.json"

        def corrupt(reason: str) -> CorruptStoreError:
            return CorruptStoreError(
                f"calibration file {path} is refused: {reason}", path=str(path), reason=reason
            )

        try:
            raw = path.read_bytes()
        except FileNotFoundError:
            raise CalibrationNotFoundError(f"calibration {name!r} has no version {version!r}") from None
        if len(raw) > MAX_FILE_BYTES:
            raise corrupt(f"larger than {MAX_FILE_BYTES:,} bytes")
        try:
            doc = json.loads(raw.decode("utf-8"), parse_constant=_no_constant)
        except (UnicodeDecodeError, ValueError, RecursionError) as error:
            raise corrupt(f"not valid JSON ({error})") from None
        if not isinstance(doc, dict) or set(doc) != _KEYS:
            raise corrupt(f"must be an object with exactly the keys {sorted(_KEYS)}")
        if doc["schema_version"] != SCHEMA_VERSION:
            raise corrupt(f"schema_version {doc['schema_version']!r} is not {SCHEMA_VERSION}")
        try:
            actual = _seal(doc)
        except ValueError as error:
            raise corrupt(f"not canonical JSON ({error})") from None
        if doc[SEAL_KEY] != actual:
            raise corrupt(f"its sha256 is {doc[SEAL_KEY]!r} but the content hashes to {actual!r}")
        if doc["name"] != name or doc["version"] != version:
            raise corrupt(f"it names {doc['name']!r} {doc['version']!r}, not {name!r} {version!r}")
        if not isinstance(doc["calibration"], dict) or not isinstance(doc["created_at"], str):
            raise corrupt("calibration must be an object and created_at a string")
        return StoredCalibration(name, version, doc["created_at"], actual, doc["calibration"], path)

    def latest(self) -> list[StoredCalibration | CorruptStoreError]:
        """The latest version of every name; a refused file is listed as its error."""
        out: list[StoredCalibration | CorruptStoreError] = []
        for name in self.names():
            try:
                out.append(self.get(name))
            except CorruptStoreError as error:
                out.append(error)
            except CalibrationNotFoundError:  # deleted meanwhile
                continue
        return out

    # -- writing ------------------------------------------------------------------------------------

    def _lock(self) -> filelock.FileLock:
        self.root.mkdir(parents=True, exist_ok=True)
        return filelock.FileLock(str(self.root / LOCK_NAME), timeout=self.lock_timeout_s)

    def save(self, name: str, calibration: dict[str, Any]) -> StoredCalibration:
        """Store ``calibration`` (plain JSON) as the next version of ``name``.

        Raises
        ------
        InvalidNameError, InvalidInputError (not plain JSON), StoreBusyError.
        """
        validate_name("calibration", name)
        body = plain_json(calibration, "calibration")
        if not isinstance(body, dict):
            raise InvalidInputError("a calibration must be a JSON object")
        try:
            with self._lock():
                folder = self.root / name
                folder.mkdir(exist_ok=True)
                existing = self._versions(name)
                version = format_version(version_number(existing[-1]) + 1 if existing else 1)
                doc: dict[str, Any] = {
                    "schema_version": SCHEMA_VERSION,
                    "name": name,
                    "version": version,
                    "created_at": format_created_at(datetime.now(UTC)),
                    "calibration": body,
                }
                doc[SEAL_KEY] = _seal(doc)
                replace_file(folder / f"{version}.json", canonical_json(doc))
                fsync_dir(self.root)
        except filelock.Timeout as error:
            raise StoreBusyError(f"the calibration store {self.root} is locked by another writer") from error
        return self.get(name, version)

    def delete(self, name: str) -> list[str]:
        """Remove every version of ``name``; returns the versions removed.

        Raises
        ------
        InvalidNameError, CalibrationNotFoundError, StoreBusyError.
        """
        validate_name("calibration", name)
        try:
            with self._lock():
                versions = self.versions(name)
                trash = self.root / f".trash-{name}-{secrets.token_hex(6)}"
                os.replace(self.root / name, trash)
                fsync_dir(self.root)
                shutil.rmtree(trash, ignore_errors=True)
        except filelock.Timeout as error:
            raise StoreBusyError(f"the calibration store {self.root} is locked by another writer") from error
        return versions


def _safe_name(name: str) -> bool:
    try:
        validate_name("calibration", name)
    except InvalidInputError:
        return False
    return True


def _seal(doc: dict[str, Any]) -> str:
    return sha256_hex(canonical_json({k: v for k, v in doc.items() if k != SEAL_KEY}))


def _no_constant(name: str) -> Any:
    raise ValueError(f"non-standard JSON constant {name}")
