"""`cagenet validate`: the JSON document and the table."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from app.cli import main


def _shape_folder(tmp_path: Path) -> Path:
    (tmp_path / "square.json").write_text(json.dumps({"points": [[0, 0], [40, 0], [40, 40], [0, 40]]}))
    (tmp_path / "blade.json").write_text(
        json.dumps({"name": "blade", "points": [[0, 0], [200, 0], [200, 3], [0, 3]]})
    )
    return tmp_path


def test_validate_json_structure(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("pymunk", reason="pymunk (the optional physics dependency) is not installed")
    folder = _shape_folder(tmp_path)
    argv = ["validate", "--shapes", str(folder), "--n-inside", "3", "--n-outside", "2", "--json", "--quiet"]
    assert main(argv) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["pymunk"] and doc["modes"] == ["contact", "far"] and doc["n_inside"] == 3
    assert set(doc["summary"]) == {"trusted", "untrusted", "below_bar", "untrusted_shapes"}
    assert set(doc["summary"]["trusted"]["contact"]) == {"inside_x0", "inside_basin", "outside_not_x0"}
    rows = {r["name"]: r for r in doc["shapes"]}
    assert set(rows) == {"square", "blade"}
    square = rows["square"]
    assert square["status"] == "caged" and square["trust"]["trusted"] is True
    for mode in ("contact", "far"):
        v = square["modes"][mode]
        assert v["mode"] == mode and v["n_inside"] == 3 and v["n_outside"] == 2
        assert v["inside_x0_rate"] == 1.0 and v["starts_ok"] is True
        assert 0.0 <= v["core_agreement"] <= 1.0
        assert [s["kind"] for s in v["starts"]] == ["stable", "tolerant"]
    assert rows["blade"]["status"] in ("caged", "no_cage")


def test_validate_table(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("pymunk", reason="pymunk (the optional physics dependency) is not installed")
    folder = _shape_folder(tmp_path)
    argv = ["validate", "--shapes", str(folder), "--only", "square", "--n-inside", "2", "--n-outside", "0"]
    assert main(argv + ["--modes", "contact", "--quiet"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("| shape | solidity | trusted | in->X0 contact |")
    assert out[2].startswith("| square | 1.00 | yes | 100 |")


def test_validate_refuses_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("pymunk", reason="pymunk (the optional physics dependency) is not installed")
    assert main(["validate", "--shapes", str(tmp_path / "missing")]) == 2
    assert "builtin or a folder" in capsys.readouterr().err
    assert main(["validate", "--shapes", str(tmp_path)]) == 2
    assert "no *.json" in capsys.readouterr().err


def test_validate_without_the_engine_says_how_to_install_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "pymunk", None)  # import pymunk now raises ImportError
    assert main(["validate", "--shapes", str(_shape_folder(tmp_path))]) == 2
    err = capsys.readouterr().err
    assert err.startswith("cagenet: error:") and "pip install" in err
