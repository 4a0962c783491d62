"""Names that become path components: checked against a whitelist before any file is touched."""

from __future__ import annotations

import re
from typing import Final

from app.errors import InvalidInputError, InvalidNameError

#: ``v`` and at least four ASCII digits; the digit cap keeps a name one short path component.
VERSION_PATTERN: Final = re.compile(r"v[0-9]{4,12}", re.ASCII)
#: Object, model and array names: a letter or digit, then letters, digits, ``.``, ``_``, ``-``; 64 at most.
NAME_PATTERN: Final = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}", re.ASCII)

_SHOWN_CHARS: Final = 80


def _shown(name: object) -> str:
    text = repr(name)
    return text if len(text) <= _SHOWN_CHARS else f"{text[:_SHOWN_CHARS]}... ({len(text)} characters)"


def validate_version_name(version: object) -> str:
    """Return ``version`` if it is a version name (``v0001``, ``v0002``, ..., ``v10000``), else raise.

    Matched in full (no trailing newline slips through ``$``), ASCII digits only.

    Raises
    ------
    InvalidNameError
        Anything else: ``..``, ``/``, NUL, an empty or over-long string, a non-string.
    """
    if not isinstance(version, str) or VERSION_PATTERN.fullmatch(version) is None:
        raise InvalidNameError(
            f"version must be 'v' followed by 4 to 12 digits (e.g. 'v0001'), got {_shown(version)}"
        )
    return version


def validate_name(kind: str, name: object) -> str:
    """Return ``name`` if it is a safe name for a ``kind`` (object, model, array, ...), else raise.

    Allowed: ``^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$`` in full and no ``..`` anywhere, so a name is always
    one path component that is neither hidden nor a parent reference.

    Raises
    ------
    InvalidNameError
        The message names ``kind``, the rule and the refused value.
    """
    if not isinstance(name, str) or NAME_PATTERN.fullmatch(name) is None or ".." in name:
        raise InvalidNameError(
            f"{kind} name must be 1 to 64 characters of A-Z a-z 0-9 . _ -, start with a letter or digit "
            f"and not contain '..', got {_shown(name)}"
        )
    return name


def version_number(version: str) -> int:
    """The number of a valid version name: ``v0042`` -> 42."""
    return int(validate_version_name(version)[1:])


def format_version(number: int) -> str:
    """The version name of a number: 42 -> ``v0042`` (at least four digits, more when needed)."""
    if number < 1:
        raise InvalidInputError(f"version number must be >= 1, got {number}")
    return validate_version_name(f"v{number:04d}")
