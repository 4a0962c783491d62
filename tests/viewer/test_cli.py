"""`cagenet viewer` and `cagenet serve --viewer`: what they refuse, in one line with exit 2."""

from __future__ import annotations

import shutil
import signal
import socket
from pathlib import Path

import pytest

from app.cli import main
from tests.viewer.conftest import REPO


def _one_line_error(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("cagenet: error: ")
    return lines[0]


def test_a_busy_viewer_port_is_a_one_line_error(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    before = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        port = holder.getsockname()[1]
        code = main(["viewer", "--port", str(port), "--store", str(tmp_path / "none")])
    assert code == 2
    line = _one_line_error(capsys)
    assert f"port {port}" in line and "in use" in line
    # the signal handlers it installed are gone again
    assert {sig: signal.getsignal(sig) for sig in before} == before


def test_api_must_be_a_url(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["viewer", "--port", "0", "--api", "localhost:8000"]) == 2
    assert "--api must be an http(s) URL" in _one_line_error(capsys)


def test_serve_refuses_the_viewer_with_several_workers(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    for name in ("CAGENET_HOST", "CAGENET_PORT", "CAGENET_WORKERS", "CAGENET_STORE"):
        # serve writes its flags there for the workers: set-then-delete makes monkeypatch undo that
        monkeypatch.setenv(name, "")
        monkeypatch.delenv(name)
    store = tmp_path / "model_store"
    shutil.copytree(REPO / "model_store", store, ignore=shutil.ignore_patterns("store.lock", ".results"))
    code = main(["serve", "--viewer", "--workers", "2", "--port", "0", "--store", str(store)])
    assert code == 2
    assert "--workers 1" in _one_line_error(capsys)


def test_viewer_is_a_subcommand(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["viewer", "--help"]) == 0
    out = capsys.readouterr().out
    for flag in ("--host", "--port", "--store", "--api"):
        assert flag in out


def test_the_viewer_component_never_loads_the_service() -> None:
    import subprocess
    import sys

    code = (
        "import sys, app.viewer, app.viewer.live, app.viewer.scene, app.viewer.static\n"
        "print(','.join(sorted(m for m in sys.modules if m == 'app.api' or m.startswith('app.api.'))))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=REPO)
    assert out.stdout.strip() == ""
