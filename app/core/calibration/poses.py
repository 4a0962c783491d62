"""Gripper poses and pin positions in the robot base frame, and the waypoints of one grasp.

A pin configuration gives the gripper's pose on the table plane: centre (x, y) mm and yaw (the angle
of pin 1's axis from the table's x axis, counter-clockwise seen from above). With ``A_B_T`` the table
in the base frame (:class:`RobotFrame`) and ``A_F_P`` the tool in the flange frame
(:class:`GripperMount`):

    A_T_G(h) = Trans(x, y, h) Rz(yaw)            gripper frame, h mm above the table
    A_B_G    = A_B_T A_T_G                        the gripper in the base frame
    A_B_P    = A_B_G Rx(pi)                       the tool (TCP), z down into the table
    A_B_F    = A_B_P inverse(A_F_P)               the flange, what the arm moves

Pins: a pin at (px, py) mm in the gripper frame is at A_B_G (px, py, 0) in the base frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from app.core.calibration.calibration import Calibration
from app.core.calibration.frames import RigidTransform, rot_x, rot_z
from app.core.geometry import FloatArray
from app.errors import InvalidInputError

__all__ = [
    "GraspMotion",
    "Waypoint",
    "flange_in_base",
    "grasp_waypoints",
    "gripper_in_base",
    "pins_in_base",
    "tool_in_base",
]

TOOL_DOWN = RigidTransform(rot_x(math.pi), np.zeros(3))


def gripper_in_table(x_mm: float, y_mm: float, yaw_rad: float, height_mm: float = 0.0) -> RigidTransform:
    return RigidTransform(rot_z(yaw_rad), np.array([x_mm, y_mm, height_mm], dtype=np.float64))


def gripper_in_base(
    calibration: Calibration, x_mm: float, y_mm: float, yaw_rad: float, height_mm: float = 0.0
) -> RigidTransform:
    """``A_B_G``: the gripper frame (z up) in the base frame, ``height_mm`` above the table plane."""
    return calibration.robot.table_to_base.compose(gripper_in_table(x_mm, y_mm, yaw_rad, height_mm))


def tool_in_base(
    calibration: Calibration, x_mm: float, y_mm: float, yaw_rad: float, height_mm: float = 0.0
) -> RigidTransform:
    """``A_B_P``: the TCP (z down, x towards pin 1) in the base frame."""
    return gripper_in_base(calibration, x_mm, y_mm, yaw_rad, height_mm).compose(TOOL_DOWN)


def flange_in_base(
    calibration: Calibration, x_mm: float, y_mm: float, yaw_rad: float, height_mm: float = 0.0
) -> RigidTransform:
    """``A_B_F``: the flange pose that puts the TCP at the gripper pose."""
    tool = tool_in_base(calibration, x_mm, y_mm, yaw_rad, height_mm)
    return tool.compose(calibration.mount.flange_to_tool.inverse())


def pins_in_base(calibration: Calibration, pins_table_mm: Any) -> FloatArray:
    """(N, 3) base-frame positions of points given in table mm (N, 2), on the table plane."""
    return calibration.robot.table_to_base.apply(np.asarray(pins_table_mm, dtype=np.float64).reshape(-1, 2))


@dataclass(frozen=True)
class GraspMotion:
    """Heights above the table (mm, of the pins' tips) and speeds of one grasp."""

    approach_height_mm: float = 80.0
    grasp_height_mm: float = 2.0
    lift_height_mm: float = 60.0

    def __post_init__(self) -> None:
        for name in ("approach_height_mm", "grasp_height_mm", "lift_height_mm"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0 <= value <= 2000):
                raise InvalidInputError(f"{name} must be in [0, 2000] mm, got {value!r}")
        if self.approach_height_mm <= self.grasp_height_mm:
            raise InvalidInputError(
                f"approach_height_mm ({self.approach_height_mm:g}) must be above grasp_height_mm "
                f"({self.grasp_height_mm:g})"
            )


@dataclass(frozen=True)
class Waypoint:
    """One step of a grasp: where the tool is and what the pins do there.

    ``gripper``: ``None`` (pins keep their state), ``"open"`` (each pair to ``opening_mm``),
    ``"close"`` (squeeze under constant force).
    """

    name: str
    tool: RigidTransform
    flange: RigidTransform
    height_mm: float
    gripper: str | None = None
    opening_mm: tuple[float, float] | None = None

    def document(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "height_above_table_mm": self.height_mm,
            "tcp_pose_base": self.tool.pose_document(),
            "flange_pose_base": self.flange.pose_document(),
            "gripper": None
            if self.gripper is None
            else {
                "action": self.gripper,
                **(
                    {}
                    if self.opening_mm is None
                    else {"opening_mm": {"x_pair": self.opening_mm[0], "y_pair": self.opening_mm[1]}}
                ),
            },
        }


def grasp_waypoints(
    calibration: Calibration,
    pose_table: tuple[float, float, float],
    start_opening_mm: tuple[float, float],
    motion: GraspMotion,
) -> list[Waypoint]:
    """Above the object at the approach height with the pins opened to the start opening, down to the
    grasp height, squeeze, lift. ``pose_table``: the gripper's (x mm, y mm, yaw rad) on the table."""
    x, y, yaw = pose_table

    def at(
        name: str, height: float, gripper: str | None = None, opening: tuple[float, float] | None = None
    ) -> Waypoint:
        return Waypoint(
            name,
            tool_in_base(calibration, x, y, yaw, height),
            flange_in_base(calibration, x, y, yaw, height),
            height,
            gripper,
            opening,
        )

    return [
        at("approach", motion.approach_height_mm),
        at("open", motion.approach_height_mm, "open", start_opening_mm),
        at("descend", motion.grasp_height_mm),
        at("close", motion.grasp_height_mm, "close"),
        at("lift", motion.grasp_height_mm + motion.lift_height_mm),
    ]
