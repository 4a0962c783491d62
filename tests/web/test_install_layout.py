"""The web page reaches an installed service: pyproject.toml puts every file of static/ that the page
loads into the wheel's data (<prefix>/share/cagenet/static), where app.api looks for it."""

from __future__ import annotations

import re
import sys
import tomllib
from fnmatch import fnmatch
from pathlib import Path

import pytest

from app.api import app as api_app

ROOT = Path(__file__).resolve().parents[2]
INSTALLED = "share/cagenet/static"


def _installed_globs() -> list[str]:
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    globs: list[str] = config["tool"]["setuptools"]["data-files"][INSTALLED]
    return globs


def test_every_file_the_page_loads_is_installed() -> None:
    page = (ROOT / "static" / "index.html").read_text()
    loaded = re.findall(r'(?:src|href)="(static/[^"]+)"', page)
    assert "static/app.js" in loaded and "static/style.css" in loaded
    globs = _installed_globs()
    for path in ["static/index.html", *loaded]:
        assert (ROOT / path).is_file(), path
        assert any(fnmatch(path, g) for g in globs), f"{path} is not in the wheel's {INSTALLED}"


def test_the_service_finds_the_page_where_pip_put_it(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    installed = tmp_path / INSTALLED
    installed.mkdir(parents=True)
    (installed / "index.html").write_text("<!doctype html>")
    # an installed package: no static/ beside it, none in the working folder
    monkeypatch.setattr(api_app, "__file__", str(tmp_path / "site-packages" / "app" / "api" / "app.py"))
    monkeypatch.setattr(sys, "prefix", str(tmp_path))
    monkeypatch.chdir(tmp_path)
    assert api_app.static_dir() == installed
