"""End to end: `cagenet serve` in its own process on a loopback port, driven through app.client.

Each server runs over a private copy of the shipped model store, in its own process group, and is
killed (the whole group, workers included) when its fixture ends, whatever the test did. Results
served over HTTP are compared with the core called directly on the same request
(``app.pipeline.run_cage``): same silhouette, same caging-set status, the stable configuration within
1e-6 and the same pin configurations.
"""

from __future__ import annotations

import asyncio
import json
import os
import struct
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.client import (
    AsyncCagenetClient,
    CagenetAPIError,
    CagenetClient,
    CagenetClientError,
    CagenetConnectionError,
)
from app.errors import SeveralObjectsError
from app.pipeline import CageRequest, Method, run_cage
from tests.live import (
    LiveServer,
    clients_on_two_workers,
    free_port,
    live_server,
    on_the_same_worker,
    requests_served,
)

ROOT = Path(__file__).resolve().parents[2]
SHARED = ROOT / ".." / "shared" / "data"
MUG = json.loads((ROOT / "app" / "examples" / "mug_top.json").read_text())["points"]
SQUARE = [[0.0, 0.0], [40.0, 0.0], [40.0, 40.0], [0.0, 40.0]]
SHIPPED = "v0001"
TOKEN = "e2e-token-42"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


# ---------------------------------------------------------------------------------------------------
# the live server


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    with live_server(tmp_path_factory.mktemp("live")) as server:
        yield server


@pytest.fixture
def client(live: LiveServer) -> Iterator[CagenetClient]:
    with live.client() as c:
        yield c


# ---------------------------------------------------------------------------------------------------
# the core, called directly


def core_document(store: Path, **request: Any) -> dict[str, Any]:
    from app.store import ModelStore
    from app.training import load_predictor

    models = ModelStore(store)
    doc: dict[str, Any] = run_cage(
        CageRequest(**request), lambda version: (load_predictor(models, version), 0.0)
    ).document
    return doc


def _close(got: Any, want: Any, what: str) -> None:
    if want is None:
        assert got is None, what
    else:
        np.testing.assert_allclose(
            np.asarray(got, float), np.asarray(want, float), rtol=0, atol=1e-6, err_msg=what
        )


def assert_same_result(served: dict[str, Any], core: dict[str, Any]) -> None:
    """What a robot acts on is the same over HTTP as from the core."""
    assert served["method"] == core["method"]
    assert served["model_version"] == core.get("model_version")
    _close(served["object"]["polygon_mm"], core["object"]["polygon_mm"], "polygon_mm")
    if "image" in core["object"]:
        _close(served["object"]["image"]["contour_px"], core["object"]["image"]["contour_px"], "contour_px")
    assert served["caging_set"].keys() == core["caging_set"].keys()
    for method, want in core["caging_set"].items():
        got = served["caging_set"][method]
        assert got["status"] == want["status"], method
        assert got["reason"] == want["reason"], method
        if want["stable_config"] is None:
            assert got["stable_config"] is None, method
        else:
            for key in ("x_mm", "y_mm", "theta_rad"):
                _close(got["stable_config"][key], want["stable_config"][key], f"{method} stable_config {key}")
        _close(got["area"], want["area"], f"{method} area")
    assert len(served["pin_configurations"]) == len(core["pin_configurations"])
    for got, want in zip(served["pin_configurations"], core["pin_configurations"], strict=True):
        assert got["kind"] == want["kind"]
        assert got["squeeze"]["outcome"] == want["squeeze"]["outcome"]
        assert got["fits_stroke"] == want["fits_stroke"]
        for key in ("x_mm", "y_mm", "theta_rad"):
            _close(got["config"][key], want["config"][key], f"{got['kind']} config {key}")
        for which in ("contact", "start"):
            _close(got["pins_input_mm"][which], want["pins_input_mm"][which], f"{got['kind']} {which} pins")
    if "agreement" in core:
        _close(served["agreement"]["iou"], core["agreement"]["iou"], "agreement")


@dataclass(frozen=True)
class Rendered:
    name: str
    png: bytes
    mm_per_px: float


@cache
def novel_images() -> tuple[Rendered, ...]:
    """Photo-like PNGs of the built-in novel objects (not in the training set): each object's most
    probable view, and the knife's second (squeezing drives it out: no cage)."""
    from app.knowledge import build_knowledge_base, render_view

    kb = build_knowledge_base("novel", workers=1, progress=False)
    views = [obj.views[0] for obj in kb.objects] + [kb.object("knife").views[1]]
    return tuple(
        Rendered(v.name, render_view(v.polygon_mm, mm_per_px=0.5, angle_rad=0.7 + k, seed=k).png, 0.5)
        for k, v in enumerate(views)
    )


