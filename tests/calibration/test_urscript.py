"""The URScript export: golden output, syntactic plausibility, and delivery over a loopback TCP socket.

No robot runs here. The socket test's listener stands in for a UR controller's script port (30002): it
only records the bytes it receives; it does not parse or execute URScript.
"""

from __future__ import annotations

import math
import os
import re
import socket
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.core.calibration import Calibration, GraspMotion, UrScriptOptions, fit_table, robot_from_document
from app.core.calibration.document import add_calibration, result_waypoints
from app.core.calibration.urscript import URSCRIPT_FUNCTIONS, urscript_program
from app.errors import InvalidInputError
from tests.calibration.synthetic import Camera

GOLDEN = Path(__file__).parent / "golden" / "grasp_stable.script"
GRID = np.array([[-120.0, -90], [120, -90], [120, 90], [-120, 90], [0, 0], [60, 30]])
ROBOT = {
    "table_to_base": {"x_mm": 450.0, "y_mm": -120.0, "z_mm": 8.0, "yaw_deg": 90.0},
    "mount": {"offset_mm": [0.0, 0.0, 175.0], "pin1_yaw_deg": 45.0},
}


def calibration(robot: Any = ROBOT) -> Calibration:
    camera = Camera(tilt_deg=30, azimuth_deg=20)
    table = fit_table(camera.project(GRID), GRID, image_size=(640, 480))
    frame, mount = robot_from_document(robot)
    return Calibration(table, frame, mount, name="bench", version="v0003", sha256="ab" * 32)


def result_document(cal: Calibration, start: tuple[float, float] = (46.2, 40.1)) -> dict[str, Any]:
    """The parts of a result document the export reads (fixed numbers: a golden test of the export,
    not of the caging computation)."""
    doc: dict[str, Any] = {
        "request": {"stroke_mm": 150.0},
        "object": {},
        "pin_configurations": [
            {
                "kind": kind,
                "gripper_pose_input": {"x_mm": 12.5, "y_mm": -4.25, "yaw_rad": yaw},
                "start_opening_mm": {"x_pair": start[0], "y_pair": start[1]},
                "pins_input_mm": {"contact": [[30.0, -4.25], [12.5, 15.0], [-5.0, -4.25], [12.5, -23.5]]},
            }
            for kind, yaw in (("stable", 0.7679), ("tolerant", 0.6109))
        ],
    }
    add_calibration(doc, cal)
    return doc


def program(doc: dict[str, Any], kind: str = "stable") -> str:
    cal, _, waypoints = result_waypoints(doc, kind, GraspMotion())
    return urscript_program(cal, waypoints, stroke_mm=150.0, options=UrScriptOptions(), label=f"test {kind}")


def check_plausible(script: str) -> list[str]:
    """Balanced def/end, one statement per line, only the functions the exporter may call, balanced
    brackets and quotes, every pose literal six finite numbers. Returns the called functions in order."""
    lines = script.splitlines()
    assert lines[0] == "def cagenet_grasp():" and lines[-1] == "end"
    assert sum(line.strip().startswith("def ") for line in lines) == 1
    assert sum(line.strip() == "end" for line in lines) == 1
    calls = []
    for line in lines[1:-1]:
        statement = line.strip()
        assert line.startswith("  "), f"not indented inside def: {line!r}"
        if statement.startswith("#"):
            continue
        match = re.fullmatch(r"([a-z_]+)\((.*)\)", statement)
        assert match, f"not a single call: {statement!r}"
        assert match.group(1) in URSCRIPT_FUNCTIONS, f"unknown function {match.group(1)}"
        calls.append(match.group(1))
        args = match.group(2)
        depth = 0
        for ch in args:
            depth += 1 if ch in "([" else (-1 if ch in ")]" else 0)
            assert depth >= 0
        assert depth == 0 and args.count('"') % 2 == 0
        for pose in re.findall(r"p\[([^\]]*)\]", args):
            values = [float(v) for v in pose.split(",")]
            assert len(values) == 6 and all(math.isfinite(v) for v in values)
    return calls


