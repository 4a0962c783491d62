"""Objects added to the knowledge base through the service: one file each in ``model_store/kb/``.

A mesh keeps its format (``<name>.stl|obj|ply``), polygons are ``<name>.json`` in the format
``knowledge_base_from_folder`` reads, so ``cagenet train --kb model_store/kb`` trains on exactly what
was uploaded. Each file is written atomically under the store's lock; a sidecar ``<name>.sha256`` lets
a reader refuse a damaged file instead of training on it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import filelock

from app.errors import CorruptStoreError, ObjectNotFoundError, StoreBusyError, StoreConflictError
from app.store.files import replace_file, sha256_hex
from app.store.names import validate_name

__all__ = ["OBJECT_SUFFIXES", "ObjectStore", "StoredObject"]

OBJECT_SUFFIXES = (".stl", ".obj", ".ply", ".json")
LOCK_NAME = ".objects.lock"


@dataclass(frozen=True)
class StoredObject:
    name: str
    path: Path
    kind: str  # "mesh" or "polygons"
    size_bytes: int
    sha256: str


class ObjectStore:
    """The uploaded objects in ``root`` (the model store's ``kb`` folder)."""

    def __init__(self, root: Path | str, *, lock_timeout_s: float = 30.0) -> None:
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self._lock = filelock.FileLock(str(self.root / LOCK_NAME), timeout=lock_timeout_s)

    def _files(self, name: str) -> list[Path]:
        return [self.root / f"{name}{s}" for s in OBJECT_SUFFIXES if (self.root / f"{name}{s}").is_file()]

    def list(self) -> list[StoredObject]:
        """Every stored object, by name."""
        names = sorted(
            p.stem
            for p in self.root.iterdir()
            if p.suffix.lower() in OBJECT_SUFFIXES and not p.name.startswith(".")
        )
        found = []
        for name in names:
            try:
                found.append(self.get(name))
            except (CorruptStoreError, ObjectNotFoundError):
                continue
        return found

    def get(self, name: str) -> StoredObject:
        """The stored object ``name``, its file checked against its recorded sha256.

        Raises
        ------
        InvalidNameError, ObjectNotFoundError, CorruptStoreError (the file was altered).
        """
        validate_name("object", name)
        files = self._files(name)
        if not files:
            raise ObjectNotFoundError(f"no object named {name!r}")
        path = files[0]
        data = path.read_bytes()
        digest = sha256_hex(data)
        sidecar = path.with_suffix(path.suffix + ".sha256")
        recorded = sidecar.read_text(encoding="ascii").strip() if sidecar.is_file() else None
        if recorded != digest:
            reason = "has no checksum" if recorded is None else "does not match its recorded sha256"
            raise CorruptStoreError(f"object file {path} {reason}", path=str(path), reason=reason)
        kind = "polygons" if path.suffix == ".json" else "mesh"
        return StoredObject(name, path, kind, len(data), digest)

    def save(self, name: str, suffix: str, data: bytes) -> StoredObject:
        """Store a new object; the caller has parsed ``data`` already.

        Raises
        ------
        StoreConflictError
            An object of that name exists (delete it first: names are identities in trained models).
        StoreBusyError
            Another process holds the lock past the timeout.
        """
        validate_name("object", name)
        suffix = suffix.lower()
        if suffix not in OBJECT_SUFFIXES:
            raise ValueError(f"suffix must be one of {OBJECT_SUFFIXES}, got {suffix!r}")
        try:
            with self._lock:
                if self._files(name):
                    raise StoreConflictError(f"an object named {name!r} exists already")
                path = self.root / f"{name}{suffix}"
                # checksum first: a crash between the two writes leaves a checksum without its file
                # (ignored), never a file without its checksum (refused as damaged)
                replace_file(path.with_suffix(suffix + ".sha256"), (sha256_hex(data) + "\n").encode())
                replace_file(path, data)
        except filelock.Timeout as error:
            raise StoreBusyError(f"the object store {self.root} is locked by another writer") from error
        return self.get(name)

    def delete(self, name: str) -> None:
        """Remove an object (trained versions keep their own copy of its views)."""
        validate_name("object", name)
        try:
            with self._lock:
                files = self._files(name)
                if not files:
                    raise ObjectNotFoundError(f"no object named {name!r}")
                for path in files:
                    path.unlink()
                    path.with_suffix(path.suffix + ".sha256").unlink(missing_ok=True)
        except filelock.Timeout as error:
            raise StoreBusyError(f"the object store {self.root} is locked by another writer") from error
