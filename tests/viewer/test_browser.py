"""The views in a real headless Chromium (Debian's, never a downloaded one): the /view page from a real
`cagenet serve --viewer` process and the live `cagenet viewer`, each screenshotted and checked for
something drawn and for the pins' colour. Screenshots stay in tmp_path and in $CAGENET_ARTEFACTS."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import cv2
import httpx
import numpy as np
import pytest

from app.pipeline import CageOutcome
from app.viewer.scene import PIN_COLOUR
from tests.browser import CHROMIUM, CHROMIUM_ARGS, WEBGL_ARGS
from tests.live import cli_environment, start_cli
from tests.viewer.conftest import L_CONNECTOR, REPO, port_is_free

START_TIMEOUT_S = 40.0
RENDER_TIMEOUT_S = 30.0
MIN_PIN_PIXELS = 40
# swiftshader renders every pixel on the CPU: a smaller window keeps each screenshot to about a second
VIEWPORT = {"width": 960, "height": 540}

pytestmark = pytest.mark.skipif(not CHROMIUM.exists(), reason=f"no Chromium at {CHROMIUM} (Debian package)")


@pytest.fixture(scope="module")
def browser(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    sync_api = pytest.importorskip("playwright.sync_api", reason="the playwright package is not installed")
    with sync_api.sync_playwright() as playwright:
        context = playwright.chromium.launch_persistent_context(
            str(tmp_path_factory.mktemp("chromium-profile")),  # a fresh profile
            executable_path=str(CHROMIUM),
            args=[*CHROMIUM_ARGS, *WEBGL_ARGS],
            headless=True,
            viewport=VIEWPORT,
        )
        try:
            yield context
        finally:
            context.close()


def pin_pixels(rgb: np.ndarray) -> int:
    """Pixels of the pins' magenta, lit or shaded: red high, green low, blue between (nothing else in
    the scene, nor viser's panel, has that hue)."""
    r, g, b = (rgb[..., i].astype(np.int32) for i in range(3))
    pr, _, pb = PIN_COLOUR
    magenta = (r > 110) & (g * 100 < 45 * r) & (b * 100 > 35 * r) & (b * 100 < 95 * r)
    assert pb < pr  # the test's idea of the colour matches the scene's
    return int(np.count_nonzero(magenta))


def keep(path: Path) -> None:
    folder = os.environ.get("CAGENET_ARTEFACTS")
    if folder:
        target = Path(folder) / "viewer"
        target.mkdir(parents=True, exist_ok=True)
        shutil.copy2(path, target / path.name)


def screenshot_of_pins(browser: Any, url: str, path: Path) -> np.ndarray:
    """Load ``url``, wait for the canvas and for the pins to be drawn, keep the screenshot."""
    page = browser.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda error: errors.append(str(error)))
    try:
        page.goto(url, wait_until="load", timeout=int(START_TIMEOUT_S * 1000))
        page.wait_for_selector("canvas", timeout=int(RENDER_TIMEOUT_S * 1000))
        deadline = time.monotonic() + RENDER_TIMEOUT_S
        while True:  # the client fades the scene in; swiftshader takes its time
            page.screenshot(path=str(path))
            rgb: np.ndarray = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)
            if (pin_pixels(rgb) >= MIN_PIN_PIXELS and rgb.std() > 10) or time.monotonic() > deadline:
                break
            time.sleep(0.3)
    finally:
        page.close()
        keep(path)
    assert not errors, errors
    return rgb


def assert_drawn(rgb: np.ndarray) -> None:
    assert rgb.shape[:2] == (VIEWPORT["height"], VIEWPORT["width"])
    assert rgb.std() > 10, "blank screenshot"
    colours = np.unique(rgb.reshape(-1, 3)[::7], axis=0)
    assert len(colours) > 200, f"only {len(colours)} colours: nothing much drawn"
    assert pin_pixels(rgb) >= MIN_PIN_PIXELS, f"the pins' colour is missing ({pin_pixels(rgb)} px)"


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port: int = probe.getsockname()[1]
        return port


def _wait_for_port(process: subprocess.Popen[bytes], port: int, log: Path) -> None:
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        assert process.poll() is None, f"exited {process.returncode}:\n{log.read_text()[-3000:]}"
        if not port_is_free(port):
            return
        time.sleep(0.1)
    pytest.fail(f"nothing listens on {port} after {START_TIMEOUT_S} s:\n{log.read_text()[-3000:]}")


@contextmanager
def cagenet(args: list[str], env: dict[str, str], log: Path) -> Iterator[subprocess.Popen[bytes]]:
    process = start_cli(args, env, log)
    try:
        yield process
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait(5)


def _stop(process: subprocess.Popen[bytes], sig: int, log: Path) -> None:
    process.send_signal(sig)
    try:
        code = process.wait(20)
    except subprocess.TimeoutExpired:
        pytest.fail(f"did not stop on signal {sig}:\n{log.read_text()[-3000:]}")
    assert code == 0, f"exit {code} on signal {sig}:\n{log.read_text()[-3000:]}"


def test_view_page_from_a_serving_process_renders_the_pins(browser: Any, tmp_path: Path) -> None:
    store = tmp_path / "model_store"
    shutil.copytree(REPO / "model_store", store, ignore=shutil.ignore_patterns("store.lock", ".results"))
    api_port, viewer_port = _free_port(), _free_port()
    env = cli_environment(CAGENET_RESULTS_DIR=str(tmp_path / "results"), CAGENET_VIEWER_PORT=str(viewer_port))
    log = tmp_path / "serve.log"
    args = ["serve", "--port", str(api_port), "--store", str(store), "--viewer", "--log-level", "warning"]
    with cagenet(args, env, log) as process:
        _wait_for_port(process, api_port, log)
        base = f"http://127.0.0.1:{api_port}"
        with httpx.Client(base_url=base, timeout=60) as client:
            response = client.post("/v1/cages", json={"polygon_mm": L_CONNECTOR, "method": "analytic"})
            assert response.status_code == 200, response.text
            view = response.json()["links"]["view"]
            page = client.get(view)
            assert page.status_code == 200 and "__VISER_EMBED_DATA__" in page.text
            # the viewer runs in the same process, on its own port
            assert client.get(f"http://127.0.0.1:{viewer_port}/").status_code == 200
        rgb = screenshot_of_pins(browser, base + view, tmp_path / "view_page.png")
        assert_drawn(rgb)
        _stop(process, signal.SIGTERM, log)
    assert port_is_free(api_port) and port_is_free(viewer_port)


def test_live_viewer_renders_the_latest_result(browser: Any, tmp_path: Path, l_outcome: CageOutcome) -> None:
    results = tmp_path / "results"
    results.mkdir()
    doc = dict(l_outcome.document, id="c" * 32)
    (results / f"{'c' * 32}.json").write_text(json.dumps(doc))
    port = _free_port()
    log = tmp_path / "viewer.log"
    env = cli_environment(CAGENET_RESULTS_DIR=str(results))
    with cagenet(["viewer", "--port", str(port), "--store", str(tmp_path / "none")], env, log) as process:
        _wait_for_port(process, port, log)
        rgb = screenshot_of_pins(browser, f"http://127.0.0.1:{port}/", tmp_path / "live_viewer.png")
        assert_drawn(rgb)
        _stop(process, signal.SIGINT, log)
    assert port_is_free(port)
    assert "stopped" in log.read_text()
