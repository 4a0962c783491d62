"""The scene of one result on a real ViserServer(port=0): the nodes, their poses against the core's
numbers, the squeeze animation, and a server that stops and frees its port."""

from __future__ import annotations

import math
import shutil
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import viser

from app.core.grasping import axis_contacts
from app.core.squeeze import squeeze
from app.pipeline import CageOutcome, CageRequest, run_cage
from app.viewer import outcome_from_document, render_html, view_model
from app.viewer.model import compose
from app.viewer.scene import MIN_PIN_RADIUS_MM, PIN_COLOUR, build_scene
from tests.viewer.conftest import (
    GRID,
    L_CONNECTOR,
    REPO,
    SQUARE,
    port_is_free,
    shown,
    throwaway_server,
    world_pose,
)

M = 1e-3


def _yaw(rotation: np.ndarray) -> float:
    return math.atan2(rotation[1, 0], rotation[0, 0])


def test_scene_has_frames_named_after_what_they_hold(l_outcome: CageOutcome) -> None:
    with throwaway_server() as server:
        scene = build_scene(server, l_outcome)
        names = set(scene.nodes)
        expected = {
            "/table",
            "/object",
            "/object/solid",
            "/gripper",
            "/gripper/stable",
            "/gripper/start_1",
            "/gripper/squeeze",
            "/cspace",
            "/cspace/landscape",
            "/cspace/landscape/surface",
            "/cspace/landscape/section_0",
            "/cspace/landscape/X0",
            "/cspace/landscape/start_1",
            "/cspace/basin",
            "/cspace/basin/mesh",
            "/cspace/basin/section_0",
            "/cspace/basin/X0",
            "/cspace/basin/start_1",
            "/summary",
        }
        for frame in ("stable", "start_1"):
            expected |= {f"/gripper/{frame}/pin_{k}" for k in range(1, 5)}
            expected |= {f"/gripper/{frame}/paths", f"/gripper/{frame}/palm/x", f"/gripper/{frame}/palm/y"}
        assert expected <= names, sorted(expected - names)
        for name in expected:  # what the scene says it made is on the server
            assert server.scene.get_handle_by_name(name) is not None, name


def test_pins_sit_where_the_core_puts_them_in_metres(l_outcome: CageOutcome) -> None:
    stable, tolerant = l_outcome.pins
    assert (stable.kind, tolerant.kind) == ("stable", "tolerant")
    with throwaway_server() as server:
        build_scene(server, l_outcome)
        for frame, pc, pins_gripper in (
            ("stable", stable, stable.pins_contact_gripper_mm),
            ("start_1", tolerant, tolerant.pins_start_gripper_mm),
        ):
            expected = pc.pins_in_object_frame(pins_gripper) * M  # object frame = the scene's world
            for k in range(4):
                name = f"/gripper/{frame}/pin_{k + 1}"
                rotation, position = world_pose(server, name)
                np.testing.assert_allclose(position[:2], expected[k], atol=1e-9)
                assert np.allclose(rotation[:, 2], [0, 0, 1])  # standing up
                handle = server.scene.get_handle_by_name(name)
                assert isinstance(handle, viser.CylinderHandle)
                assert handle.radius == pytest.approx(max(1.5, MIN_PIN_RADIUS_MM) * M)
                assert tuple(handle.color) == PIN_COLOUR
            # the gripper frame itself is the core's T_object_gripper
            rotation, position = world_pose(server, f"/gripper/{frame}")
            ox, oy, yaw = pc.T_object_gripper
            np.testing.assert_allclose(position, [ox * M, oy * M, 0.0], atol=1e-12)
            assert _yaw(rotation) == pytest.approx(yaw, abs=1e-9)


def test_closing_paths_run_from_the_start_opening_to_contact(l_outcome: CageOutcome) -> None:
    tolerant = l_outcome.pins[1]
    with throwaway_server() as server:
        scene = build_scene(server, l_outcome)
        paths = scene.nodes["/gripper/start_1/paths"]
        assert isinstance(paths, viser.LineSegmentsHandle)
        points = np.asarray(paths.points, dtype=np.float64)
        assert points.shape == (4, 2, 3)
        np.testing.assert_allclose(points[:, 0, :2], tolerant.pins_start_gripper_mm * M, atol=1e-6)
        np.testing.assert_allclose(points[:, 1, :2], tolerant.pins_contact_gripper_mm * M, atol=1e-6)


def test_a_pin_radius_of_zero_is_drawn_at_the_minimum_visible_radius() -> None:
    outcome = run_cage(CageRequest(polygon_mm=SQUARE, method="analytic", grid_shape=GRID))
    with throwaway_server() as server:
        scene = build_scene(server, outcome)
        pin = scene.nodes["/gripper/stable/pin_1"]
        assert isinstance(pin, viser.CylinderHandle)
        assert pin.radius == pytest.approx(MIN_PIN_RADIUS_MM * M)


