"""The versioned model store (SPEC §8): immutable version folders, a default pointer, one write lock.

Layout under ``root``::

    versions/v0001/manifest.json   sealed manifest (app.store.manifest)
    versions/v0001/arrays.npz      the arrays, one reproducible zip of .npy members
    versions/.high-water           highest number ever taken by a deleted version (never reused)
    default                        "v0001\\n": the version served when none is asked for
    kb/                            the knowledge base (filled by another module)
    store.lock                     the write lock (fcntl.flock through filelock)

Why it survives kill -9 and concurrent writers:

- every write (save, set_default, delete) holds ``store.lock``; the kernel drops a flock when its
  process dies, so a killed writer never leaves the store locked;
- a version is built in ``versions/.tmp-<random>/``, both files fsynced, the folder fsynced, then
  renamed to its ``vNNNN`` name in one ``rename(2)``: a version folder exists complete or not at all;
  the number is chosen under the lock, so two processes never take the same one;
- the default pointer is replaced with ``os.replace`` only after its target exists and (for
  ``set_default``) passed a full check, so it always names a complete version;
- a deletion renames the folder to ``versions/.trash-...`` before removing it;
- readers take no lock: they see only ``vNNNN`` folders (complete by construction) and ignore dot
  entries; leftovers of killed writers (``.tmp-*``, ``.trash-*``, ``*.tmp-*``) are removed under the
  lock by the next write, when no other writer can be using them.
"""

from __future__ import annotations

import os
import secrets
import shutil
import stat
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Final

import filelock
import numpy as np
from numpy.typing import NDArray

from app.errors import (
    CorruptStoreError,
    CorruptVersionError,
    InvalidInputError,
    InvalidNameError,
    NoDefaultModelError,
    StoreBusyError,
    StoreConflictError,
    UnsupportedSchemaError,
    VersionNotFoundError,
)
from app.store.files import (
    canonical_json,
    fsync_dir,
    load_npy,
    npy_bytes,
    npz_bytes,
    npz_members,
    replace_file,
    sha256_hex,
    write_new_file,
)
from app.store.manifest import (
    ARRAYS_NAME,
    MANIFEST_NAME,
    ManifestError,
    array_entry,
    build_manifest,
    dtype_descr,
    parse_manifest,
    plain_json,
)
from app.store.names import (
    VERSION_PATTERN,
    format_version,
    validate_name,
    validate_version_name,
    version_number,
)

VERSIONS_DIR: Final = "versions"
KB_DIR: Final = "kb"
DEFAULT_NAME: Final = "default"
LOCK_NAME: Final = "store.lock"
HIGH_WATER_NAME: Final = ".high-water"
#: filelock retries a non-blocking flock at this interval; its default (50 ms) lets a writer that saves in
#: a loop re-take the lock before a waiting one looks again, starving it.
LOCK_POLL_S: Final = 0.002
TMP_PREFIX: Final = ".tmp-"
TRASH_PREFIX: Final = ".trash-"
#: replace_file's temporaries are ``.<name without leading dots>.tmp-<random>``
_REPLACE_TMP: Final = ".tmp-"

Clock = Callable[[], datetime]


def utc_now() -> datetime:
    return datetime.now(UTC)


def format_created_at(moment: datetime | str) -> str:
    """UTC ISO 8601 with milliseconds, ``2025-01-01T00:00:00.000Z``, from an aware datetime or ISO string.

    Raises
    ------
    InvalidInputError
        A naive datetime (its zone would be a guess) or an unparsable string.
    """
    if isinstance(moment, str):
        try:
            moment = datetime.fromisoformat(moment)
        except ValueError as error:
            raise InvalidInputError(f"created_at must be ISO 8601, got {moment!r}") from error
    if not isinstance(moment, datetime) or moment.tzinfo is None or moment.utcoffset() is None:
        raise InvalidInputError(f"created_at must be a timezone-aware datetime, got {moment!r}")
    utc = moment.astimezone(UTC).replace(tzinfo=None)
    return utc.isoformat(timespec="milliseconds") + "Z"


