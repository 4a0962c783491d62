"""The live viewer in-process: results in, GUI controls, uploads that run the core, a busy port refused."""

from __future__ import annotations

import json
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.pipeline import CageOutcome
from app.viewer.live import LiveViewer, PortInUseError
from tests.viewer.conftest import GRID, L_CONNECTOR, SQUARE, port_is_free, shown, world_pose


@pytest.fixture
def viewer(tmp_path: Path) -> Iterator[LiveViewer]:
    results = tmp_path / "results"
    results.mkdir()
    live = LiveViewer(port=0, results_dir=results, grid_shape=GRID, poll_seconds=0.1).start()
    yield live
    live.stop()


def test_shows_a_result_and_its_numbers(viewer: LiveViewer, l_outcome: CageOutcome) -> None:
    key = viewer.add_outcome(l_outcome, "L")
    assert viewer.current == key and viewer.scene is not None
    assert "/gripper/stable/pin_1" in viewer.scene.nodes
    assert "/summary" not in viewer.scene.nodes  # the panel shows the numbers
    table = viewer._gui["numbers"].content
    assert "analytic area" in table and "stable margins" in table and "model version" in table
    assert viewer._gui["recent"].value.endswith(key[:8])
    assert viewer.server is not None
    assert viewer.server.scene.get_handle_by_name("/gripper/stable/pin_1") is not None


def test_slider_and_play_move_the_object_along_the_squeeze(
    viewer: LiveViewer, l_outcome: CageOutcome
) -> None:
    viewer.add_outcome(l_outcome, "L")
    assert viewer.scene is not None and viewer.server is not None
    last = int(viewer._gui["step"].max)
    assert last == len(viewer.scene.model.squeezes[0].frames) - 1
    viewer._gui["step"].value = last
    assert shown(viewer.scene.nodes["/gripper/squeeze"])
    assert not shown(viewer.scene.nodes["/gripper/stable"])
    _, moved = world_pose(viewer.server, "/object")
    assert np.linalg.norm(moved) > 0
    viewer._gui["rest"].value = True  # the reset button: back at rest, every gripper shown
    assert shown(viewer.scene.nodes["/gripper/stable"])
    viewer.play()
    deadline = time.monotonic() + 15
    while viewer._playing.is_set() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert viewer._gui["step"].value == last


def test_visibility_switches(viewer: LiveViewer, l_outcome: CageOutcome) -> None:
    viewer.add_outcome(l_outcome, "L")
    assert viewer.scene is not None
    viewer._gui["starts"].value = False
    assert not shown(viewer.scene.nodes["/gripper/start_1"])
    assert shown(viewer.scene.nodes["/gripper/stable"])
    viewer._gui["cspace"].value = False
    assert not shown(viewer.scene.nodes["/cspace"])


def test_follows_the_results_folder(viewer: LiveViewer, l_outcome: CageOutcome) -> None:
    assert viewer.results_dir is not None
    doc = dict(l_outcome.document, id="b" * 32)
    (viewer.results_dir / f"{'b' * 32}.json").write_text(json.dumps(doc))
    deadline = time.monotonic() + 20
    while viewer.current != "b" * 32 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert viewer.current == "b" * 32
    assert viewer.scene is not None and "/cspace/basin/mesh" in viewer.scene.nodes  # recomputed


def test_upload_of_a_polygon_and_of_an_image_runs_the_core(viewer: LiveViewer) -> None:
    key = viewer.compute(
        json.dumps({"points": SQUARE}).encode(),
        "square.json",
        mm_per_px=1.0,
        pin_radius_mm=0.0,
        method="both",
    )
    entry = {e.key: e for e in viewer.entries()}[key]
    assert entry.outcome is not None and entry.outcome.result is not None  # no store: analytic
    image = np.full((160, 200, 3), 220, np.uint8)
    cv2.rectangle(image, (50, 40), (150, 100), (30, 40, 50), thickness=-1)
    ok, png = cv2.imencode(".png", image)
    assert ok
    key = viewer.compute(bytes(png), "box.png", mm_per_px=0.5, pin_radius_mm=0.0, method="analytic")
    assert viewer.current == key
    assert viewer.scene is not None and viewer.scene.model.object_height > 0
    with pytest.raises(Exception, match="not a PNG"):
        viewer.compute(b"hello", "x.txt", mm_per_px=1.0, pin_radius_mm=0.0, method="analytic")


def test_recent_results_are_bounded(tmp_path: Path, l_outcome: CageOutcome) -> None:
    live = LiveViewer(port=0, recent=2).start()
    try:
        keys = [live.add_outcome(l_outcome, f"r{i}") for i in range(3)]
        assert [e.key for e in live.entries()] == keys[1:]
        assert len(live._gui["recent"].options) == 2
    finally:
        live.stop()
    live = LiveViewer(port=0, recent=10).start()
    try:
        keys = [live.add_outcome(l_outcome, f"r{i}") for i in range(6)]
        # only the newest few keep their landscape in memory; an older one is recomputed when shown
        assert [e.outcome is not None for e in live.entries()] == [False, False, True, True, True, True]
        live.show(keys[0])
        assert live.current == keys[0] and live.scene is not None
        assert "/cspace/basin/mesh" in live.scene.nodes
    finally:
        live.stop()


def test_a_busy_port_is_refused_not_moved(l_outcome: CageOutcome) -> None:
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        port = holder.getsockname()[1]
        before = threading.active_count()
        with pytest.raises(PortInUseError, match=f"port {port}.*in use"):
            LiveViewer(port=port).start()
        assert threading.active_count() <= before


def test_stop_frees_the_port() -> None:
    live = LiveViewer(port=0).start()
    assert live.server is not None
    port = live.server.get_port()
    assert live.url == f"http://127.0.0.1:{port}/"
    live.stop()
    live.stop()  # twice is fine
    deadline = time.monotonic() + 5
    while not port_is_free(port) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert port_is_free(port)


def test_learned_only_entries_disable_the_animation(viewer: LiveViewer) -> None:
    doc = {
        "object": {"polygon_mm": L_CONNECTOR},
        "pin_radius_mm": 0.0,
        "model_version": "v0001",
        "caging_set": {
            "learned": {
                "status": "caged",
                "polygon": [[10.0, -0.2], [16.0, -0.2], [16.0, 0.2], [10.0, 0.2]],
                "area": 2.4,
                "stable_config": {"x_mm": 13.0, "y_mm": -5.0, "theta_rad": 0.0},
            }
        },
        "pin_configurations": [],
    }
    viewer.add_document(doc, "learned")
    assert viewer.scene is not None
    assert viewer._gui["play"].disabled and viewer._gui["step"].disabled
    assert "/cspace/landscape/section_0" in viewer.scene.nodes
