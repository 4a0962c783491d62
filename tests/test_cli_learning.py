"""`cagenet train`, `cagenet models` and `cagenet cage --method learned|both` on a small store."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from app.cli import main
from tests import shapes

EXAMPLES = Path(__file__).resolve().parents[1] / "app" / "examples"


def _write_object(folder: Path, name: str, polygons: list[list[list[float]]]) -> None:
    views = [{"polygon_mm": p} for p in polygons]
    (folder / f"{name}.json").write_text(json.dumps({"name": name, "views": views}))


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    kb = tmp_path_factory.mktemp("kb")
    _write_object(kb, "block", [shapes.rectangle(60, 30).tolist(), shapes.rectangle(50, 35).tolist()])
    _write_object(kb, "ell", [shapes.l_shape(50, 15).tolist(), shapes.l_shape(40, 12).tolist()])
    _write_object(kb, "star", [shapes.star(5, 30, 12).tolist(), shapes.star(6, 30, 14).tolist()])
    root = tmp_path_factory.mktemp("store")
    assert (
        main(["train", "--kb", str(kb), "--store", str(root), "--latent-k", "2", "--design", "linear"]) == 0
    )
    return root


def test_train_prints_the_version_and_models_lists_it(
    store: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["models", "--store", str(store), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["default"] == "v0001"
    assert [v["version"] for v in doc["versions"]] == ["v0001"] and doc["versions"][0]["valid"]


def test_cage_both_adds_the_learned_set_and_its_agreement(
    store: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    shape = EXAMPLES / "square.json"
    assert main(["cage", str(shape), "--method", "both", "--store", str(store), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert set(doc["caging_set"]) == {"analytic", "learned"}
    assert doc["model_version"] == "v0001"
    learned = doc["caging_set"]["learned"]
    assert set(doc["caging_set"]["analytic"]) >= {"status", "polygon", "area", "stable_config"}
    assert {"status", "polygon", "area", "volume", "stable_config", "spill_depth"} <= set(learned)
    assert 0.0 <= doc["agreement"]["iou"] <= 1.0
    assert doc["similarities"]["top"][0]["task"] == "block"  # a square is most like the rectangles
    assert sum(doc["similarities"]["weights"].values()) == pytest.approx(1.0, abs=1e-5)


def test_cage_learned_alone_needs_no_grid(store: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["cage", str(EXAMPLES / "star5.json"), "--method", "learned", "--store", str(store)]) == 0
    out = capsys.readouterr().out
    assert "learned (v0001)" in out and "most similar star" in out


def test_unknown_version_and_missing_store_are_one_line_errors(
    store: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    shape = str(EXAMPLES / "square.json")
    assert (
        main(["cage", shape, "--method", "learned", "--store", str(store), "--model-version", "v0042"]) == 2
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "v0042" in err[0]
    assert main(["cage", shape, "--method", "learned", "--store", str(tmp_path / "empty")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "default" in err[0]


def test_train_eval_the_api_and_the_client_offer_the_same_hyperparameters() -> None:
    from app.api.schemas import Hyperparameters
    from app.cli import build_parser
    from app.client import Hyperparameters as ClientHyperparameters
    from app.training import HYPERPARAMETER_NAMES, hyperparameters

    assert set(Hyperparameters.model_fields) == set(HYPERPARAMETER_NAMES)
    assert set(ClientHyperparameters.__annotations__) == set(HYPERPARAMETER_NAMES)
    for command in ("train", "eval"):
        args = build_parser().parse_args([command, "--latent-k", "3", "--gamma", "8"])
        hp, zs = hyperparameters(args)
        assert (hp.latent_k, zs.gamma, hp.extrapolate) == (3, 8.0, None)
        assert {name for name in HYPERPARAMETER_NAMES if hasattr(args, name)} == set(HYPERPARAMETER_NAMES)
        for flag, value in (("--extrapolate", True), ("--no-extrapolate", False)):
            hp, _ = hyperparameters(build_parser().parse_args([command, flag]))
            assert hp.extrapolate is value