@dataclass(frozen=True, eq=False)
class ModelVersion:
    """One loaded, fully verified version.

    ``manifest`` is migrated to the current schema; ``arrays`` are read-only (copy before changing one).
    """

    version: str
    manifest: dict[str, Any]
    arrays: dict[str, NDArray[Any]]

    @property
    def metadata(self) -> dict[str, Any]:
        """The caller's metadata as saved (hyperparameters, training objects, metrics)."""
        metadata: dict[str, Any] = self.manifest["metadata"]
        return metadata

    @property
    def created_at(self) -> str:
        created_at: str = self.manifest["created_at"]
        return created_at


@dataclass(frozen=True)
class VersionInfo:
    """One row of :meth:`ModelStore.versions`.

    ``valid`` is False with the ``reason`` (``"<file>: <what failed>"``) when the version would be
    refused; ``created_at`` and ``metadata`` are None then.
    """

    version: str
    created_at: str | None
    is_default: bool
    valid: bool
    reason: str | None
    metadata: dict[str, Any] | None


class ModelStore:
    """Versioned model store rooted at ``root`` (created with its layout when missing).

    Parameters
    ----------
    root : the store folder (``model_store/`` in the repository).
    clock : returns the aware datetime written as ``created_at`` when ``save`` gets none (tests and
        reproducible builds pass a fixed one).
    lock_timeout_s : how long a write waits for another process's write, seconds.
    """

    def __init__(self, root: Path | str, *, clock: Clock = utc_now, lock_timeout_s: float = 60.0) -> None:
        if lock_timeout_s < 0:
            raise InvalidInputError(f"lock_timeout_s must be >= 0, got {lock_timeout_s}")
        self.root = Path(root)
        self.versions_dir = self.root / VERSIONS_DIR
        self.kb_dir = self.root / KB_DIR
        for folder in (self.root, self.versions_dir, self.kb_dir):
            folder.mkdir(parents=True, exist_ok=True)
        self._clock = clock
        self._default_path = self.root / DEFAULT_NAME
        self._lock_timeout_s = lock_timeout_s
        self._lock: filelock.BaseFileLock | None = None
        self._lock_pid = 0

    def __repr__(self) -> str:
        return f"ModelStore({str(self.root)!r})"

    # -----------------------------------------------------------------------------------------------
    # reading (no lock)

    def default_version(self) -> str | None:
        """The version the default pointer names, or None when nothing was promoted yet.

        Raises
        ------
        CorruptStoreError
            The pointer file holds something other than a version name.
        """
        try:
            raw = self._default_path.read_bytes()
        except FileNotFoundError:
            return None
        text = raw.decode("ascii", errors="replace")
        try:
            return validate_version_name(text.removesuffix("\n"))
        except InvalidNameError as error:
            reason = f"holds {raw[:80]!r}, not a version name"
            raise CorruptStoreError(
                f"the default pointer {self._default_path} {reason}",
                path=str(self._default_path),
                reason=reason,
            ) from error

    def load(self, version: str | None = None) -> ModelVersion:
        """Load and verify a version (None: the default one).

        Verified: the manifest parses, its schema is known (migrated if older), its seal matches, the
        version matches its folder, arrays.npz has the recorded size and sha256, every member has its
        recorded sha256, dtype and shape.

        Raises
        ------
        InvalidNameError
            ``version`` is not a version name (before any file is touched).
        VersionNotFoundError
            No such version.
        NoDefaultModelError
            ``version`` is None and no default was set.
        CorruptVersionError
            The version fails a check; the message names the file and what failed. Also raised when the
            default pointer names a version that is missing. UnsupportedSchemaError for a newer schema.
        """
        if version is None:
            default = self.default_version()
            if default is None:
                raise NoDefaultModelError(
                    f"the model store {self.root} has no default version: train one or promote one"
                )
            manifest, arrays = self._open(default, with_arrays=True, named_by_default=True)
            version = default
        else:
            validate_version_name(version)
            manifest, arrays = self._open(version, with_arrays=True)
        assert arrays is not None
        return ModelVersion(version=version, manifest=manifest, arrays=arrays)

    def versions(self, *, deep: bool = False) -> list[VersionInfo]:
        """Every version folder, oldest first, with whether it would load.

        Cheap by default: reads manifests and checks the size of arrays.npz; ``deep=True`` also hashes and
        parses the arrays (what :meth:`load` checks). Leftovers of interrupted writes are not listed. A
        damaged default pointer lists every version as not default (``load(None)`` raises instead).
        """
        try:
            default = self.default_version()
        except CorruptStoreError:
            default = None
        infos: list[VersionInfo] = []
        for name in self._version_names():
            try:
                manifest, _ = self._open(name, with_arrays=deep)
            except VersionNotFoundError:
                continue  # deleted while listing
            except CorruptVersionError as error:
                reason = f"{Path(error.path).name}: {error.reason}"
                infos.append(VersionInfo(name, None, name == default, False, reason, None))
                continue
            infos.append(
                VersionInfo(name, manifest["created_at"], name == default, True, None, manifest["metadata"])
            )
        return infos

    # -----------------------------------------------------------------------------------------------
    # writing (under the lock)

    def save(
        self,
        arrays: Mapping[str, NDArray[Any]],
        metadata: Mapping[str, Any],
        *,
        make_default: bool = False,
        created_at: datetime | str | None = None,
    ) -> str:
        """Store a new version atomically and return its name (``v0001``, ``v0002``, ...).

        Parameters
        ----------
        arrays : name -> numpy array; names follow :func:`validate_name`; no object dtypes (they would
            need pickle). Stored C-ordered with dtype and shape kept.
        metadata : plain JSON (numpy scalars are accepted and stored as Python numbers).
        make_default : also point the default at the new version (under the same lock).
        created_at : aware datetime or ISO string for the manifest; default: the store's clock.

        Identical inputs and ``created_at`` give byte-identical arrays.npz, and a byte-identical
        manifest.json when the version name is the same too.

        Raises
        ------
        InvalidNameError, InvalidInputError
            Bad names, non-arrays, object dtypes, non-JSON metadata (nothing is written).
        StoreBusyError
            The lock was not acquired within ``lock_timeout_s``.
        """
        members, entries = _prepare_arrays(arrays)
        if not isinstance(metadata, Mapping):
            raise InvalidInputError(f"metadata must be a mapping, got {type(metadata).__name__}")
        plain = plain_json(metadata)
        stamp = format_created_at(self._clock() if created_at is None else created_at)
        npz = npz_bytes(members)
        with self._write_lock():
            self._remove_leftovers()
            version = format_version(self._next_number())
            manifest = build_manifest(
                version=version,
                created_at=stamp,
                metadata=plain,
                arrays_size=len(npz),
                arrays_sha256=sha256_hex(npz),
                arrays=entries,
            )
            tmp = self.versions_dir / f"{TMP_PREFIX}{secrets.token_hex(8)}"
            os.mkdir(tmp)
            try:
                write_new_file(tmp / ARRAYS_NAME, npz)
                write_new_file(tmp / MANIFEST_NAME, canonical_json(manifest))
                fsync_dir(tmp)
                os.rename(tmp, self.versions_dir / version)
            except BaseException:
                shutil.rmtree(tmp, ignore_errors=True)
                raise
            fsync_dir(self.versions_dir)
            if make_default:
                self._write_default(version)
        return version

    def set_default(self, version: str) -> None:
        """Point the default at ``version`` after verifying it in full (as :meth:`load` does).

        Raises
        ------
        InvalidNameError, VersionNotFoundError, CorruptVersionError
            The pointer is left unchanged.
        """
        validate_version_name(version)
        with self._write_lock():
            self._remove_leftovers()
            self._open(version, with_arrays=True)
            self._write_default(version)

    def delete(self, version: str) -> None:
        """Remove a version (valid or not); its number is never given out again.

        Raises
        ------
        InvalidNameError, VersionNotFoundError
        StoreConflictError
            ``version`` is the default: promote another one first.
        """
        validate_version_name(version)
        with self._write_lock():
            self._remove_leftovers()
            if self.default_version() == version:
                raise StoreConflictError(
                    f"model version {version} is the default: promote another version before deleting it"
                )
            folder = self.versions_dir / version
            if not os.path.lexists(folder):
                raise VersionNotFoundError(f"model version {version!r} does not exist in {self.versions_dir}")
            if version_number(version) > self._high_water():
                replace_file(self.versions_dir / HIGH_WATER_NAME, f"{version}\n".encode("ascii"))
            trash = self.versions_dir / f"{TRASH_PREFIX}{version}-{secrets.token_hex(8)}"
            os.rename(folder, trash)
            fsync_dir(self.versions_dir)
            _remove(trash)

    # -----------------------------------------------------------------------------------------------
    # internals

    def _file_lock(self) -> filelock.BaseFileLock:
        """This process's lock object: filelock refuses one inherited across fork (a store opened
        before a pre-forking server starts its workers), so a forked process makes its own."""
        pid = os.getpid()
        if self._lock is None or self._lock_pid != pid:
            self._lock = filelock.FileLock(self.root / LOCK_NAME, timeout=self._lock_timeout_s)
            self._lock_pid = pid
        return self._lock

    @contextmanager
    def _write_lock(self) -> Iterator[None]:
        lock = self._file_lock()
        try:
            lock.acquire(poll_interval=LOCK_POLL_S)
        except filelock.Timeout as error:
            raise StoreBusyError(
                f"the model store {self.root} is locked by another writer (waited {self._lock_timeout_s} s)"
            ) from error
        try:
            yield
        finally:
            lock.release()

    def _write_default(self, version: str) -> None:
        replace_file(self._default_path, f"{version}\n".encode("ascii"))

    def _version_names(self) -> list[str]:
        with os.scandir(self.versions_dir) as entries:
            names = [e.name for e in entries if VERSION_PATTERN.fullmatch(e.name)]
        return sorted(names, key=version_number)

    def _high_water(self) -> int:
        try:
            text = (self.versions_dir / HIGH_WATER_NAME).read_text("ascii").removesuffix("\n")
            return version_number(text)
        except (OSError, UnicodeDecodeError, InvalidNameError):
            return 0  # absent, or damaged: only a hint against reuse; the folders still count below

    def _next_number(self) -> int:
        numbers = [self._high_water()]
        with os.scandir(self.versions_dir) as entries:
            for entry in entries:
                name = entry.name.removeprefix(TRASH_PREFIX).split("-", 1)[0]
                if VERSION_PATTERN.fullmatch(name):
                    numbers.append(version_number(name))
        return max(numbers) + 1

    def _remove_leftovers(self) -> None:
        """Remove what killed writers left; only called under the lock, when no writer is active."""
        with os.scandir(self.versions_dir) as entries:
            leftovers = [
                Path(e.path)
                for e in entries
                if e.name.startswith((TMP_PREFIX, TRASH_PREFIX, f"{HIGH_WATER_NAME}{_REPLACE_TMP}"))
            ]
        with os.scandir(self.root) as entries:  # the root is shared with kb/: only the pointer's own
            leftovers += [
                Path(e.path) for e in entries if e.name.startswith(f".{DEFAULT_NAME}{_REPLACE_TMP}")
            ]
        for path in leftovers:
            _remove(path)

    def _open(
        self, version: str, *, with_arrays: bool, named_by_default: bool = False
    ) -> tuple[dict[str, Any], dict[str, NDArray[Any]] | None]:
        """The checked manifest of a (validly named) version and, with ``with_arrays``, its arrays."""
        folder = self.versions_dir / version

        def refuse(path: Path, reason: str, *, unsupported: bool = False) -> CorruptVersionError:
            cls = UnsupportedSchemaError if unsupported else CorruptVersionError
            return cls(
                f"model version {version} is refused: {path}: {reason}",
                version=version,
                path=str(path),
                reason=reason,
            )

        try:
            mode = os.lstat(folder).st_mode
        except FileNotFoundError:
            if named_by_default:
                raise refuse(folder, "missing, but the default pointer names it") from None
            raise VersionNotFoundError(
                f"model version {version!r} does not exist in {self.versions_dir}"
            ) from None
        if not stat.S_ISDIR(mode):
            raise refuse(folder, "not a directory (a version is a plain folder, not a file or symlink)")

        manifest_path = folder / MANIFEST_NAME
        try:
            raw = manifest_path.read_bytes()
        except FileNotFoundError:
            if not folder.exists():
                raise VersionNotFoundError(
                    f"model version {version!r} was deleted while reading it"
                ) from None
            raise refuse(manifest_path, "missing") from None
        except OSError as error:
            raise refuse(manifest_path, f"unreadable ({error})") from error
        try:
            manifest = parse_manifest(raw, version)
        except ManifestError as error:
            raise refuse(manifest_path, error.reason, unsupported=error.unsupported) from error

        arrays_path = folder / ARRAYS_NAME
        recorded = manifest["arrays_file"]
        if not with_arrays:
            try:
                size = os.stat(arrays_path).st_size
            except FileNotFoundError:
                raise refuse(arrays_path, "missing") from None
            if size != recorded["size"]:
                raise refuse(arrays_path, f"{size} bytes but the manifest records {recorded['size']}")
            return manifest, None

        try:
            data = arrays_path.read_bytes()
        except FileNotFoundError:
            if not folder.exists():
                raise VersionNotFoundError(
                    f"model version {version!r} was deleted while reading it"
                ) from None
            raise refuse(arrays_path, "missing") from None
        except OSError as error:
            raise refuse(arrays_path, f"unreadable ({error})") from error
        if len(data) != recorded["size"]:
            raise refuse(
                arrays_path, f"{len(data)} bytes but the manifest records {recorded['size']} (truncated?)"
            )
        digest = sha256_hex(data)
        if digest != recorded["sha256"]:
            raise refuse(
                arrays_path,
                f"sha256 is {digest} but the manifest records {recorded['sha256']}: "
                "the file was changed or damaged after it was written",
            )
        try:
            members = npz_members(data)
        except ValueError as error:
            raise refuse(arrays_path, str(error)) from error
        listed = manifest["arrays"]
        if members.keys() != listed.keys():
            raise refuse(
                arrays_path, f"holds arrays {sorted(members)} but the manifest lists {sorted(listed)}"
            )
        arrays: dict[str, NDArray[Any]] = {}
        for name in sorted(listed):
            entry = listed[name]
            member = members[name]
            digest = sha256_hex(member)
            if digest != entry["sha256"]:
                raise refuse(
                    arrays_path,
                    f"member {name}.npy: sha256 is {digest} but the manifest records {entry['sha256']}",
                )
            try:
                array = load_npy(member)
            except ValueError as error:
                raise refuse(arrays_path, f"member {name}.npy: {error}") from error
            if dtype_descr(array.dtype) != entry["dtype"] or list(array.shape) != entry["shape"]:
                raise refuse(
                    arrays_path,
                    f"member {name}.npy is {array.dtype} {array.shape} but the manifest records "
                    f"{entry['dtype']} {tuple(entry['shape'])}",
                )
            array.setflags(write=False)
            arrays[name] = array
        return manifest, arrays