def _png_size(png: bytes) -> tuple[int, int]:
    assert png.startswith(PNG_MAGIC) and png[12:16] == b"IHDR"
    width, height = struct.unpack(">II", png[16:24])
    return width, height


# ---------------------------------------------------------------------------------------------------
# one worker: cages from images and polygons, results, plots


@pytest.mark.slow
@pytest.mark.parametrize("index", range(4))
def test_novel_object_images_match_the_core(live: LiveServer, client: CagenetClient, index: int) -> None:
    image = novel_images()[index]
    served = client.cage_image(image.png, mm_per_px=image.mm_per_px, method="both", model_version=SHIPPED)
    core = core_document(
        live.store, method="both", image=image.png, mm_per_px=image.mm_per_px, model_version=SHIPPED
    )
    assert_same_result(served, core)
    assert served["object"]["image"]["mm_per_px"] == image.mm_per_px
    # the knife lying flat (view0) is a borderline cage: caged on its labelled polygon, no cage on
    # this rendering of it; the core says the same either way, which is what is checked above
    expected = {"mouse/view0": "caged", "mug/view0": "caged", "knife/view1": "no_cage"}.get(image.name)
    if expected is not None:
        assert served["caging_set"]["analytic"]["status"] == expected, image.name


def test_a_polygon_matches_the_core(live: LiveServer, client: CagenetClient) -> None:
    served = client.cage_polygon(MUG, method="analytic", pin_radius_mm=1.0)
    assert_same_result(
        served, core_document(live.store, method="analytic", polygon_mm=MUG, pin_radius_mm=1.0)
    )
    assert served["model_version"] is None
    assert served["caging_set"]["analytic"]["status"] == "caged"


def _skimage(name: str) -> bytes:
    path = SHARED / "skimage" / name
    if not path.is_file():
        pytest.skip(f"../shared/data is absent (a fresh clone): the CC0 image {name} is not available")
    return path.read_bytes()


def test_the_horse_silhouette_matches_the_core(live: LiveServer, client: CagenetClient) -> None:
    horse = _skimage("horse.png")
    served = client.cage_image(horse, mm_per_px=0.5, method="both", model_version=SHIPPED)
    assert_same_result(
        served, core_document(live.store, method="both", image=horse, mm_per_px=0.5, model_version=SHIPPED)
    )


@pytest.mark.parametrize("name", ["coins.png", "coffee.png"])
def test_several_objects_are_a_422_naming_them(live: LiveServer, client: CagenetClient, name: str) -> None:
    # coins: 20-odd coins. coffee: the cup, the saucer, the spoon and a corner of the table come out as
    # comparable regions, so it is refused the same way (a region of interest picks one).
    data = _skimage(name)
    with pytest.raises(SeveralObjectsError) as core:
        core_document(live.store, method="both", image=data, mm_per_px=0.5)
    with pytest.raises(CagenetAPIError) as caught:
        client.cage_image(data, mm_per_px=0.5)
    error = caught.value
    assert (error.status, error.slug) == (422, "several-objects")
    assert error.detail == str(core.value)
    assert error.body["count"] == core.value.count >= 2
    assert error.body["bboxes"] == [list(b) for b in core.value.bboxes]


def test_coffee_with_a_region_of_interest_matches_the_core(live: LiveServer, client: CagenetClient) -> None:
    data = _skimage("coffee.png")
    with pytest.raises(CagenetAPIError) as caught:
        client.cage_image(data, mm_per_px=0.5)
    # the candidates: the cup (the highest one clear of the border), the saucer's rim, the spoon, a
    # corner of the table; the cup's box as region of interest gives one object
    boxes: list[tuple[int, int, int, int]] = [tuple(b) for b in caught.value.body["bboxes"]]
    clear = [b for b in boxes if b[0] > 0 and b[1] > 0 and b[0] + b[2] < 600 and b[1] + b[3] < 400]
    roi = min(clear, key=lambda box: box[1])
    served = client.cage_image(data, mm_per_px=0.5, roi=roi, method="analytic")
    assert_same_result(
        served, core_document(live.store, method="analytic", image=data, mm_per_px=0.5, roi=roi)
    )