def test_golden_program() -> None:
    script = program(result_document(calibration()))
    if os.environ.get("CAGENET_UPDATE_GOLDEN"):
        GOLDEN.parent.mkdir(exist_ok=True)
        GOLDEN.write_text(script)
    assert script == GOLDEN.read_text()


def test_program_is_plausible_urscript_in_the_documented_order() -> None:
    calls = check_plausible(program(result_document(calibration()), "tolerant"))
    assert calls == [
        "textmsg",
        "set_tcp",
        "set_standard_digital_out",
        "movej",
        "set_standard_analog_out",
        "set_standard_analog_out",
        "set_standard_digital_out",
        "sleep",
        "movel",
        "set_standard_digital_out",
        "set_standard_digital_out",
        "sleep",
        "movel",
        "textmsg",
    ]


def test_program_poses_are_the_waypoints_in_metres() -> None:
    cal = calibration()
    doc = result_document(cal)
    _, _, waypoints = result_waypoints(doc, "stable", GraspMotion(80.0, 2.0, 60.0))
    script = program(doc)
    poses = [[float(v) for v in p.split(",")] for p in re.findall(r"p\[([^\]]*)\]", script)]
    tcp, approach, descend, lift = poses
    assert tcp[:3] == pytest.approx([0.0, 0.0, 0.175]) and tcp[5] == pytest.approx(math.pi / 4, abs=1e-6)
    by_name = {w.name: w for w in waypoints}
    for pose, name in ((approach, "approach"), (descend, "descend"), (lift, "lift")):
        assert pose[:3] == pytest.approx(list(by_name[name].tool.translation / 1000), abs=1e-6)
    # heights above the table (z = 8 mm in the base frame): 80, 2 and 2 + 60 mm
    assert [approach[2], descend[2], lift[2]] == pytest.approx([0.088, 0.010, 0.070], abs=1e-6)
    # the analog setpoints are the start openings over the stroke
    assert "set_standard_analog_out(0, 0.30800)" in script and "set_standard_analog_out(1, 0.26733)" in script


def test_sent_over_loopback_tcp_to_a_listener_standing_in_for_the_robot() -> None:
    """The listener is not a robot and runs nothing: it records what a controller's script port would
    receive, to show the program goes over a plain TCP stream as sent (UTF-8 text, newline-terminated)."""
    script = program(result_document(calibration()))
    received = bytearray()
    with socket.create_server(("127.0.0.1", 0)) as server:
        port = server.getsockname()[1]

        def listen() -> None:
            conn, _ = server.accept()
            with conn:
                while chunk := conn.recv(4096):
                    received.extend(chunk)

        thread = threading.Thread(target=listen, daemon=True)
        thread.start()
        with socket.create_connection(("127.0.0.1", port), timeout=5) as client:
            client.sendall(script.encode("utf-8"))
        thread.join(5)
    assert bytes(received).decode("utf-8") == script
    assert received.endswith(b"end\n")
    check_plausible(received.decode())


def test_refusals() -> None:
    uncalibrated = calibration(robot=None)
    with pytest.raises(InvalidInputError, match="no robot frame"):
        program(result_document(uncalibrated))
    with pytest.raises(InvalidInputError, match="exceeds the gripper's stroke 150 mm"):
        program(result_document(calibration(), start=(160.0, 40.0)))
    with pytest.raises(InvalidInputError, match="computed without a calibration"):
        result_waypoints({"pin_configurations": []}, "stable", GraspMotion())
    doc = result_document(calibration())
    doc["pin_configurations"] = doc["pin_configurations"][:1]
    with pytest.raises(InvalidInputError, match="no 'tolerant' pin configuration"):
        program(doc, "tolerant")
    with pytest.raises(InvalidInputError, match="approach_height_mm"):
        GraspMotion(approach_height_mm=1.0, grasp_height_mm=2.0)
    with pytest.raises(InvalidInputError, match="different outputs"):
        UrScriptOptions(open_output=1, close_output=1)