def test_configuration_space_panel_marks_x0_and_holds_the_basin(l_outcome: CageOutcome) -> None:
    result = l_outcome.result
    assert result is not None and result.primary is not None and result.section is not None
    with throwaway_server() as server:
        scene = build_scene(server, l_outcome)
        R = scene.model.radius * M
        k = R / math.pi
        x0, y0, theta0 = result.primary.X0
        # X0 in the basin panel: (x, y, theta - theta0 scaled + R) in the basin frame
        _, at = world_pose(server, "/cspace/basin/X0")
        _, origin = world_pose(server, "/cspace/basin")
        np.testing.assert_allclose(at - origin, [x0 * M, y0 * M, R], atol=1e-9)
        _, at = world_pose(server, "/cspace/landscape/X0")
        _, origin = world_pose(server, "/cspace/landscape")
        assert (at - origin)[:2] == pytest.approx([x0 * M, 0.0], abs=1e-9)
        # the basin mesh: marching cubes over the region's cells, inside their bounding box
        mesh = scene.nodes["/cspace/basin/mesh"]
        assert isinstance(mesh, viser.MeshHandle)
        verts = np.asarray(mesh.vertices, dtype=np.float64)
        _, ny, nt = result.grid.shape
        region = result.primary.region
        ix, iy = region // (ny * nt), (region // nt) % ny
        grid = result.grid
        pad = 1.01
        assert verts[:, 0].min() >= (grid.xs[ix.min()] - pad * grid.dx) * M
        assert verts[:, 0].max() <= (grid.xs[ix.max()] + pad * grid.dx) * M
        assert verts[:, 1].min() >= (grid.ys[iy.min()] - pad * grid.dy) * M
        assert verts[:, 1].max() <= (grid.ys[iy.max()] + pad * grid.dy) * M
        # the filled section: its vertices are the section's outline, theta scaled
        section = scene.nodes["/cspace/landscape/section_0"]
        assert isinstance(section, viser.MeshHandle)
        sv = np.asarray(section.vertices, dtype=np.float64)
        exterior = result.section.pieces[0].exterior
        assert sv[:, 0].min() == pytest.approx(exterior[:, 0].min() * M, abs=1e-6)
        assert sv[:, 1].max() == pytest.approx((exterior[:, 1].max() - theta0) * k, abs=1e-6)


def test_initial_camera_frames_the_object(l_outcome: CageOutcome) -> None:
    with throwaway_server() as server:
        scene = build_scene(server, l_outcome)
        R = scene.model.radius * M
        look_at = np.asarray(server.initial_camera.look_at)
        position = np.asarray(server.initial_camera.position)
        distance = float(np.linalg.norm(position - look_at))
        # viser's default camera is 5 m away; here a 60 mm object fills a good part of the view
        assert 2 * R < distance < 15 * R
        assert np.linalg.norm(look_at[:2]) < 4 * R
        assert position[2] > look_at[2]  # from above the table
        assert server.initial_camera.near < 0.2 * distance


def test_squeeze_animation_follows_the_cores_squeeze(l_outcome: CageOutcome) -> None:
    result = l_outcome.result
    assert result is not None
    tolerant = l_outcome.pins[1]
    descent = squeeze(result.polygon, tolerant.X, result.grid, result.pin_radius)
    with throwaway_server() as server:
        scene = build_scene(server, l_outcome)
        view = scene.model.squeezes[0]
        assert view.start == "start_1"
        np.testing.assert_allclose(view.frames[0].X, tolerant.X)
        np.testing.assert_allclose(view.frames[-1].X, descent.path[-1])
        # the pins start at the start opening and end at contact with the object at the path's end
        assert view.frames[0].opening == pytest.approx(tolerant.start_opening_mm)
        end = axis_contacts(result.polygon, descent.path[-1], result.pin_radius)
        assert view.frames[-1].opening == pytest.approx((float(end.dx[0]), float(end.dy[0])))
        last = len(view.frames) - 1
        scene.set_squeeze(0, last)
        assert not shown(scene.nodes["/gripper/stable"])
        assert shown(scene.nodes["/gripper/squeeze"])
        # the gripper stays at the start's pose; the object moves to the path's end in its frame
        rotation, position = world_pose(server, "/object")
        x, y, yaw = compose(tolerant.T_object_gripper, view.frames[-1].X)
        np.testing.assert_allclose(position[:2], [x * M, y * M], atol=1e-9)
        assert _yaw(rotation) == pytest.approx(math.remainder(yaw, 2 * math.pi), abs=1e-9)
        # object in the squeeze gripper's frame = the core's configuration X (SPEC §1)
        rg, pg = world_pose(server, "/gripper/squeeze")
        local = rg.T @ (position - pg)
        assert local[:2] == pytest.approx([view.frames[-1].X[0] * M, view.frames[-1].X[1] * M], abs=1e-9)
        _, pin = world_pose(server, "/gripper/squeeze/pin_1")
        assert (rg.T @ (pin - pg))[0] == pytest.approx(view.frames[-1].opening[0] / 2 * M, abs=1e-9)
        scene.set_squeeze(None)
        _, position = world_pose(server, "/object")
        assert position == pytest.approx([0.0, 0.0, 0.0])
        assert shown(scene.nodes["/gripper/stable"]) and not shown(scene.nodes["/gripper/squeeze"])


