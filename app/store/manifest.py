"""``manifest.json`` of a model version: schema, seal, checks and migrations.

Schema 1 (one JSON object, written by :func:`app.store.files.canonical_json`)::

    schema_version   1
    version          "v0001", the folder's name (a renamed folder is refused)
    created_at       UTC, ISO 8601 with milliseconds: "2025-01-01T00:00:00.000Z"
    metadata         the caller's plain JSON (hyperparameters, training objects and hashes, metrics)
    arrays_file      {"name": "arrays.npz", "size": bytes, "sha256": hex of the whole file}
    arrays           {name: {"dtype": numpy descr, "shape": [int, ...], "sha256": hex of <name>.npy}}
    manifest_sha256  hex sha256 of the canonical JSON of every other key (the seal)

The seal makes an edited value detectable (a changed metric, a swapped array hash); it is a checksum,
not a signature: whoever can write the store can also recompute it.

Migrations: ``MIGRATIONS[n]`` turns a schema ``n`` document into schema ``n + 1``; they run in order
on load, on a copy, after the seal of the file as written has been checked. Files on disk are never
rewritten (their bytes are what the sha256 values and reproducible builds refer to).
"""

from __future__ import annotations

import copy
import json
import math
import re
from collections.abc import Callable, Mapping
from typing import Any, Final

import numpy as np

from app.errors import InvalidInputError
from app.store.files import canonical_json, sha256_hex
from app.store.names import validate_name

#: The schema this code writes and the newest it reads.
SCHEMA_VERSION: int = 1
#: ``MIGRATIONS[n]``: schema ``n`` document -> schema ``n + 1`` document. None exist yet: schema 1 is the
#: first one ever written.
MIGRATIONS: dict[int, Callable[[dict[str, Any]], dict[str, Any]]] = {}