def test_results_are_kept_and_drawn(client: CagenetClient) -> None:
    doc = client.cage_polygon(MUG, method="both", model_version=SHIPPED)
    assert client.get_cage(doc["id"]) == doc
    assert doc["links"]["self"] == f"/v1/cages/{doc['id']}"
    png = client.plot_png(doc["id"])
    assert min(_png_size(png)) >= 200
    learned = client.cage_polygon(MUG, method="learned")
    with pytest.raises(CagenetAPIError) as no_plot:
        client.plot_png(learned["id"])
    assert no_plot.value.status == 409
    with pytest.raises(CagenetAPIError) as unknown:
        client.get_cage("0" * 32)
    assert (unknown.value.status, unknown.value.slug) == (404, "unknown-result")


def test_system_endpoints(client: CagenetClient, live: LiveServer) -> None:
    assert client.health() == {"status": "ok"}
    assert client.ready()["ready"] is True  # after the warm-up, which live_server waited for
    assert "warm-up failed" not in live.log.read_text(errors="replace")
    info = client.info()
    assert info["api_version"] == "1" and info["auth_required_for_writes"] is False
    assert "cagenet_http_requests_total" in client.metrics()
    with pytest.raises(CagenetAPIError) as unknown:
        client.model("v9999")
    assert (unknown.value.status, unknown.value.slug) == (404, "unknown-model-version")


# ---------------------------------------------------------------------------------------------------
# `cagenet predict` against the live server


