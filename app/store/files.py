"""Byte-level file formats and durable writes: canonical JSON, a reproducible ``.npz``, fsync helpers.

Every function here either writes a new file and fsyncs it, or swaps one file for another with
``os.replace`` (atomic on POSIX). ``os`` functions are called through the module so that tests can
interrupt them (the crash tests kill the process at each of these calls).
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import secrets
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Final

import numpy as np

#: Fixed zip member time (the zip epoch): ``np.savez`` stamps the current local time into every member,
#: so two saves of the same arrays a second apart differ byte for byte.
ZIP_DATE_TIME: Final = (1980, 1, 1, 0, 0, 0)
_ZIP_UNIX: Final = 3
_ZIP_FILE_MODE: Final = 0o100644


def sha256_hex(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def canonical_json(document: Any) -> bytes:
    """The one byte form of a JSON document: sorted keys, two-space indent, ASCII, trailing newline.

    Floats are written with ``float.__repr__`` (the shortest string that reads back to the same double,
    the same on every platform), NaN and infinities are refused, so equal documents give equal bytes.
    """
    text = json.dumps(document, sort_keys=True, indent=2, separators=(",", ": "), allow_nan=False)
    return (text + "\n").encode("ascii")


def fsync_dir(path: Path) -> None:
    """Make the entries of a directory (a rename, a new file) durable."""
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_new_file(path: Path, data: bytes) -> None:
    """Create ``path`` (it must not exist), write ``data`` and fsync it."""
    with open(path, "xb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def replace_file(path: Path, data: bytes, *, durable: bool = True) -> None:
    """Swap ``path`` for a file holding ``data``: readers see the old bytes or the new, never a mix.

    ``durable``: the new bytes survive a power loss once this returns (the file and the directory
    are fsynced). A cache that may lose its entries (recent results, job progress) passes False:
    readers still never see a mix, and no request waits for the disk.

    The temporary file is a hidden sibling (``.<name without leading dots>.tmp-<random>``); one left by
    a killed process is harmless and removed by the store's next write.
    """
    tmp = path.with_name(f".{path.name.lstrip('.')}.tmp-{secrets.token_hex(8)}")
    try:
        if durable:
            write_new_file(tmp, data)
        else:
            with open(tmp, "xb") as f:
                f.write(data)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    if durable:
        fsync_dir(path.parent)


def npy_bytes(array: np.ndarray) -> bytes:
    """An array in ``.npy`` format (version 1.0, or 2.0 for huge headers), never pickled.

    ``array`` must be C-contiguous so that equal arrays give equal bytes whatever their memory layout.
    """
    buffer = io.BytesIO()
    np.lib.format.write_array(buffer, array, allow_pickle=False)
    return buffer.getvalue()


def npz_bytes(members: Mapping[str, bytes]) -> bytes:
    """A zip of ``<name>.npy`` members (sorted, stored uncompressed, fixed time and mode): readable by
    ``np.load`` and identical for identical members."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
        for name in sorted(members):
            info = zipfile.ZipInfo(f"{name}.npy", date_time=ZIP_DATE_TIME)
            info.compress_type = zipfile.ZIP_STORED
            info.create_system = _ZIP_UNIX
            info.external_attr = _ZIP_FILE_MODE << 16
            zf.writestr(info, members[name])
    return buffer.getvalue()


def npz_members(data: bytes) -> dict[str, bytes]:
    """The ``<name>.npy`` members of an npz held in memory, name without ``.npy`` -> bytes.

    Raises
    ------
    ValueError
        Not a zip, a member that is not ``*.npy``, a duplicate member, a bad CRC.
    """
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as zf:
            names = zf.namelist()
            if len(set(names)) != len(names):
                raise ValueError("duplicate members in the zip")
            members: dict[str, bytes] = {}
            for member in names:
                if not member.endswith(".npy"):
                    raise ValueError(f"member {member!r} is not a .npy file")
                members[member.removesuffix(".npy")] = zf.read(member)
    except (zipfile.BadZipFile, zipfile.LargeZipFile, EOFError, OSError, NotImplementedError) as error:
        raise ValueError(f"not a readable zip: {error}") from error
    return members


def load_npy(data: bytes) -> np.ndarray:
    """Parse one ``.npy`` member with ``np.load(allow_pickle=False)``; raises ValueError when malformed."""
    try:
        array = np.load(io.BytesIO(data), allow_pickle=False)
    except (ValueError, OSError, EOFError) as error:
        raise ValueError(f"not a readable .npy array: {error}") from error
    if not isinstance(array, np.ndarray):
        raise ValueError("not a .npy array")
    return array