MANIFEST_NAME: Final = "manifest.json"
ARRAYS_NAME: Final = "arrays.npz"
SEAL_KEY: Final = "manifest_sha256"
_SHA256: Final = re.compile(r"[0-9a-f]{64}", re.ASCII)
_CREATED_AT: Final = re.compile(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{3}Z", re.ASCII)
_V1_KEYS: Final = frozenset(
    {"schema_version", "version", "created_at", "metadata", "arrays_file", "arrays", SEAL_KEY}
)


class ManifestError(Exception):
    """Internal: what is wrong with a manifest; the store turns it into CorruptVersionError."""

    def __init__(self, reason: str, *, unsupported: bool = False) -> None:
        super().__init__(reason)
        self.reason = reason
        self.unsupported = unsupported


# ---------------------------------------------------------------------------------------------------
# writing


def plain_json(value: Any, where: str = "metadata") -> Any:
    """A copy of ``value`` made of dict (str keys), list, str, int, float, bool and None only.

    Tuples become lists; numpy scalars become the Python number of the same value (exact). Anything
    else (sets, arrays, objects, non-finite floats, non-string keys) is refused with its path, because
    it would not read back as the same value.

    Raises
    ------
    InvalidInputError
        Names the path of the offending value, e.g. ``metadata['metrics']['iou']``.
    """
    if value is None or isinstance(value, bool | str):
        return value
    if isinstance(value, np.bool_ | np.integer | np.floating):
        value = value.item()
    if isinstance(value, bool):
        return value
    if isinstance(value, int):
        return int(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise InvalidInputError(f"{where} must be a finite number (JSON has no NaN/inf), got {value!r}")
        return float(value)
    if isinstance(value, Mapping):
        out: dict[str, Any] = {}
        for key, item in value.items():
            if not isinstance(key, str):
                raise InvalidInputError(f"{where} keys must be str, got {key!r} ({type(key).__name__})")
            out[key] = plain_json(item, f"{where}[{key!r}]")
        return out
    if isinstance(value, list | tuple):
        return [plain_json(item, f"{where}[{i}]") for i, item in enumerate(value)]
    raise InvalidInputError(
        f"{where} must be plain JSON (dict, list, str, int, float, bool, None), "
        f"got {type(value).__module__}.{type(value).__name__}"
    )


def array_entry(array: np.ndarray, npy: bytes) -> dict[str, Any]:
    return {"dtype": dtype_descr(array.dtype), "shape": list(array.shape), "sha256": sha256_hex(npy)}


def dtype_descr(dtype: np.dtype[Any]) -> Any:
    """The ``.npy`` header's description of a dtype, as plain JSON (lists, not tuples)."""
    return json.loads(json.dumps(np.lib.format.dtype_to_descr(dtype)))


def build_manifest(
    *,
    version: str,
    created_at: str,
    metadata: Any,
    arrays_size: int,
    arrays_sha256: str,
    arrays: Mapping[str, Mapping[str, Any]],
) -> dict[str, Any]:
    """A sealed schema-``SCHEMA_VERSION`` manifest (``metadata`` already through :func:`plain_json`)."""
    document: dict[str, Any] = {
        "schema_version": SCHEMA_VERSION,
        "version": version,
        "created_at": created_at,
        "metadata": metadata,
        "arrays_file": {"name": ARRAYS_NAME, "size": arrays_size, "sha256": arrays_sha256},
        "arrays": {name: dict(entry) for name, entry in arrays.items()},
    }
    document[SEAL_KEY] = seal(document)
    return document


def seal(document: Mapping[str, Any]) -> str:
    """sha256 of the canonical JSON of the document without its seal."""
    return sha256_hex(canonical_json({k: v for k, v in document.items() if k != SEAL_KEY}))


# ---------------------------------------------------------------------------------------------------
# reading


def _no_duplicate_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    keys = [k for k, _ in pairs]
    if len(set(keys)) != len(keys):
        duplicated = sorted({k for k in keys if keys.count(k) > 1})
        raise ManifestError(f"duplicate keys {duplicated}")
    return dict(pairs)


def _no_constant(name: str) -> Any:
    raise ManifestError(f"non-standard JSON constant {name}")


def parse_manifest(raw: bytes, folder: str) -> dict[str, Any]:
    """Check a manifest file's bytes and return it migrated to the current schema.

    Order: JSON -> schema_version known -> seal of the document as written -> migrations in order ->
    structure of the current schema -> ``version`` equals the folder name.

    Raises
    ------
    ManifestError
        With the reason; ``unsupported`` is set for a schema this code cannot read.
    """
    try:
        document = json.loads(
            raw.decode("utf-8"), object_pairs_hook=_no_duplicate_keys, parse_constant=_no_constant
        )
    except UnicodeDecodeError as error:
        raise ManifestError(f"not UTF-8 text ({error})") from error
    except json.JSONDecodeError as error:
        raise ManifestError(f"not valid JSON ({error})") from error
    except RecursionError as error:
        raise ManifestError("JSON nested too deeply") from error
    if not isinstance(document, dict):
        raise ManifestError(f"must be a JSON object, got {type(document).__name__}")

    schema = document.get("schema_version")
    if isinstance(schema, bool) or not isinstance(schema, int):
        raise ManifestError(f"schema_version must be an integer, got {schema!r}")
    if schema > SCHEMA_VERSION:
        raise ManifestError(
            f"schema_version {schema} is newer than this cagenet reads ({SCHEMA_VERSION}): "
            "upgrade cagenet to use this version",
            unsupported=True,
        )
    if schema < 1:
        raise ManifestError(f"schema_version must be >= 1, got {schema}")

    # Every schema so far is sealed the same way; a schema that changes the seal adds its rule here.
    recorded = document.get(SEAL_KEY)
    try:
        actual = seal(document)
    except ValueError as error:  # a number too large for a double reads as inf
        raise ManifestError(f"not canonical JSON ({error})") from error
    if recorded != actual:
        raise ManifestError(
            f"{SEAL_KEY} is {recorded!r} but the content hashes to {actual!r}: "
            "the manifest was edited or damaged after it was written"
        )

    document = migrate(document)
    _check_current(document)
    if document["version"] != folder:
        raise ManifestError(
            f"version is {document['version']!r} but the folder is {folder!r} (renamed or copied folder)"
        )
    return document


def migrate(document: dict[str, Any]) -> dict[str, Any]:
    """Apply ``MIGRATIONS`` in order from the document's schema_version up to ``SCHEMA_VERSION``."""
    document = copy.deepcopy(document)
    schema = int(document["schema_version"])
    while schema < SCHEMA_VERSION:
        step = MIGRATIONS.get(schema)
        if step is None:
            raise ManifestError(
                f"schema_version {schema} cannot be read: no migration from schema {schema} to "
                f"{schema + 1} is registered",
                unsupported=True,
            )
        document = step(document)
        schema += 1
        document["schema_version"] = schema
    return document


def _check_current(document: Mapping[str, Any]) -> None:
    missing = sorted(_V1_KEYS - document.keys())
    if missing:
        raise ManifestError(f"missing keys {missing}")
    version = document["version"]
    if not isinstance(version, str):
        raise ManifestError(f"version must be a string, got {version!r}")
    created_at = document["created_at"]
    if not isinstance(created_at, str) or _CREATED_AT.fullmatch(created_at) is None:
        raise ManifestError(f"created_at must be like '2025-01-01T00:00:00.000Z', got {created_at!r}")
    if not isinstance(document["metadata"], dict):
        raise ManifestError("metadata must be a JSON object")

    arrays_file = document["arrays_file"]
    if not (
        isinstance(arrays_file, dict)
        and arrays_file.get("name") == ARRAYS_NAME
        and _is_count(arrays_file.get("size"))
        and _is_sha256(arrays_file.get("sha256"))
    ):
        raise ManifestError(
            f"arrays_file must be {{'name': {ARRAYS_NAME!r}, 'size': int, 'sha256': hex}}, "
            f"got {arrays_file!r}"
        )

    arrays = document["arrays"]
    if not isinstance(arrays, dict):
        raise ManifestError("arrays must be a JSON object")
    for name, entry in arrays.items():
        try:
            validate_name("array", name)
        except InvalidInputError as error:
            raise ManifestError(str(error)) from error
        if not (
            isinstance(entry, dict)
            and entry.keys() == {"dtype", "shape", "sha256"}
            and isinstance(entry["shape"], list)
            and all(_is_count(n) for n in entry["shape"])
            and _is_sha256(entry["sha256"])
        ):
            raise ManifestError(
                f"arrays[{name!r}] must be {{'dtype', 'shape': [int], 'sha256'}}, got {entry!r}"
            )


def _is_count(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def _is_sha256(value: object) -> bool:
    return isinstance(value, str) and _SHA256.fullmatch(value) is not None