def _prepare_arrays(
    arrays: Mapping[str, NDArray[Any]],
) -> tuple[dict[str, bytes], dict[str, dict[str, Any]]]:
    """Check the arrays and serialise each to .npy bytes with its manifest entry (nothing is written)."""
    if not isinstance(arrays, Mapping):
        raise InvalidInputError(
            f"arrays must be a mapping of name -> numpy array, got {type(arrays).__name__}"
        )
    members: dict[str, bytes] = {}
    entries: dict[str, dict[str, Any]] = {}
    for name, array in arrays.items():
        validate_name("array", name)
        if not isinstance(array, np.ndarray) or isinstance(array, np.ma.MaskedArray):
            raise InvalidInputError(f"arrays[{name!r}] must be a numpy ndarray, got {type(array).__name__}")
        if array.dtype.hasobject:
            raise InvalidInputError(
                f"arrays[{name!r}] has dtype {array.dtype}, which holds Python objects: storing it would "
                "need pickle, which the store refuses; use numeric, bool or fixed-width string dtypes"
            )
        plain = np.asarray(array)
        if not plain.flags.c_contiguous:
            plain = np.array(plain, order="C")
        npy = npy_bytes(plain)
        members[name] = npy
        entries[name] = array_entry(plain, npy)
    return members, entries


def _remove(path: Path) -> None:
    """Best effort: a leftover that cannot be removed now is retried by the next write."""
    try:
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)
    except OSError:
        pass