def test_a_learned_only_result_shows_the_object_and_its_section(tmp_path: Path) -> None:
    from app.store import ModelStore
    from app.training import load_predictor

    store = tmp_path / "model_store"
    shutil.copytree(REPO / "model_store", store, ignore=shutil.ignore_patterns("store.lock", ".results"))
    stored = load_predictor(ModelStore(store))
    outcome = run_cage(CageRequest(polygon_mm=L_CONNECTOR, method="learned"), lambda _version: (stored, 0.0))
    assert outcome.result is None
    with throwaway_server() as server:
        scene = build_scene(server, outcome)
        names = set(scene.nodes)
        assert {"/object/solid", "/cspace/landscape/section_0", "/cspace/landscape/X0"} <= names
        assert not any(n.startswith(("/gripper/", "/cspace/basin")) for n in names)
        assert "/cspace/landscape/surface" not in names
        assert not scene.model.squeezes
        assert ("model version", stored.version) in scene.model.numbers
        assert any(k.startswith("similar #1") for k, _ in scene.model.numbers)


@pytest.mark.parametrize("with_request", [True, False], ids=["document", "older-document"])
def test_a_stored_document_recomputes_to_the_same_pins(l_outcome: CageOutcome, with_request: bool) -> None:
    doc = dict(l_outcome.document)
    if not with_request:
        doc.pop("request", None)  # documents written before they recorded their request
    again = outcome_from_document(doc)
    assert again.result is not None and again.document is doc
    assert [p.kind for p in again.pins] == [p.kind for p in l_outcome.pins]
    for a, b in zip(again.pins, l_outcome.pins, strict=True):
        np.testing.assert_allclose(a.pins_contact_gripper_mm, b.pins_contact_gripper_mm, atol=1e-9)
        np.testing.assert_allclose(a.pins_start_gripper_mm, b.pins_start_gripper_mm, atol=1e-9)
        assert a.T_object_gripper == pytest.approx(b.T_object_gripper)
    # and the document alone (no CagingResult) draws its pins from the document's numbers
    model = view_model(l_outcome.document)
    for gv, pc in zip(model.grippers, l_outcome.pins, strict=True):
        np.testing.assert_allclose(
            gv.pins_world("contact"), pc.pins_in_object_frame(pc.pins_contact_gripper_mm), atol=1e-5
        )


def test_a_photo_textures_the_object() -> None:
    image = np.full((200, 260, 3), 225, np.uint8)
    cv2.rectangle(image, (60, 50), (200, 130), (150, 40, 10), thickness=-1)
    cv2.rectangle(image, (60, 50), (90, 130), (40, 40, 160), thickness=-1)  # a red end, left
    ok, png = cv2.imencode(".png", image)
    assert ok
    outcome = run_cage(CageRequest(image=bytes(png), mm_per_px=0.5, method="analytic", grid_shape=GRID))
    assert outcome.found is not None
    model = view_model(outcome.document, outcome.result, outcome.pins, outcome.found)
    assert model.photo is not None
    # the object's left end (x < 0 in the object frame) samples the red end of the photo
    h, w = model.photo.rgb.shape[:2]
    u, v = model.photo.uv(np.array([[-30.0, 0.0]]))[0]
    r, _, b = model.photo.rgb[int((1 - v) * (h - 1)), int(u * (w - 1))]
    assert r > 120 and b < 80
    with throwaway_server() as server:
        scene = build_scene(server, model)
        assert isinstance(scene.nodes["/object/solid"], viser.GlbHandle)


def test_the_server_stops_and_frees_its_port(l_outcome: CageOutcome) -> None:
    before = threading.active_count()
    with throwaway_server() as server:
        build_scene(server, l_outcome)
        port = server.get_port()
        assert port > 0 and not port_is_free(port)
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and (not port_is_free(port) or threading.active_count() > before):
        time.sleep(0.05)
    assert port_is_free(port)
    assert threading.active_count() <= before


def test_pages_render_one_after_another_without_leaking(l_outcome: CageOutcome) -> None:
    html = render_html(l_outcome)
    assert html.lstrip().lower().startswith("<!doctype html>")
    assert "window.__VISER_EMBED_DATA__=" in html
    baseline = threading.active_count()
    for _ in range(3):
        render_html(l_outcome, animate=False)
    assert threading.active_count() <= baseline
