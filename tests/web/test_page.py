"""The web page (static/) in a real headless Chromium against a real uvicorn process.

Drives Debian's /usr/bin/chromium through playwright (never a downloaded browser): upload an image,
wait for the result, and check that what the page shows is what the API answered.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from decimal import ROUND_HALF_UP, Decimal
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from tests.browser import CHROMIUM, CHROMIUM_ARGS

if not CHROMIUM.is_file():
    pytest.skip(
        f"the web page's test drives Debian's Chromium and {CHROMIUM} is missing", allow_module_level=True
    )
try:
    from playwright.sync_api import (
        BrowserContext,
        FilePayload,
        Page,
        Playwright,
        ViewportSize,
        sync_playwright,
    )
except ImportError:
    pytest.skip("the web page's test needs the playwright Python package", allow_module_level=True)

REPO = Path(__file__).resolve().parents[2]
HORSE = REPO.parent / "shared" / "data" / "skimage" / "horse.png"
MUG = REPO / "app" / "examples" / "mug_top.json"
VIEWPORT: ViewportSize = {"width": 1280, "height": 800}
READY_SECONDS = 60.0
VIEWER_URL = "http://127.0.0.1:9/live-viewer"  # only linked, never opened
RESULT_MS = 90_000  # the first caging set of a fresh process may compile kernels


# ---------------------------------------------------------------------------- the service


@dataclass
class Service:
    base: str
    log: Path


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _stop(process: subprocess.Popen[bytes]) -> None:
    """Stop the server's own process group (uvicorn and anything it started), then reap it."""
    for sig, wait in ((signal.SIGTERM, 10), (signal.SIGKILL, 10)):
        try:
            os.killpg(process.pid, sig)
        except ProcessLookupError:
            break
        try:
            process.wait(timeout=wait)
            break
        except subprocess.TimeoutExpired:
            continue
    if process.poll() is None:
        process.wait(timeout=10)


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Service]:
    """uvicorn on a free loopback port over a copy of the shipped model store; always stopped."""
    root = tmp_path_factory.mktemp("service")
    store = root / "model_store"
    shutil.copytree(REPO / "model_store", store, ignore=shutil.ignore_patterns(".results", "objects"))
    port = _free_port()
    env = {
        **os.environ,
        "CAGENET_STORE": str(store),
        "CAGENET_RESULTS_DIR": str(root / "results"),
        "CAGENET_OBJECTS_DIR": str(root / "objects"),
        "MPLCONFIGDIR": str(root / "matplotlib"),
        "CAGENET_VIEWER_URL": VIEWER_URL,
    }
    env.pop("CAGENET_API_TOKEN", None)
    log = root / "uvicorn.log"
    command = [sys.executable, "-m", "uvicorn", "app.api:create_app", "--factory"]
    command += ["--host", "127.0.0.1", "--port", str(port), "--log-level", "warning"]
    with log.open("wb") as out:
        process = subprocess.Popen(
            command, cwd=REPO, env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True
        )
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + READY_SECONDS
        while True:
            if process.poll() is not None:
                pytest.fail(f"uvicorn exited with {process.returncode}:\n{log.read_text()[-3000:]}")
            try:
                if httpx.get(f"{base}/readyz", timeout=2).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline:
                pytest.fail(f"/readyz not ready after {READY_SECONDS:.0f} s:\n{log.read_text()[-3000:]}")
            time.sleep(0.2)
        yield Service(base, log)
    finally:
        _stop(process)


# ---------------------------------------------------------------------------- the browser


@pytest.fixture(scope="module")
def playwright() -> Iterator[Playwright]:
    with sync_playwright() as p:
        yield p


@pytest.fixture(scope="module")
def context(playwright: Playwright, tmp_path_factory: pytest.TempPathFactory) -> Iterator[BrowserContext]:
    """A fresh, empty profile: nothing cached, no extensions; the tab checks nothing leaves loopback."""
    profile = tmp_path_factory.mktemp("chromium") / "profile"
    ctx = playwright.chromium.launch_persistent_context(
        profile,
        executable_path=str(CHROMIUM),
        args=CHROMIUM_ARGS,
        headless=True,
        viewport=VIEWPORT,
        device_scale_factor=1,
    )
    try:
        yield ctx
    finally:
        ctx.close()


