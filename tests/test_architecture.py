"""Arrows point down only: the numeric core loads no web, schema, viewer or plotting library."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

APP = Path(__file__).resolve().parents[1] / "app"
CORE_MODULES = sorted(
    ".".join(p.relative_to(APP.parent).with_suffix("").parts).removesuffix(".__init__")
    for p in (APP / "core").rglob("*.py")
)
FORBIDDEN = (
    "fastapi",
    "starlette",
    "pydantic",
    "viser",
    "matplotlib",
    "uvicorn",
    "httpx",  # upper layers
    "trimesh",
    "shapely",
    "filelock",  # meshes and files belong to app.knowledge and app.store
)


@pytest.mark.parametrize("module", CORE_MODULES)
def test_core_module_imports_no_upper_layer(module: str) -> None:
    code = (
        f"import sys, {module}\n"
        f"bad = sorted(m for m in sys.modules if m.split('.')[0] in {FORBIDDEN!r})\n"
        "print(','.join(bad))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_core_modules_listed() -> None:
    assert {
        "app.core.geometry",
        "app.core.grasping",
        "app.core.caging",
        "app.core.pins",
        "app.core.squeeze",
        "app.core.vision.segment",
        "app.core.shape.matching",
        "app.core.learning.mtkr",
    } <= set(CORE_MODULES)