def test_predict_command(live: LiveServer, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from app.cli import main

    shape = ROOT / "app" / "examples" / "mug_top.json"
    assert main(["predict", str(shape), "--url", live.url, "--method", "analytic", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert_same_result(doc, core_document(live.store, method="analytic", polygon_mm=MUG))

    image = novel_images()[0]
    (tmp_path / "mouse.png").write_bytes(image.png)
    plot = tmp_path / "plot.png"
    argv = [
        "predict",
        str(tmp_path / "mouse.png"),
        "--url",
        live.url,
        "--mm-per-px",
        "0.5",
        "--plot",
        str(plot),
    ]
    assert main(argv) == 0
    out = capsys.readouterr().out
    # a learned grasp whose pins miss the object is a no_cage with its reason: either line is an answer
    assert "analytic: caged" in out and "\nlearned: " in out and f"{live.url}/v1/cages/" in out
    assert plot.read_bytes().startswith(PNG_MAGIC)

    # the installed command, in its own process
    run = subprocess.run(
        [sys.executable, "-m", "app.cli", "predict", str(shape), "--url", live.url, "--method", "learned"],
        capture_output=True,
        text=True,
        timeout=60,
        env=os.environ | {"OPENBLAS_NUM_THREADS": "1"},
    )
    assert run.returncode == 0, run.stderr
    assert run.stdout.startswith("result ") and "\nlearned: " in run.stdout


def test_predict_errors_are_one_line(
    live: LiveServer, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from app.cli import main

    shape = str(ROOT / "app" / "examples" / "mug_top.json")
    assert main(["predict", shape, "--url", live.url, "--model-version", "v0042"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "404 Unknown model version" in err

    port = free_port()  # nothing listens there
    assert main(["predict", shape, "--url", f"http://127.0.0.1:{port}"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert err.startswith(f"cagenet: error: cannot connect to http://127.0.0.1:{port}")

    (tmp_path / "blank.png").write_bytes(novel_images()[0].png[:100])  # truncated
    assert main(["predict", str(tmp_path / "blank.png"), "--url", live.url]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "400 Image cannot be decoded" in err


# ---------------------------------------------------------------------------------------------------
# models over HTTP (changes the default of this server: after the tests that pin the shipped one)


@pytest.mark.slow
def test_train_promote_and_predict(live: LiveServer, client: CagenetClient) -> None:
    before = client.models()
    assert before["default"] == SHIPPED
    trained = client.train("paper", make_default=True)  # the paper's labels are in the user cache
    version = trained["version"]
    assert version not in {v["version"] for v in before["versions"]}
    assert trained["is_default"] and trained["valid"] and trained["knowledge_base"]["name"] == "paper"
    assert client.promote(version)["is_default"]
    assert client.models()["default"] == version
    assert client.model(version)["metadata"]["knowledge_base"]["name"] == "paper"

    served = client.cage_polygon(MUG, method="learned")
    assert served["model_version"] == version
    assert_same_result(served, core_document(live.store, method="learned", polygon_mm=MUG))
    assert client.ready()["model_version"] == version

    with pytest.raises(CagenetAPIError) as refused:
        client.delete_model(version)
    assert refused.value.status == 409
    client.promote(SHIPPED)
    client.delete_model(version)
    assert version not in {v["version"] for v in client.models()["versions"]}


# ---------------------------------------------------------------------------------------------------
# a token


def test_writes_need_the_token(tmp_path: Path) -> None:
    labels = tmp_path / "labels"  # the uploaded object's labels stay out of the user cache
    with live_server(tmp_path, token=TOKEN, env={"CAGENET_LABEL_CACHE": str(labels)}) as server:
        with server.client() as anonymous:
            assert anonymous.info()["auth_required_for_writes"] is True
            assert anonymous.models()["default"] == SHIPPED  # reads are open
            assert (
                anonymous.cage_polygon(SQUARE, method="analytic")["caging_set"]["analytic"]["status"]
                == "caged"
            )
            with pytest.raises(CagenetAPIError) as missing:
                anonymous.promote(SHIPPED)
            assert (missing.value.status, missing.value.slug) == (401, "unauthorized")
            assert missing.value.headers["www-authenticate"].startswith("Bearer")
        with server.client(token="not-" + TOKEN) as wrong:
            with pytest.raises(CagenetAPIError) as forbidden:
                wrong.promote(SHIPPED)
            assert (forbidden.value.status, forbidden.value.slug) == (403, "forbidden")
            with pytest.raises(CagenetAPIError) as forbidden:
                wrong.add_object_polygons("brick", [SQUARE])
            assert forbidden.value.status == 403
        with server.client(token=TOKEN) as writer:
            assert writer.promote(SHIPPED)["is_default"]
            added = writer.add_object_polygons("brick", [SQUARE], description="a 40 mm square")
            if added["status"] == "labelling":
                writer.wait_for_job(added["job"]["id"], timeout=60)
            assert writer.object("brick")["status"] == "labelled"
            assert [o["name"] for o in writer.objects()["objects"]] == ["brick"]
            writer.delete_object("brick")
            assert writer.objects()["objects"] == []


# ---------------------------------------------------------------------------------------------------
# two workers


async def _concurrent_cages(url: str, n: int) -> list[dict[str, Any]]:
    async with AsyncCagenetClient(url, timeout=120.0) as cagenet:
        methods: list[Method] = ["analytic", "learned", "both"]
        return list(
            await asyncio.gather(
                *(cagenet.cage_polygon(MUG, method=methods[i % 3], pin_radius_mm=0.1 * i) for i in range(n))
            )
        )


@pytest.mark.slow
def test_two_workers_share_results_and_the_default(tmp_path: Path) -> None:
    with live_server(tmp_path, workers=2) as server:
        docs = asyncio.run(_concurrent_cages(server.url, 8))
        assert len({d["id"] for d in docs}) == 8
        assert all(d["caging_set"]["analytic"]["status"] == "caged" for d in docs if d["method"] != "learned")
        assert all(
            d["caging_set"]["learned"]["status"] in ("caged", "no_cage")
            for d in docs
            if d["method"] != "analytic"
        )

        with clients_on_two_workers(server) as (a, b):
            doc = a.cage_polygon(MUG, method="analytic")
            gets_b = requests_served(b.metrics(), "/v1/cages/{result_id}", "GET")
            assert b.get_cage(doc["id"]) == doc  # computed by a's worker, read from the shared folder
            assert requests_served(b.metrics(), "/v1/cages/{result_id}", "GET") == gets_b + 1
            assert min(_png_size(b.plot_png(doc["id"]))) >= 200  # redrawn from the document
            assert a.get_cage(doc["id"]) == doc
            assert not on_the_same_worker(a, b)  # the connections stayed where they were

        with server.client() as trainer:
            version = trainer.train("paper")["version"]
        with clients_on_two_workers(server) as (a, b):
            assert b.ready()["model_version"] == SHIPPED  # b's worker has the shipped default loaded
            assert a.promote(version)["is_default"]
            for c in (a, b):
                assert c.ready()["model_version"] == version
                assert c.cage_polygon(SQUARE, method="learned")["model_version"] == version
            assert not on_the_same_worker(a, b)


def test_an_unreachable_server_is_a_connection_error() -> None:
    port = free_port()
    with CagenetClient(f"http://127.0.0.1:{port}", timeout=5.0) as cagenet:
        with pytest.raises(CagenetConnectionError, match="cannot connect"):
            cagenet.health()
        with pytest.raises(CagenetClientError, match="not ready within"):
            cagenet.wait_until_ready(timeout=0.3, poll_s=0.1)