@dataclass
class Tab:
    page: Page
    requests: list[str] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)


@pytest.fixture
def tab(context: BrowserContext, service: Service) -> Iterator[Tab]:
    page = context.new_page()
    t = Tab(page)
    page.on("request", lambda r: t.requests.append(r.url))
    page.on("pageerror", lambda e: t.errors.append(str(e)))
    page.set_default_timeout(RESULT_MS)
    try:
        page.goto(f"{service.base}/")
        page.locator("body[data-ready]").wait_for(state="attached")
        yield t
        assert not t.errors, f"JavaScript errors on the page: {t.errors}"
        outside = [u for u in t.requests if not u.startswith((service.base, "data:", "blob:"))]
        assert not outside, f"the page reached outside the service: {outside}"
    finally:
        page.close()


# ---------------------------------------------------------------------------- helpers


def _artefact(page: Page, tmp_path: Path, name: str) -> Path:
    """Full-page screenshot into tmp_path and, when CAGENET_ARTEFACTS is set, into that folder."""
    path = tmp_path / name
    page.screenshot(path=str(path), full_page=True)
    folder = os.environ.get("CAGENET_ARTEFACTS")
    if folder:
        Path(folder).mkdir(parents=True, exist_ok=True)
        shutil.copy(path, Path(folder) / name)
    return path


def _fixed(value: float, digits: int) -> str:
    """JavaScript's Number.prototype.toFixed: exact binary value, ties away from zero."""
    if value == 0:
        value = 0.0  # (-0).toFixed gives "0.00"
    quantum = Decimal(1).scaleb(-digits)
    return str(Decimal(value).quantize(quantum, rounding=ROUND_HALF_UP))


def _mm(v: float) -> str:
    return f"{_fixed(v, 2)} mm"


def _deg(rad: float) -> str:
    return f"{_fixed(rad * 180 / math.pi, 1)}°"


def rendered_shape() -> bytes:
    """A dark asymmetric 'T' with a rounded end on a light, slightly noisy background (PNG)."""
    import cv2

    rng = np.random.default_rng(6)
    image = np.clip(rng.normal(225, 4, (260, 340, 3)), 0, 255).astype(np.uint8)
    bar = np.array([[60, 70], [280, 70], [280, 110], [60, 110]], np.int32)
    stem = np.array([[140, 110], [185, 110], [185, 210], [140, 210]], np.int32)
    cv2.fillPoly(image, [bar, stem], (40, 45, 60))
    cv2.circle(image, (280, 90), 30, (40, 45, 60), -1)
    ok, png = cv2.imencode(".png", image)
    assert ok
    return bytes(png.tobytes())


def _text(page: Page, field_name: str) -> str:
    return page.locator(f'[data-field="{field_name}"]').first.inner_text().strip()


def _upload(tab: Tab, name: str, data: bytes, mime: str, **fields: str) -> dict[str, Any]:
    """Choose a file, fill the form, press the button; the JSON body the API answered."""
    page = tab.page
    payload: FilePayload = {"name": name, "mimeType": mime, "buffer": data}
    page.set_input_files("#file", files=[payload])
    for key, value in fields.items():
        if page.locator(f"#{key}").evaluate("e => e.tagName") == "SELECT":
            page.select_option(f"#{key}", value)
        else:
            page.fill(f"#{key}", value)
    with page.expect_response(
        lambda r: r.url.endswith("/v1/cages") and r.request.method == "POST", timeout=RESULT_MS
    ) as answer:
        page.click("#submit")
    body: dict[str, Any] = answer.value.json()
    return body


def _painted(page: Page) -> dict[str, int]:
    """Pixels of the overlay canvas: not background, outline blue, stable-pin orange."""
    counts: dict[str, int] = page.evaluate(
        """() => {
          const c = document.getElementById('overlay');
          const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
          const near = (i, r, g, b) =>
            Math.abs(d[i] - r) + Math.abs(d[i + 1] - g) + Math.abs(d[i + 2] - b) < 40;
          let drawn = 0, outline = 0, stable = 0;
          for (let i = 0; i < d.length; i += 4) {
            if (!near(i, 0xf4, 0xf5, 0xf7)) drawn++;
            if (near(i, 0x15, 0x65, 0xc0)) outline++;
            if (near(i, 0xef, 0x6c, 0x00)) stable++;
          }
          return { drawn, outline, stable, total: d.length / 4 };
        }"""
    )
    return counts


