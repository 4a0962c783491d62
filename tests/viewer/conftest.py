"""Shared by the viewer's tests: a few results (coarse grid, fast), throwaway viser servers, poses."""

from __future__ import annotations

import contextlib
import io
import json
import socket
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import viser
from viser import transforms as tf

from app.pipeline import CageOutcome, CageRequest, run_cage

REPO = Path(__file__).resolve().parents[2]
GRID = (41, 41, 90)
L_CONNECTOR = json.loads((REPO / "app" / "examples" / "L_connector.json").read_text())["points"]
SQUARE = json.loads((REPO / "app" / "examples" / "square.json").read_text())["points"]


@pytest.fixture(scope="session")
def l_outcome() -> CageOutcome:
    """An L connector with a pin radius, its caging set and pins (stable and one start)."""
    return run_cage(
        CageRequest(polygon_mm=L_CONNECTOR, method="analytic", grid_shape=GRID, pin_radius_mm=1.5)
    )


@contextlib.contextmanager
def throwaway_server() -> Iterator[viser.ViserServer]:
    with contextlib.redirect_stdout(io.StringIO()):
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        yield server
    finally:
        with contextlib.redirect_stdout(io.StringIO()):
            server.stop()


def world_pose(server: viser.ViserServer, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(rotation 3x3, translation 3) of scene node ``name`` in the world: its parents' poses composed."""
    parts = name.strip("/").split("/")
    rotation, translation = np.eye(3), np.zeros(3)
    for k in range(1, len(parts) + 1):
        handle = server.scene.get_handle_by_name("/" + "/".join(parts[:k]))
        if handle is None:  # an implicit parent frame
            continue
        local = tf.SO3(np.asarray(handle.wxyz)).as_matrix()
        translation = translation + rotation @ np.asarray(handle.position)
        rotation = rotation @ local
    return rotation, translation


def shown(handle: viser.SceneNodeHandle) -> bool:
    """A node's visibility, read afresh (keeps mypy from narrowing it across a state change)."""
    return bool(handle.visible)


def port_is_free(port: int, host: str = "127.0.0.1") -> bool:
    """Nothing listens there: a server could bind it now (as servers do, with SO_REUSEADDR, so that
    connections of a stopped one lingering in TIME_WAIT do not count)."""
    with socket.socket() as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind((host, port))
        except OSError:
            return False
    return True
