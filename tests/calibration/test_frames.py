"""Rigid transforms, the table -> robot fit and base-frame poses: property tests over random transforms."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.core.calibration import (
    Calibration,
    GripperMount,
    RigidTransform,
    RobotFrame,
    fit_rigid,
    robot_from_document,
)
from app.core.calibration.frames import matrix_from_rotation_vector, rot_x, rotation_vector
from app.core.calibration.poses import (
    flange_in_base,
    gripper_in_base,
    gripper_in_table,
    pins_in_base,
    tool_in_base,
)
from app.core.calibration.table import fit_table
from app.errors import (
    CalibrationAccuracyError,
    CollinearPointsError,
    IllConditionedCalibrationError,
    InvalidInputError,
)
from tests.calibration.synthetic import Camera

angles = st.floats(-math.pi, math.pi)
lengths = st.floats(-1000, 1000)
transforms = st.builds(
    RigidTransform.from_xyz_rpy, lengths, lengths, lengths, angles, st.floats(-1.5, 1.5), angles
)
mounts = st.builds(
    GripperMount,
    st.tuples(st.floats(-50, 50), st.floats(-50, 50), st.floats(0, 300)),
    angles,
)

TABLE = fit_table(
    Camera().project(grid := np.array([[-100.0, -80], [100, -80], [100, 80], [-100, 80], [0, 0]])), grid
)


def calibration(table_to_base: RigidTransform, mount: GripperMount) -> Calibration:
    return Calibration(TABLE, RobotFrame(table_to_base, "given"), mount)


@settings(max_examples=200, deadline=None)
@given(transforms)
def test_rotation_vector_round_trips_also_near_a_half_turn(t: RigidTransform) -> None:
    for R in (t.rotation, t.rotation @ rot_x(math.pi)):
        v = rotation_vector(R)
        assert np.linalg.norm(v) <= math.pi + 1e-9
        assert np.allclose(matrix_from_rotation_vector(v), R, atol=1e-9)


@settings(max_examples=100, deadline=None)
@given(transforms, transforms, st.lists(st.tuples(lengths, lengths, lengths), min_size=1, max_size=5))
def test_compose_and_inverse(
    a: RigidTransform, b: RigidTransform, pts: list[tuple[float, float, float]]
) -> None:
    p = np.array(pts)
    assert np.allclose(a.compose(b).apply(p), a.apply(b.apply(p)), atol=1e-6)
    assert np.allclose(a.inverse().apply(a.apply(p)), p, atol=1e-6)
    assert np.allclose(a.compose(b).matrix(), a.matrix() @ b.matrix(), atol=1e-9)


@settings(max_examples=100, deadline=None)
@given(transforms, mounts, st.floats(-200, 200), st.floats(-200, 200), angles, st.floats(0, 300))
def test_base_frame_poses_are_the_composition_of_the_transforms(
    table_to_base: RigidTransform, mount: GripperMount, x: float, y: float, yaw: float, h: float
) -> None:
    cal = calibration(table_to_base, mount)
    T_table_gripper = np.array([[1, 0, 0, x], [0, 1, 0, y], [0, 0, 1, h], [0, 0, 0, 1.0]]) @ np.block(
        [
            [
                np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]]),
                np.zeros((3, 1)),
            ],
            [np.zeros((1, 3)), np.ones((1, 1))],
        ]
    )
    gripper = gripper_in_base(cal, x, y, yaw, h)
    assert np.allclose(gripper.matrix(), table_to_base.matrix() @ T_table_gripper, atol=1e-6)
    # the TCP is the gripper frame turned half a turn about x (z down); the flange carries it
    tool = tool_in_base(cal, x, y, yaw, h)
    assert np.allclose(
        tool.matrix(), gripper.matrix() @ RigidTransform(rot_x(math.pi), np.zeros(3)).matrix(), atol=1e-6
    )
    flange = flange_in_base(cal, x, y, yaw, h)
    assert np.allclose(flange.compose(mount.flange_to_tool).matrix(), tool.matrix(), atol=1e-6)
    # pins: a point of the gripper frame on the table plane, two ways
    pins_gripper = np.array([[20.0, 0.0], [0.0, 15.0], [-20.0, 0.0], [0.0, -15.0]])
    pins_table = gripper_in_table(x, y, yaw).apply(pins_gripper)[:, :2]
    assert np.allclose(
        pins_in_base(cal, pins_table), gripper_in_base(cal, x, y, yaw).apply(pins_gripper), atol=1e-6
    )
    # the tool's z axis points down the table's normal; pin 1 lies on the tool's x axis
    assert np.allclose(tool.rotation[:, 2], -table_to_base.rotation[:, 2], atol=1e-9)
    pin1 = pins_in_base(cal, pins_table[:1])[0]
    assert np.allclose(
        np.cross(pin1 - gripper_in_base(cal, x, y, yaw).translation, tool.rotation[:, 0]), 0, atol=1e-6
    )


@settings(max_examples=100, deadline=None)
@given(transforms, st.integers(0, 2**32 - 1))
def test_the_fit_recovers_a_random_transform_and_reports_its_residual(
    true: RigidTransform, seed: int
) -> None:
    rng = np.random.default_rng(seed)
    table = np.c_[rng.uniform(-200, 200, (6, 2)), np.zeros(6)]
    base = true.apply(table)
    fitted, residuals = fit_rigid(table, base)
    assert np.allclose(fitted.matrix(), true.matrix(), atol=1e-6)
    assert residuals.max() < 1e-6
    noisy, residuals = fit_rigid(table, base + rng.normal(0, 0.3, base.shape))
    assert 0.0 < float(np.sqrt(np.mean(residuals**2))) < 1.0
    assert np.abs(noisy.apply(table) - base).max() < 2.0


def test_touched_points_document() -> None:
    true = RigidTransform.from_xyz_rpy(400, -150, 12.5, math.radians(90))
    table = [[0.0, 0.0], [300.0, 0.0], [0.0, 200.0], [300.0, 200.0]]
    doc = {
        "touched_points": [
            {"table_mm": t, "base_mm": b} for t, b in zip(table, true.apply(table).tolist(), strict=True)
        ],
        "mount": {"offset_mm": [0, 0, 180], "pin1_yaw_deg": 45},
    }
    frame, mount = robot_from_document(doc)
    assert frame.source == "fitted" and frame.fit_points == 4 and frame.fit_rms_mm is not None
    assert frame.fit_rms_mm < 1e-6 and np.allclose(frame.table_to_base.matrix(), true.matrix())
    assert mount.offset_mm == (0.0, 0.0, 180.0) and mount.pin1_yaw == pytest.approx(math.pi / 4)
    assert RobotFrame.from_document(frame.document()).table_to_base.matrix() == pytest.approx(true.matrix())
    given_frame, _ = robot_from_document(
        {"table_to_base": {"x_mm": 400, "y_mm": -150, "z_mm": 12.5, "yaw_deg": 90}}
    )
    assert np.allclose(given_frame.table_to_base.matrix(), true.matrix()) and given_frame.source == "given"
    none, _ = robot_from_document(None)
    assert not none.calibrated


def test_collinear_touched_points_are_refused() -> None:
    table = np.array([[0.0, 0.0, 0.0], [100.0, 0.0, 0.0], [200.0, 0.5, 0.0]])
    with pytest.raises(CollinearPointsError, match=r"touched table points are .*collinear"):
        fit_rigid(table, table + 10)


def test_a_mistyped_touched_point_is_refused_with_the_residual() -> None:
    table = np.array([[0.0, 0.0, 0.0], [300.0, 0.0, 0.0], [0.0, 200.0, 0.0], [300.0, 200.0, 0.0]])
    base = table + [100.0, 50.0, 10.0]
    base[2, 0] += 15.0
    with pytest.raises(CalibrationAccuracyError, match=r"RMS residual of .* mm") as info:
        fit_rigid(table, base)
    assert info.value.numbers["rms_mm"] > 2.0


def test_robot_document_errors() -> None:
    with pytest.raises(IllConditionedCalibrationError, match="at least 3 touched points"):
        robot_from_document({"touched_points": [{"table_mm": [0, 0], "base_mm": [0, 0, 0]}] * 2})
    with pytest.raises(InvalidInputError, match="not both"):
        robot_from_document({"table_to_base": {}, "touched_points": []})
    with pytest.raises(InvalidInputError, match="unknown robot key"):
        robot_from_document({"table_to_bass": {}})
    with pytest.raises(InvalidInputError, match=r"table_to_base\.yaw_deg must be a finite number"):
        robot_from_document({"table_to_base": {"yaw_deg": "ninety"}})
    with pytest.raises(InvalidInputError, match="proper rotation"):
        RigidTransform.from_parts(np.diag([1.0, 1.0, -1.0]), np.zeros(3))