def _check_numbers(page: Page, doc: dict[str, Any]) -> None:
    """Every key number on the page is the one in the result document."""
    sets = doc["caging_set"]
    for name in ("analytic", "learned"):
        s = sets.get(name)
        if s is None:
            assert _text(page, f"{name}.status") == "not computed"
            continue
        assert _text(page, f"{name}.status").startswith("caged" if s["status"] == "caged" else "no cage")
        if s["status"] != "caged":
            continue
        x0 = s["stable_config"]
        assert _text(page, f"{name}.x_mm") == _mm(x0["x_mm"])
        assert _text(page, f"{name}.y_mm") == _mm(x0["y_mm"])
        assert _text(page, f"{name}.theta") == _deg(x0["theta_rad"])
        assert _text(page, f"{name}.area") == f"{_fixed(s['area'], 2)} mm·rad"
        value = page.locator(f'[data-field="{name}.x_mm"]').get_attribute("data-value")
        assert value is not None and float(value) == x0["x_mm"]
    if doc.get("agreement"):
        assert _text(page, "agreement.iou").startswith(_fixed(doc["agreement"]["iou"], 2))
    if doc.get("model_version"):
        assert _text(page, "model_version") == doc["model_version"]
    assert _text(page, "timings.total") == f"{_fixed(doc['timings_ms']['total'], 0)} ms"
    banner = page.locator("#banner").inner_text()
    main = sets.get("analytic") or sets["learned"]
    assert ("Caged" if main["status"] == "caged" else "No cage") in banner
    if main["status"] == "caged":
        assert _mm(main["stable_config"]["x_mm"]) in banner
    for pc in doc["pin_configurations"]:
        if pc["kind"] in ("stable", "tolerant"):
            expected = f"{_mm(pc['config']['x_mm'])}, {_deg(pc['config']['theta_rad'])}"
            assert _text(page, f"{pc['kind']}.config") == expected
    shown = page.locator("#similar li .sim-view").all_inner_texts()
    top = (doc.get("similarities") or {}).get("top") or []
    assert shown == [s["view"] for s in top]
    if top:
        scores = page.locator("#similar li .sim-score").all_inner_texts()
        assert scores == [_fixed(s["score"], 3) for s in top]


# ---------------------------------------------------------------------------- tests


IMAGES = [
    pytest.param("shape.png", 0.25, id="rendered-shape"),
    pytest.param("horse.png", 0.2, id="skimage-horse"),
]


@pytest.mark.parametrize(("name", "mm_per_px"), IMAGES)
def test_image_result_is_shown_as_the_api_answered(
    tab: Tab, service: Service, tmp_path: Path, name: str, mm_per_px: float
) -> None:
    if name == "horse.png":
        if not HORSE.is_file():
            pytest.skip(f"{HORSE} is not here (the shared scikit-image samples)")
        data = HORSE.read_bytes()
    else:
        data = rendered_shape()
    page = tab.page
    doc = _upload(tab, name, data, "image/png", mm_per_px=str(mm_per_px), method="both")
    assert doc["caging_set"]["analytic"]["status"] == "caged", doc["caging_set"]["analytic"].get("reason")
    page.locator("#banner").wait_for(state="visible")
    assert page.locator("#problem").is_hidden()

    # the caging-set plot is the API's PNG, and it loaded
    assert page.locator("#plot").get_attribute("src") == doc["links"]["plot"]
    page.wait_for_function(
        "() => { const i = document.getElementById('plot'); return i.complete && i.naturalWidth > 0; }"
    )

    _check_numbers(page, doc)

    # the same request straight to the API gives the same caging set (the page sent what we filled)
    fields = {"mm_per_px": str(mm_per_px), "method": "both"}
    again = httpx.post(
        f"{service.base}/v1/cages", files={"image": (name, data, "image/png")}, data=fields, timeout=60
    )
    assert again.status_code == 200, again.text
    direct = again.json()
    for method in ("analytic", "learned"):
        ours, theirs = direct["caging_set"][method], doc["caging_set"][method]
        assert theirs["stable_config"] == pytest.approx(ours["stable_config"], rel=1e-6, abs=1e-9)
        assert theirs["area"] == pytest.approx(ours["area"], rel=1e-6, abs=1e-9)
    assert direct["object"]["image"]["contour_px"] == doc["object"]["image"]["contour_px"]
    assert [p["pins_image_px"] for p in direct["pin_configurations"]] == [
        p["pins_image_px"] for p in doc["pin_configurations"]
    ]

    # the photo, its outline and the pins are drawn
    assert {p["kind"] for p in doc["pin_configurations"]} >= {"stable", "tolerant"}
    painted = _painted(page)
    assert painted["drawn"] > 0.1 * painted["total"], painted
    assert painted["outline"] > 200, painted
    assert painted["stable"] > 40, painted

    # links to the 3-D view and the result
    assert page.locator('#links a[data-link="view"]').get_attribute("href") == doc["links"]["view"]
    assert page.locator('#links a[data-link="self"]').get_attribute("href") == doc["links"]["self"]
    assert page.locator('#links a[data-link="viewer"]').get_attribute("href") == VIEWER_URL
    assert page.locator("#viewer-link").get_attribute("href") == VIEWER_URL

    shot = _artefact(page, tmp_path, f"page-{Path(name).stem}.png")
    assert shot.stat().st_size > 10_000


