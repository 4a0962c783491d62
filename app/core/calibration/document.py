"""What a calibration adds to a result document (SPEC §7), and the grasp read back from one.

With a calibration the result's input frame is the table frame: ``object.polygon_mm``,
``pins_input_mm`` and ``gripper_pose_input`` are table mm. This module adds

- ``calibration``: the calibration used (its whole document, name, version, sha256), so that the
  URScript and waypoints of the result never depend on the store's later state;
- per pin configuration ``robot``: the gripper pose in the base frame (x, y, z of the table plane,
  yaw), the TCP and flange poses (UR rotation vectors), the pins in base coordinates;
- per pin configuration ``pins_image_px`` and ``gripper_pose_image_px``, through the inverse
  homography (the keys ``mm_per_px`` results have).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from app.core.calibration.calibration import Calibration
from app.core.calibration.poses import (
    GraspMotion,
    Waypoint,
    flange_in_base,
    grasp_waypoints,
    gripper_in_base,
    pins_in_base,
    tool_in_base,
)
from app.core.geometry import FloatArray, polygon_area
from app.errors import InvalidInputError

__all__ = ["add_calibration", "calibration_of", "configuration_of", "result_waypoints"]

FRAMES_NOTE = (
    "calibrated: object.polygon_mm, pins_input_mm and gripper_pose_input are in the table frame (mm, z up); "
    "robot: poses in the robot base frame (mm, rad; rx, ry, rz a rotation vector; TCP z down into the table)"
)


def _r(v: float, nd: int = 6) -> float:
    return round(float(v), nd)


def _points(p: FloatArray, nd: int = 6) -> list[list[float]]:
    return [[_r(c, nd) for c in row] for row in np.asarray(p)]


def robot_entry(calibration: Calibration, configuration: dict[str, Any]) -> dict[str, Any]:
    """The ``robot`` member of one pin configuration of a result document."""
    pose = configuration["gripper_pose_input"]
    x, y, yaw = float(pose["x_mm"]), float(pose["y_mm"]), float(pose["yaw_rad"])
    gripper = gripper_in_base(calibration, x, y, yaw)
    gx, gy, gz = (float(v) for v in gripper.translation)
    return {
        "gripper_pose_base": {"x_mm": _r(gx), "y_mm": _r(gy), "z_mm": _r(gz), "yaw_rad": _r(gripper.yaw, 9)},
        "tcp_pose_base": tool_in_base(calibration, x, y, yaw).pose_document(),
        "flange_pose_base": flange_in_base(calibration, x, y, yaw).pose_document(),
        "pins_base_mm": {
            kind: _points(pins_in_base(calibration, pins))
            for kind, pins in configuration["pins_input_mm"].items()
        },
        "robot_frame": calibration.robot.source,
    }


def _image_entries(calibration: Calibration, configuration: dict[str, Any]) -> dict[str, Any]:
    table = calibration.table
    pose = configuration["gripper_pose_input"]
    x, y, yaw = float(pose["x_mm"]), float(pose["y_mm"]), float(pose["yaw_rad"])
    # the image direction of pin 1's axis: through a point 10 mm along it (perspective bends angles)
    centre, ahead = table.to_pixel(np.array([[x, y], [x + 10 * math.cos(yaw), y + 10 * math.sin(yaw)]]))
    d = ahead - centre
    return {
        "pins_image_px": {
            kind: _points(table.to_pixel(np.asarray(p, dtype=np.float64)), 3)
            for kind, p in configuration["pins_input_mm"].items()
        },
        "gripper_pose_image_px": {
            "u_px": _r(centre[0], 3),
            "v_px": _r(centre[1], 3),
            # as with mm_per_px: counter-clockwise from the image u axis as seen with v up
            "yaw_rad": _r(math.atan2(-d[1], d[0]), 9),
        },
    }


def add_calibration(
    doc: dict[str, Any], calibration: Calibration, polygon_table_mm: FloatArray | None = None
) -> None:
    """Add the calibration's part to a result document (in place); see the module docstring.

    ``polygon_table_mm``: the rectified silhouette, when the input was an image.
    """
    doc["calibration"] = {
        "name": calibration.name,
        "version": calibration.version,
        "sha256": calibration.sha256,
        "summary": calibration.summary(),
        "document": calibration.document(),
    }
    for configuration in doc.get("pin_configurations", []):
        configuration["robot"] = robot_entry(calibration, configuration)
        configuration.update(_image_entries(calibration, configuration))
    image = doc.get("object", {}).get("image")
    if image is not None and polygon_table_mm is not None:
        image["polygon_mm"] = _points(polygon_table_mm)
        image["area_mm2"] = _r(abs(polygon_area(np.asarray(polygon_table_mm, dtype=np.float64))))
        image["mm_per_px"] = None
        image["frames"] = "polygon_mm: the contour_px rectified onto the table plane (table frame, mm)"
    doc["frames_calibrated"] = FRAMES_NOTE
    request = doc.get("request")
    if isinstance(request, dict):
        request["mm_per_px"] = None
        request["calibration"] = calibration.name


def calibration_of(doc: dict[str, Any]) -> Calibration | None:
    """The calibration a result document was computed with (None: computed without one)."""
    embedded = doc.get("calibration")
    if not isinstance(embedded, dict):
        return None
    return Calibration.from_document(
        embedded["document"],
        name=embedded.get("name"),
        version=embedded.get("version"),
        sha256=embedded.get("sha256"),
    )


def configuration_of(doc: dict[str, Any], kind: str) -> dict[str, Any]:
    """The pin configuration ``kind`` (``stable`` or ``tolerant``) of a result document.

    Raises
    ------
    InvalidInputError
        An unknown kind, or the result has no such configuration (no caging set).
    """
    kinds = [c.get("kind") for c in doc.get("pin_configurations", [])]
    if kind not in ("stable", "tolerant"):
        raise InvalidInputError(f"config must be 'stable' or 'tolerant', got {kind!r}")
    for configuration in doc.get("pin_configurations", []):
        if configuration.get("kind") == kind:
            return dict(configuration)
    raise InvalidInputError(
        f"the result has no {kind!r} pin configuration (it has {kinds or 'none'}: "
        "no caging set, or computed with method 'learned')"
    )


def result_waypoints(
    doc: dict[str, Any], kind: str, motion: GraspMotion
) -> tuple[Calibration, dict[str, Any], list[Waypoint]]:
    """(calibration, pin configuration, waypoints) of the configuration ``kind`` of a calibrated result."""
    calibration = calibration_of(doc)
    if calibration is None:
        raise InvalidInputError("the result was computed without a calibration: it has no robot frame")
    configuration = configuration_of(doc, kind)
    pose = configuration["gripper_pose_input"]
    opening = configuration["start_opening_mm"]
    waypoints = grasp_waypoints(
        calibration,
        (float(pose["x_mm"]), float(pose["y_mm"]), float(pose["yaw_rad"])),
        (float(opening["x_pair"]), float(opening["y_pair"])),
        motion,
    )
    return calibration, configuration, waypoints
