"""The `cagenet` command: output document, plot, and one clear line for every bad input."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from app.cli import main
from tests import shapes

EXAMPLES = Path(__file__).resolve().parents[1] / "app" / "examples"


def write_shape(tmp_path: Path, points: object, name: str = "shape.json") -> Path:
    path = tmp_path / name
    path.write_text(json.dumps({"points": points}))
    return path


def test_json_document_has_the_contract_keys(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    plot = tmp_path / "out.png"
    code = main(
        ["cage", str(EXAMPLES / "piston.json"), "--grid", "41", "41", "90", "--json", "--plot", str(plot)]
    )
    assert code == 0
    doc = json.loads(capsys.readouterr().out)
    cs = doc["caging_set"]["analytic"]
    for key in ("status", "polygon", "area", "volume", "stable_config", "spill_depth", "sigma_star", "g0"):
        assert key in cs
    assert cs["status"] == "caged"
    assert set(cs["stable_config"]) == {"x_mm", "y_mm", "theta_rad"}
    assert cs["spill_depth"] == pytest.approx(cs["sigma_star"] - cs["g0"], abs=1e-5)
    assert doc["grid"]["nx"] == 41 and doc["grid"]["nt"] == 90
    assert doc["basins"] and doc["basins"][0]["volume"] == pytest.approx(cs["volume"])
    assert [pc["kind"] for pc in doc["pin_configurations"]] == ["stable", "tolerant"]
    stages = ("grid", "landscape", "minima", "floods", "families", "section", "pins")
    assert set(doc["timings_ms"]) == {*stages, "total"}
    assert doc["timings_ms"]["total"] >= sum(doc["timings_ms"][s] for s in stages) - 0.01
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_no_cage_is_an_outcome_not_an_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = write_shape(tmp_path, shapes.knife().tolist())
    assert main(["cage", str(path), "--json"]) == 0
    cs = json.loads(capsys.readouterr().out)["caging_set"]["analytic"]
    assert cs["status"] == "no_cage"
    assert "tolerance" in cs["reason"]


def test_human_summary(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["cage", str(EXAMPLES / "square.json"), "--grid", "41", "41", "90"]) == 0
    out = capsys.readouterr().out
    assert "caged: X0 = (0.00 mm, 0.00 mm" in out
    assert "g0 = 80.00 mm" in out


BAD_INPUTS = {
    "not JSON": ("{nope", "is not JSON"),
    "no points key": (json.dumps({"pts": [[0, 0]]}), '{"points"'),
    "fewer than 3 points": (json.dumps({"points": [[0, 0], [1, 1]]}), "at least 3"),
    "self-intersecting": (json.dumps({"points": [[0, 0], [10, 10], [10, 0], [0, 10]]}), "self-intersecting"),
    "zero area": (json.dumps({"points": [[0, 0], [1, 0], [2, 0]]}), "zero area"),
    "NaN": ('{"points": [[0, 0], [10, 0], [NaN, 10]]}', "non-finite"),
    "strings": (json.dumps({"points": [["a", "b"], [1, 0], [0, 1]]}), "list of [x, y] pairs"),
}


@pytest.mark.parametrize("case", list(BAD_INPUTS))
def test_bad_input_exits_2_with_one_line_and_writes_nothing(
    case: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text, expected = BAD_INPUTS[case]
    shape = tmp_path / "bad.json"
    shape.write_text(text)
    plot = tmp_path / "plot.png"
    assert main(["cage", str(shape), "--plot", str(plot), "--json"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("cagenet: error: ")
    assert expected in lines[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.json"]


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["cage", "missing.json"], "cannot read missing.json"),
        (["cage", "{ex}", "--grid", "81", "81"], "--grid"),
        (["cage", "{ex}", "--grid", "81", "81", "181"], "even theta count"),
        (["cage", "{ex}", "--pin-radius", "-1"], "--pin-radius"),
        (["cage", "{ex}", "--plot", "/no/such/dir/p.png"], "does not exist"),
        (["cage", "{ex}", "--method", "guessed"], "--method"),
        (["cage", "{ex}", "--grid", "2001", "2001", "2000"], "limit of"),
        (["cage", "{ex}", "--grid", "99999999999999999999", "5", "8"], "limit of"),
        (["cage", "{ex}", "--pin-radius", "1e308"], "pin_radius"),
        (["cage", "{ex}", "--clearance", "1e308"], "clearance"),
    ],
)
def test_bad_arguments(argv: list[str], expected: str, capsys: pytest.CaptureFixture[str]) -> None:
    argv = [a.replace("{ex}", str(EXAMPLES / "square.json")) for a in argv]
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own errors exit from inside
        code = int(exc.code or 0)
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and expected in err[0]


def test_console_script_is_installed(tmp_path: Path) -> None:
    exe = shutil.which("cagenet") or str(Path(sys.executable).parent / "cagenet")
    out = subprocess.run(
        [exe, "cage", str(EXAMPLES / "mug_top.json"), "--json"],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    assert json.loads(out.stdout)["caging_set"]["analytic"]["status"] == "caged"


# --- images --------------------------------------------------------------------------------------------


def photo(tmp_path: Path, name: str = "object.png", ext: str = ".png") -> Path:
    """A dark L-shaped part on a lit background, 640 x 480."""
    import cv2
    import numpy as np

    yy, xx = np.mgrid[0:480, 0:640]
    rgb = np.stack([210 - 25 * xx / 640, 205 - 15 * yy / 480, 195 + 0 * xx], axis=-1).astype(np.uint8)
    part = np.array([[220, 140], [400, 140], [400, 200], [290, 200], [290, 330], [220, 330]], np.int32)
    cv2.fillPoly(rgb, [part], (40, 50, 70))
    path = tmp_path / name
    _, buf = cv2.imencode(ext, cv2.GaussianBlur(rgb, (0, 0), 1.0)[:, :, ::-1])
    path.write_bytes(bytes(buf))
    return path


def test_segment_json_has_the_contract_keys(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    plot = tmp_path / "overlay.png"
    path = photo(tmp_path, "part.jpg", ".jpg")  # by content: a JPEG
    assert main(["segment", str(path), "--mm-per-px", "0.5", "--json", "--plot", str(plot)]) == 0
    doc = json.loads(capsys.readouterr().out)
    keys = {
        "polygon_mm",
        "contour_px",
        "area_px",
        "area_mm2",
        "area_fraction",
        "image_size",
        "bbox_px",
        "centroid_px",
        "alpha_rad",
        "timings_ms",
    }
    assert keys <= set(doc)
    true_area = 180 * 60 + 70 * 130  # px, the L's two bars
    assert doc["area_px"] == pytest.approx(true_area, rel=0.03)
    assert doc["area_mm2"] == pytest.approx(doc["area_px"] * 0.25, rel=1e-6)
    assert doc["image_size"] == [640, 480]
    assert doc["bbox_px"][:2] == pytest.approx([220, 140], abs=2)
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cage_accepts_an_image(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = photo(tmp_path)
    assert main(["cage", str(path), "--mm-per-px", "0.25", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["caging_set"]["analytic"]["status"] == "caged"
    assert doc["object"]["image"]["image_size"] == [640, 480]
    assert {"image_decode", "image_segment", "image_contour", "pins"} <= set(doc["timings_ms"])
    pc = doc["pin_configurations"][0]
    # the pins in image px are the pins in mm scaled and flipped: x = u s, y = -v s
    for (u, v), (x, y) in zip(pc["pins_image_px"]["contact"], pc["pins_input_mm"]["contact"], strict=True):
        assert (u * 0.25, -v * 0.25) == pytest.approx((x, y), abs=1e-3)


@pytest.mark.parametrize(
    ("content", "expected"),
    [
        (b"", "not JSON"),
        (b"hello, this is not a png\n", "not JSON"),
        (b"\x89PNG\r\n\x1a\n" + b"\x00" * 10, "truncated or corrupt PNG"),
        (b"GIF89a" + b"\x00" * 20, "corrupt GIF"),
    ],
)
def test_bad_images_exit_2(
    tmp_path: Path, content: bytes, expected: str, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "object.png"  # the name says PNG; the content decides
    path.write_bytes(content)
    assert main(["segment", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "cagenet: error:" in err[0]
    assert main(["cage", str(path), "--mm-per-px", "1"]) == 2
    assert expected in capsys.readouterr().err


def test_segment_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = photo(tmp_path)
    assert main(["segment", str(path), "--roi", "300", "100", "200", "200"]) == 2  # cuts the part
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "region of interest border" in err[0]
    assert main(["segment", str(path), "--mm-per-px", "0"]) == 2


def test_cage_verify_physics_reports_the_simulation(capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("pymunk", reason="pymunk (the physics extra) is not installed")
    argv = ["cage", str(EXAMPLES / "square.json"), "--grid", "41", "41", "90", "--verify", "physics"]
    assert main([*argv, "--verify-samples", "5"]) == 0
    out = capsys.readouterr().out
    assert "physics (contact start, pymunk): suggested starts all end at X0" in out
    assert "of 5 starts inside the section end at X0" in out


def test_serve_passes_its_settings_and_a_bounded_malloc_to_the_workers(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    import shutil

    import uvicorn

    from app.api.threads import THREAD_VARIABLES, available_cores, thread_budget
    from app.cli import serve

    store = tmp_path / "model_store"
    shutil.copytree(EXAMPLES.parents[1] / "model_store", store)
    seen: dict[str, object] = {}
    # serve writes these for its workers: recorded now, so the test leaves the environment as it found it
    written = ("MALLOC_ARENA_MAX", "MALLOC_MMAP_THRESHOLD_", "CAGENET_MATCH_THREADS", *THREAD_VARIABLES)
    for variable in (*written, "CAGENET_STORE", "CAGENET_WORKERS", "CAGENET_PORT", "CAGENET_HOST"):
        # set first: monkeypatch records nothing for deleting a variable that is absent, and would then
        # leave what serve writes in the environment of every later test
        monkeypatch.setenv(variable, "")
        monkeypatch.delenv(variable)
    monkeypatch.setattr(uvicorn, "run", lambda app, **kw: seen.update(kw, app=app, how="run"))
    # several workers run under serve's own supervisor (it closes the socket when they stop)
    monkeypatch.setattr(serve, "_supervise", lambda config: seen.update(config=config, how="supervise"))
    assert main(["serve", "--port", "0", "--workers", "2", "--store", str(store)]) == 0
    config = seen["config"]
    assert seen["how"] == "supervise"
    assert config.app == "app.api:create_app" and config.factory is True and config.workers == 2  # type: ignore[attr-defined]
    assert os.environ["CAGENET_STORE"] == str(store) and os.environ["CAGENET_WORKERS"] == "2"
    assert os.environ["MALLOC_ARENA_MAX"] == "2", "thread arenas would bloat each worker's RSS"
    assert "MALLOC_MMAP_THRESHOLD_" not in os.environ, "each worker sets its own (keep_freed_heap)"
    assert os.environ["NUMBA_NUM_THREADS"] == str(thread_budget(2, available_cores()))
    seen.clear()
    assert main(["serve", "--port", "0", "--workers", "1", "--store", str(store)]) == 0
    assert seen.get("how") == "run" and seen["app"] == "app.api:create_app" and seen["workers"] == 1


def test_serve_refuses_a_busy_port_in_one_line(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import socket

    for variable in ("MALLOC_ARENA_MAX", "CAGENET_STORE", "CAGENET_WORKERS", "CAGENET_PORT", "CAGENET_HOST"):
        monkeypatch.delenv(variable, raising=False)
    (tmp_path / "store" / "versions").mkdir(parents=True)
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert main(["serve", "--port", str(port), "--store", str(tmp_path / "store")]) == 2
    err = capsys.readouterr().err.strip()
    hint = "pick another with --port (or CAGENET_PORT)"
    assert err == f"cagenet: error: service port {port} on 127.0.0.1 is in use: {hint}"