def test_polygon_file_is_caged_and_drawn(tab: Tab, tmp_path: Path) -> None:
    page = tab.page
    doc = _upload(tab, MUG.name, MUG.read_bytes(), "application/json", method="analytic")
    assert "image" not in doc["object"]
    page.locator("#banner").wait_for(state="visible")
    assert page.locator("#mm_per_px").is_disabled()
    _check_numbers(page, doc)
    page.wait_for_function(
        "() => { const i = document.getElementById('plot'); return i.complete && i.naturalWidth > 0; }"
    )
    painted = _painted(page)
    assert painted["outline"] > 200 and painted["stable"] > 40, painted
    _artefact(page, tmp_path, "page-polygon.png")


def test_problem_is_shown_with_its_detail(tab: Tab, service: Service, tmp_path: Path) -> None:
    page = tab.page
    data = b"this is a text file, not a picture\n"
    problem = _upload(tab, "not-an-image.png", data, "image/png", mm_per_px="0.2")
    assert problem["status"] == 415, problem
    box = page.locator("#problem")
    box.wait_for(state="visible")
    assert page.locator("#problem-title").inner_text() == problem["title"]
    assert page.locator("#problem-detail").inner_text() == problem["detail"]
    assert "415" in page.locator("#problem-meta").inner_text()
    assert page.locator("#problem").get_attribute("role") == "alert"
    assert page.locator("#banner").is_hidden() and page.locator("#plot-card").is_hidden()
    direct = httpx.post(
        f"{service.base}/v1/cages",
        files={"image": ("not-an-image.png", data, "image/png")},
        data={"mm_per_px": "0.2"},
        timeout=30,
    )
    assert direct.headers["content-type"].startswith("application/problem+json")
    assert direct.json()["detail"] == problem["detail"]
    _artefact(page, tmp_path, "page-problem.png")


def test_parameter_out_of_range_is_a_problem_too(tab: Tab) -> None:
    page = tab.page
    problem = _upload(tab, "shape.png", rendered_shape(), "image/png", mm_per_px="-1")
    assert problem["status"] == 422, problem
    page.locator("#problem").wait_for(state="visible")
    assert page.locator("#problem-detail").inner_text() == problem["detail"]
    assert "mm_per_px" in page.locator("#problem-errors").inner_text()


def test_page_names_its_controls(tab: Tab) -> None:
    """Every form control has a label a screen reader announces."""
    page = tab.page
    unlabelled: list[str] = page.evaluate(
        """() => [...document.querySelectorAll('input, select, button')]
             .filter(e => !(e.labels && e.labels.length) && !e.getAttribute('aria-label')
                          && !e.textContent.trim())
             .map(e => e.id || e.outerHTML.slice(0, 60))"""
    )
    assert unlabelled == []
    assert page.locator("canvas#overlay").get_attribute("role") == "img"
    info = json.loads(page.evaluate("() => JSON.stringify(window.cagenet.info)"))
    assert info["api_version"] == "1"
