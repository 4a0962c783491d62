"""`cagenet eval`: a thin layer over app.training.evaluation. Its JSON holds the library's numbers, its
flags reach the library, bad flags are one-line errors.

The knowledge bases are tiny folders of polygons labelled on the default grid (the command has no grid
flag), cached like every label (app/knowledge/labels.py), so a rerun reads them back.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.cli import evaluate as eval_cli
from app.cli import main
from app.core.learning import MTKRHyperparameters
from app.core.learning.zero_shot import ZeroShotSettings
from app.knowledge import KnowledgeBase, build_knowledge_base
from app.training import evaluation
from tests import shapes

# small and quick: these tests check what reaches the library, not how well the model does
FLAGS = ["--latent-k", "2", "--design", "linear", "--workers", "1"]
HP = MTKRHyperparameters(latent_k=2, design="linear")
CURVE = ["--curve-sizes", "2", "--curve-seeds", "2", "--curve-holdout", "1"]
MPEG7_PNG = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "mpeg7" / "png"


def _write_object(folder: Path, name: str, polygons: list[Any]) -> None:
    views = [{"polygon_mm": np.asarray(p).tolist()} for p in polygons]
    (folder / f"{name}.json").write_text(json.dumps({"name": name, "views": views}))


@pytest.fixture(scope="module")
def kb_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("kb")
    _write_object(folder, "block", [shapes.rectangle(60, 30), shapes.rectangle(50, 35)])
    _write_object(folder, "ell", [shapes.l_shape(50, 15), shapes.l_shape(40, 12)])
    _write_object(folder, "star", [shapes.star(5, 30, 12), shapes.star(6, 30, 14)])
    return folder


@pytest.fixture(scope="module")
def novel_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("novel")
    (folder / "tee.json").write_text(json.dumps({"points": shapes.l_shape(45, 14).tolist()}))
    _write_object(folder, "hexagon", [shapes.hexagon(30)])
    return folder


@pytest.fixture(scope="module")
def kb(kb_dir: Path) -> KnowledgeBase:
    return build_knowledge_base(kb_dir, workers=1, progress=False)


@pytest.fixture(scope="module")
def novel(novel_dir: Path) -> KnowledgeBase:
    return build_knowledge_base(novel_dir, workers=1, progress=False)


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(argv)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def _json(out: str) -> dict[str, Any]:
    doc: dict[str, Any] = json.loads(out.strip().splitlines()[-1])
    return doc


def _same_as_library(protocol_doc: dict[str, Any], report: evaluation.EvaluationReport) -> None:
    expected = report.as_dict()
    assert protocol_doc["methods"] == expected["methods"]
    assert protocol_doc["test_set"] == expected["test_set"]
    if expected["views"]:
        assert protocol_doc["overall"] == {row["method"]: row for row in expected["overall"]}
    rows = [row for per_method in protocol_doc["objects"].values() for row in per_method.values()]
    key = lambda row: (row["object"], row["method"])  # noqa: E731
    assert sorted(rows, key=key) == sorted(expected["objects"], key=key)
    assert protocol_doc["curve"] == expected["curve"]
    assert protocol_doc["settings"] == expected["settings"]


def test_names_match_the_library() -> None:
    assert eval_cli.PROTOCOLS == evaluation.PROTOCOLS
    assert eval_cli.ALL_METHODS == evaluation.ALL_METHODS


def test_json_holds_the_numbers_of_the_library(
    kb_dir: Path,
    novel_dir: Path,
    kb: KnowledgeBase,
    novel: KnowledgeBase,
    capsys: pytest.CaptureFixture[str],
) -> None:
    argv = ["eval", "--kb", str(kb_dir), "--novel", str(novel_dir), "--protocol", "loo", "novel", "curve"]
    code, out, err = _run([*argv, *FLAGS, *CURVE, "--json"], capsys)
    assert code == 0
    doc = _json(out)
    assert set(doc) == {"knowledge_base", "novel", "mpeg7", "settings", "protocols", "seconds"}
    assert doc["knowledge_base"] == {"name": kb.name, "objects": 3, "views": 6, "caged_views": 6}
    assert doc["novel"]["objects"] == 2 and doc["mpeg7"] is None
    assert doc["settings"]["hyperparameters"] == HP.as_dict()
    assert list(doc["protocols"]) == ["loo", "novel", "curve"]
    assert set(doc["seconds"]) == {"knowledge_base", "novel_set", "loo", "novel", "curve", "total"}
    assert "loo" in err  # progress goes to stderr

    loo = doc["protocols"]["loo"]
    assert set(loo["objects"]) == {"block", "ell", "star"}
    assert list(loo["overall"]) == list(evaluation.ALL_METHODS)
    assert loo["overall"]["mtkr"]["n_checked"] == 6  # the suggested starts were squeezed
    novel_doc = doc["protocols"]["novel"]
    assert set(novel_doc["objects"]) == {"tee", "hexagon"}
    assert set(novel_doc["objects"]["tee"]) == set(evaluation.ALL_METHODS)
    curve = doc["protocols"]["curve"]
    assert curve["overall"] == {} and curve["objects"] == {}
    assert curve["methods"] == list(evaluation.ALL_METHODS[:5])  # no encoding row: it ignores training
    assert {p["test_set"] for p in curve["curve"]} == {"held-out", novel.name}
    assert {(r["method"], r["n_objects"]) for r in curve["curve_table"]} == {
        (m, 2) for m in evaluation.ALL_METHODS[:5]
    }

    curve_settings: dict[str, Any] = {"curve_sizes": (2,), "curve_seeds": 2, "curve_holdout": 1}
    for protocol in ("loo", "novel", "curve"):
        methods = evaluation.ALL_METHODS[:5] if protocol == "curve" else evaluation.ALL_METHODS
        report = evaluation.evaluate(
            protocol, kb=kb, novel=novel, hyperparameters=HP, methods=methods, **curve_settings
        )
        _same_as_library(doc["protocols"][protocol], report)


def test_flags_reach_the_library(
    kb_dir: Path,
    novel_dir: Path,
    kb: KnowledgeBase,
    novel: KnowledgeBase,
    capsys: pytest.CaptureFixture[str],
) -> None:
    argv = ["eval", "--kb", str(kb_dir), "--novel", str(novel_dir)]
    settings = ["--mu", "0.01", "--lam", "0.1", "--bandwidth-factor", "2", "--d-thd", "0.1", "--gamma", "16"]
    methods = ["--methods", "mtkr", "single_task"]
    code, out, _ = _run([*argv, *FLAGS, *settings, *methods, "--no-starts", "--json"], capsys)
    assert code == 0
    doc = _json(out)
    hp = MTKRHyperparameters(latent_k=2, design="linear", mu=0.01, lam=0.1, bandwidth_factor=2.0)
    assert doc["settings"]["hyperparameters"] == hp.as_dict()
    assert (doc["settings"]["zero_shot"]["d_thd"], doc["settings"]["zero_shot"]["gamma"]) == (0.1, 16.0)
    assert doc["settings"]["check_starts"] is False
    report = evaluation.evaluate(
        "novel",
        kb=kb,
        novel=novel,
        hyperparameters=hp,
        zero_shot_settings=ZeroShotSettings(d_thd=0.1, gamma=16.0),
        methods=("mtkr", "single_task"),
        check_starts=False,
    )
    _same_as_library(doc["protocols"]["novel"], report)
    assert doc["protocols"]["novel"]["overall"]["mtkr"]["n_checked"] == 0


def test_human_output_is_the_report_tables(
    kb_dir: Path, novel_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["eval", "--kb", str(kb_dir), "--novel", str(novel_dir), "--protocol", "novel", *FLAGS]
    code, out, err = _run(argv, capsys)
    assert code == 0
    assert f"### novel: train {kb_dir.name}, test {novel_dir.name}" in out
    assert "| method | objects | views (caged) | IoU | precision |" in out
    assert all(f"| {m} |" in out for m in evaluation.ALL_METHODS)
    assert "| tee |" in out and "| hexagon |" in out
    assert "novel: [" in err and "novel: [" not in out


def test_an_image_in_the_novel_folder_is_an_object_of_one_view(
    kb_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import cv2

    from app.cli.common import load_outline

    images, polygons = tmp_path / "images", tmp_path / "polygons"
    images.mkdir()
    polygons.mkdir()
    mask = np.zeros((120, 160), np.uint8)
    cv2.fillPoly(mask, [np.array([[20, 20], [140, 20], [140, 50], [60, 50], [60, 100], [20, 100]])], 255)
    cv2.imwrite(str(images / "ell.png"), mask)
    # the same outline as a SHAPE.json: px times --mm-per-px, y up
    outline = load_outline(str(images / "ell.png")) * np.array([0.5, -0.5])
    (polygons / "ell.json").write_text(json.dumps({"points": outline.tolist()}))
    argv = ["eval", "--kb", str(kb_dir), "--protocol", "novel", *FLAGS, "--no-starts", "--json"]
    code, out, _ = _run([*argv, "--novel", str(images), "--mm-per-px", "0.5"], capsys)
    assert code == 0
    from_image = _json(out)
    assert from_image["novel"] == {"name": "images", "objects": 1, "views": 1, "caged_views": 1}
    code, out, _ = _run([*argv, "--novel", str(polygons)], capsys)
    assert code == 0
    assert _json(out)["protocols"]["novel"]["objects"] == from_image["protocols"]["novel"]["objects"]


@pytest.mark.parametrize(
    ("flags", "expected"),
    [
        (["--protocol", "bogus"], "invalid choice: 'bogus'"),
        (["--methods", "best"], "invalid choice: 'best'"),
        (["--latent-k", "0"], "expected a whole number >= 1"),
        (["--gamma", "-1"], "expected a finite number >= 0"),
        (["--mpeg7-per-class", "0"], "expected a whole number >= 1"),
        (["--curve-sizes", "1"], "expected a whole number >= 2"),
        (["--kb", "no/such/folder"], "knowledge base must be one of"),
        (["--novel", "no/such/folder"], "--novel must be builtin, none or a folder"),
        (["--protocol", "mpeg7", "--mpeg7", "no/such/folder"], "--mpeg7 must be the MPEG-7 png folder"),
        (["--novel", "none"], "protocol novel needs a test set"),
    ],
)
def test_bad_flags_exit_2_with_one_line(
    flags: list[str], expected: str, capsys: pytest.CaptureFixture[str]
) -> None:
    code, out, err = _run(["eval", *flags], capsys)
    assert code == 2 and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0]


def test_errors_found_after_loading_are_one_line_too(
    kb_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    base = ["eval", "--kb", str(kb_dir), *FLAGS]
    code, out, err = _run([*base, "--novel", str(tmp_path)], capsys)  # an empty folder
    assert code == 2 and out == ""
    assert err.strip().splitlines()[-1].startswith("cagenet: error:") and "holds no" in err
    code, out, err = _run([*base, "--protocol", "curve", "--curve-holdout", "5"], capsys)
    assert code == 2 and out == ""
    assert "curve_holdout must be in [1, 1]" in err.strip().splitlines()[-1]


def test_mpeg7_is_refused_without_its_folder(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(eval_cli, "MPEG7_CANDIDATES", (tmp_path / "missing",))
    code, out, err = _run(["eval", "--protocol", "loo", "mpeg7"], capsys)
    assert code == 2 and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "protocol mpeg7 needs" in lines[0] and "--mpeg7 DIR" in lines[0]


@pytest.mark.skipif(
    not MPEG7_PNG.is_dir(), reason=f"the MPEG-7 data set is not next to the repository ({MPEG7_PNG})"
)
def test_mpeg7_protocol_on_a_few_silhouettes(
    kb_dir: Path, kb: KnowledgeBase, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = tmp_path / "png"
    folder.mkdir()
    for name in ("apple-1.png", "apple-2.png", "bell-1.png"):
        shutil.copy(MPEG7_PNG / name, folder / name)
    argv = ["eval", "--kb", str(kb_dir), "--protocol", "mpeg7", "--mpeg7", str(folder)]
    code, out, _ = _run([*argv, "--mpeg7-per-class", "1", *FLAGS, "--no-starts", "--json"], capsys)
    assert code == 0
    doc = _json(out)
    assert doc["mpeg7"]["objects"] == 2 and doc["mpeg7"]["views"] == 2
    assert set(doc["protocols"]["mpeg7"]["objects"]) == {"apple", "bell"}
    report = evaluation.evaluate(
        "mpeg7",
        kb=kb,
        mpeg7_dir=folder,
        mpeg7_per_class=1,
        hyperparameters=HP,
        methods=evaluation.ALL_METHODS,
        check_starts=False,
        workers=1,
    )
    _same_as_library(doc["protocols"]["mpeg7"], report)


def test_the_built_in_sets(capsys: pytest.CaptureFixture[str]) -> None:
    """`--kb paper --protocol novel`: the paper's four objects against the mouse, mug and knife."""
    code, out, _ = _run(
        ["eval", "--kb", "paper", "--protocol", "novel", *FLAGS, "--no-starts", "--json"], capsys
    )
    assert code == 0
    doc = _json(out)
    assert doc["knowledge_base"]["objects"] == 4 and doc["novel"]["name"] == "novel"
    assert set(doc["protocols"]["novel"]["objects"]) == {"mouse", "mug", "knife"}
    paper = build_knowledge_base("paper", workers=1, progress=False)
    novel = build_knowledge_base("novel", workers=1, progress=False)
    report = evaluation.evaluate(
        "novel", kb=paper, novel=novel, hyperparameters=HP, methods=evaluation.ALL_METHODS, check_starts=False
    )
    _same_as_library(doc["protocols"]["novel"], report)
