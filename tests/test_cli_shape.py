"""`cagenet similarity` and `cagenet bullseye` on small hand-made inputs."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.cli import main
from tests import shapes

EXAMPLES = Path(__file__).resolve().parents[1] / "app" / "examples"
FAST = ["--n-points", "40", "--tps-iterations", "1"]


def test_a_shape_is_identical_to_itself(capsys: pytest.CaptureFixture[str]) -> None:
    star = str(EXAMPLES / "star5.json")
    assert main(["similarity", star, star, "--json", *FAST]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["distance"] == pytest.approx(0.0, abs=1e-9)
    assert doc["similarity"] == pytest.approx(1.0, abs=1e-9)
    assert doc["settings"]["n_points"] == 40 and doc["n_samp"] == 40


def test_a_square_is_more_like_a_rectangle_than_a_star(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rectangle = tmp_path / "rectangle.json"
    rectangle.write_text(json.dumps({"points": shapes.rectangle(60, 45).tolist()}))
    scores = {}
    for other in (str(rectangle), str(EXAMPLES / "star5.json")):
        assert main(["similarity", str(EXAMPLES / "square.json"), other, "--json", *FAST]) == 0
        scores[other] = json.loads(capsys.readouterr().out)["distance"]
    assert scores[str(rectangle)] < scores[str(EXAMPLES / "star5.json")]


def _silhouette(points: np.ndarray, path: Path) -> None:
    image = np.zeros((120, 120), dtype=np.uint8)
    cv2.fillPoly(image, [np.round(points + 60).astype(np.int32)], 255)
    ok, data = cv2.imencode(path.suffix, np.dstack([image] * 3))
    assert ok
    path.write_bytes(data.tobytes())


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("mpeg7-like")
    for k in range(3):  # three classes of three: discs, stars, long bars, a little different each
        turn = np.array([[math.cos(0.1 * k), -math.sin(0.1 * k)], [math.sin(0.1 * k), math.cos(0.1 * k)]])
        _silhouette(shapes.disc(30 + 4 * k, 90), root / f"disc-{k + 1}.png")
        _silhouette(shapes.star(5, 40, 16 + 2 * k) @ turn.T, root / f"star-{k + 1}.gif")
        _silhouette(shapes.rectangle(90, 20 + 3 * k) @ turn.T, root / f"bar-{k + 1}.png")
    (root / "README.txt").write_text("not a shape")
    return root


def test_bullseye_of_well_separated_classes_is_perfect(
    folder: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["bullseye", str(folder), "--json", "--workers", "1", *FAST]) == 0
    captured = capsys.readouterr()
    doc = json.loads(captured.out.strip().splitlines()[-1])
    assert doc["n_shapes"] == 9 and doc["bullseye"] == pytest.approx(100.0)
    assert {"settings", "seconds"} <= set(doc)
    assert "match [" in captured.err  # the progress bar goes to stderr


def test_bullseye_with_two_workers_and_a_shortlist_agrees(
    folder: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["bullseye", str(folder), "--workers", "2", "--shortlist", "4", *FAST]) == 0
    assert capsys.readouterr().out.strip().splitlines()[-1] == "bull's-eye 100.00 %"


@pytest.mark.parametrize(("setup", "says"), [("empty", "no <class>-<n>"), ("one class", "one class")])
def test_bullseye_folder_errors(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], setup: str, says: str
) -> None:
    if setup == "one class":
        _silhouette(shapes.disc(30, 60), tmp_path / "disc-1.png")
        _silhouette(shapes.disc(25, 60), tmp_path / "disc-2.png")
    assert main(["bullseye", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0]
