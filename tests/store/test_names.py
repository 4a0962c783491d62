"""Names that become path components are whitelisted, and refused before any file is touched."""

from __future__ import annotations

import builtins
import io
import os
import re
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from app.errors import InvalidInputError, InvalidNameError
from app.store import ModelStore, validate_name, validate_version_name
from app.store.names import format_version, version_number

VALID_VERSIONS = ["v0001", "v9999", "v10000", "v000000000001", "v999999999999"]
INVALID_NAMES: list[Any] = [
    "",
    ".",
    "..",
    "../v0001",
    "v0001/..",
    "v0001/",
    "/v0001",
    "v0001\x00",
    "v0001\n",
    "\nv0001",
    " v0001",
    "x" * 10_000,
    None,
    1,
    b"v0001",
]


@pytest.mark.parametrize("version", VALID_VERSIONS)
def test_valid_version_names(version: str) -> None:
    assert validate_version_name(version) == version
    assert format_version(version_number(version)) == f"v{int(version[1:]):04d}"


@pytest.mark.parametrize(
    "version", [*INVALID_NAMES, "v" + "1" * 13, "v1", "v001", "V0001", "v\uff10\uff10\uff10\uff11", "default"]
)
def test_invalid_version_names(version: Any) -> None:
    with pytest.raises(InvalidNameError, match="version must be 'v' followed by 4 to 12 digits") as info:
        validate_version_name(version)
    assert isinstance(info.value, InvalidInputError) and isinstance(info.value, ValueError)
    assert len(str(info.value)) < 250  # an over-long name is shown cut


def test_format_version() -> None:
    assert [format_version(n) for n in (1, 42, 9999, 10_000)] == ["v0001", "v0042", "v9999", "v10000"]
    with pytest.raises(InvalidInputError):
        format_version(0)


@pytest.mark.parametrize("name", ["mouse", "a", "0", "Block-v2.stl", "cup_with_handle", "x" * 64, "a.b-c_d"])
def test_valid_object_names(name: str) -> None:
    assert validate_name("object", name) == name


@pytest.mark.parametrize(
    "name", [*INVALID_NAMES, ".hidden", "-x", "_x", "a..b", "a/b", "a\\b", "x" * 65, "ä", "a b"]
)
def test_invalid_object_names(name: Any) -> None:
    with pytest.raises(InvalidNameError, match=r"^object name must be 1 to 64 characters"):
        validate_name("object", name)


NAME_RULE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")


@given(st.text(max_size=70) | st.from_regex(NAME_RULE, fullmatch=True))
def test_name_rule_is_exactly_the_documented_one(name: str) -> None:
    expected = NAME_RULE.fullmatch(name) is not None and ".." not in name
    try:
        validate_name("model", name)
    except InvalidNameError:
        accepted = False
    else:
        accepted = True
        assert os.path.basename(name) == name and name not in {".", ".."} and "\x00" not in name
    assert accepted == expected


@contextmanager
def no_filesystem(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """Every way the store reaches a file raises while inside."""

    def boom(*_args: Any, **_kwargs: Any) -> Any:
        raise AssertionError("the filesystem was touched")

    with monkeypatch.context() as m:
        for module, names in (
            (os, ("open", "stat", "lstat", "scandir", "listdir", "mkdir", "rename", "replace", "unlink")),
            (builtins, ("open",)),
            (io, ("open",)),
        ):
            for name in names:
                m.setattr(module, name, boom)
        yield


@pytest.mark.parametrize("bad", ["../v0001", "v0001/../../etc", "v0001\x00", "/etc/passwd", "v" + "9" * 300])
@pytest.mark.parametrize(
    "call",
    [
        lambda s, v: s.load(v),
        lambda s, v: s.set_default(v),
        lambda s, v: s.delete(v),
    ],
    ids=["load", "set_default", "delete"],
)
def test_store_refuses_bad_version_names_before_touching_files(
    bad: str, call: Callable[[ModelStore, str], Any], store: ModelStore, monkeypatch: pytest.MonkeyPatch
) -> None:
    with no_filesystem(monkeypatch), pytest.raises(InvalidNameError):
        call(store, bad)


def test_save_refuses_bad_array_names_before_touching_files(
    store: ModelStore, monkeypatch: pytest.MonkeyPatch
) -> None:
    with no_filesystem(monkeypatch), pytest.raises(InvalidNameError, match="array name"):
        store.save({"ok": np.zeros(1), "../../x": np.zeros(1)}, {})


def test_the_no_filesystem_guard_catches_a_valid_name(
    store: ModelStore, monkeypatch: pytest.MonkeyPatch
) -> None:
    with no_filesystem(monkeypatch), pytest.raises(AssertionError, match="the filesystem was touched"):
        store.load("v0001")
