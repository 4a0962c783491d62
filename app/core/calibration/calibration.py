"""A complete calibration: camera -> table (homography), table -> robot base, flange -> gripper.

Robot document (the ``robot`` part of a calibration request, JSON)::

    {"table_to_base": {"x_mm": 400, "y_mm": -150, "z_mm": 12.5, "yaw_deg": 90}}    # given, or
    {"touched_points": [{"table_mm": [x, y], "base_mm": [X, Y, Z]}, ...]}          # >= 3, fitted
    ... and in either form, optionally:
    "mount": {"offset_mm": [0, 0, 180], "pin1_yaw_deg": 0}
    "max_fit_rms_mm": 2.0

``table_to_base`` is the table frame's origin in base coordinates and its x axis's angle about the
base z axis (optional ``pitch_deg``, ``roll_deg``: Z-Y-X Euler angles for a table not level with
the base). Touched points are positions of the table points as the robot reports them (a pointer
tip at the TCP); ``table_mm`` may carry a z (a point above the table).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from app.core.calibration.frames import (
    DEFAULT_MAX_FIT_RMS_MM,
    GripperMount,
    RigidTransform,
    RobotFrame,
    fit_rigid,
)
from app.core.calibration.table import DEFAULT_MAX_RMS_PX, TableCalibration, fit_table
from app.errors import InvalidInputError

__all__ = ["CALIBRATION_KIND", "Calibration", "point_pairs_from_document", "robot_from_document"]

CALIBRATION_KIND = "cagenet-calibration"
MAX_PAIRS = 10_000


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(float(value)):
        raise InvalidInputError(f"{where} must be a finite number, got {value!r}")
    return float(value)


def _vector(value: Any, where: str, sizes: tuple[int, ...]) -> list[float]:
    if not isinstance(value, list | tuple) or len(value) not in sizes:
        shape = " or ".join(f"{n} numbers" for n in sizes)
        raise InvalidInputError(f"{where} must be a list of {shape}, got {value!r}")
    return [_number(v, f"{where}[{i}]") for i, v in enumerate(value)]


def robot_from_document(doc: Any) -> tuple[RobotFrame, GripperMount]:
    """The robot frame and gripper mount of a robot document (module docstring); None: not calibrated.

    Raises
    ------
    InvalidInputError
        Malformed document; CollinearPointsError, CalibrationAccuracyError from the fit.
    """
    if doc is None:
        return RobotFrame(RigidTransform.identity()), GripperMount()
    if not isinstance(doc, dict):
        raise InvalidInputError("robot must be a JSON object with table_to_base or touched_points")
    unknown = sorted(set(doc) - {"table_to_base", "touched_points", "mount", "max_fit_rms_mm"})
    if unknown:
        raise InvalidInputError(
            f"unknown robot key(s) {unknown}: expected table_to_base or touched_points, mount, max_fit_rms_mm"
        )
    mount = GripperMount.from_document(doc.get("mount"))
    given, touched = doc.get("table_to_base"), doc.get("touched_points")
    if given is not None and touched is not None:
        raise InvalidInputError("give table_to_base or touched_points, not both")
    if given is not None:
        if not isinstance(given, dict):
            raise InvalidInputError(
                "table_to_base must be {x_mm, y_mm, z_mm, yaw_deg[, pitch_deg, roll_deg]}"
            )
        keys = {"x_mm", "y_mm", "z_mm", "yaw_deg", "pitch_deg", "roll_deg"}
        if set(given) - keys:
            raise InvalidInputError(f"unknown table_to_base key(s) {sorted(set(given) - keys)}")
        v = {k: _number(given.get(k, 0.0), f"table_to_base.{k}") for k in keys}
        transform = RigidTransform.from_xyz_rpy(
            v["x_mm"],
            v["y_mm"],
            v["z_mm"],
            math.radians(v["yaw_deg"]),
            math.radians(v["pitch_deg"]),
            math.radians(v["roll_deg"]),
        )
        return RobotFrame(transform, "given"), mount
    if touched is not None:
        if not isinstance(touched, list) or len(touched) > MAX_PAIRS:
            raise InvalidInputError(f"touched_points must be a list of at most {MAX_PAIRS} pairs")
        table, base = [], []
        for i, pair in enumerate(touched):
            if not isinstance(pair, dict) or set(pair) != {"table_mm", "base_mm"}:
                raise InvalidInputError(
                    f'touched_points[{i}] must be {{"table_mm": [x, y], "base_mm": [X, Y, Z]}}'
                )
            t = _vector(pair["table_mm"], f"touched_points[{i}].table_mm", (2, 3))
            table.append(t if len(t) == 3 else [*t, 0.0])
            base.append(_vector(pair["base_mm"], f"touched_points[{i}].base_mm", (3,)))
        limit = _number(doc.get("max_fit_rms_mm", DEFAULT_MAX_FIT_RMS_MM), "max_fit_rms_mm")
        if limit <= 0:
            raise InvalidInputError(f"max_fit_rms_mm must be > 0, got {limit}")
        transform, residuals = fit_rigid(np.array(table), np.array(base), max_rms_mm=limit)
        frame = RobotFrame(
            transform,
            "fitted",
            len(table),
            round(float(np.sqrt(np.mean(residuals**2))), 6),
            round(float(residuals.max()), 6),
        )
        return frame, mount
    if "max_fit_rms_mm" in doc:
        raise InvalidInputError("max_fit_rms_mm applies to touched_points only")
    return RobotFrame(RigidTransform.identity()), mount


def point_pairs_from_document(doc: Any) -> tuple[list[list[float]], list[list[float]]]:
    """(pixels, table mm) of ``{"pairs": [{"px": [u, v], "table_mm": [x, y]}, ...]}`` (or a bare list)."""
    pairs = doc.get("pairs") if isinstance(doc, dict) else doc
    if not isinstance(pairs, list):
        raise InvalidInputError('point pairs must be {"pairs": [{"px": [u, v], "table_mm": [x, y]}, ...]}')
    if len(pairs) > MAX_PAIRS:
        raise InvalidInputError(f"at most {MAX_PAIRS} point pairs, got {len(pairs)}")
    pixels, table = [], []
    for i, pair in enumerate(pairs):
        if not isinstance(pair, dict) or set(pair) != {"px", "table_mm"}:
            raise InvalidInputError(f'pairs[{i}] must be {{"px": [u, v], "table_mm": [x, y]}}, got {pair!r}')
        pixels.append(_vector(pair["px"], f"pairs[{i}].px", (2,)))
        table.append(_vector(pair["table_mm"], f"pairs[{i}].table_mm", (2,)))
    return pixels, table


@dataclass(frozen=True)
class Calibration:
    """Camera -> table -> robot base, and the gripper on the flange. ``name``/``version``/``sha256``
    identify a stored calibration (None for one not stored)."""

    table: TableCalibration
    robot: RobotFrame = field(default_factory=lambda: RobotFrame(RigidTransform.identity()))
    mount: GripperMount = field(default_factory=GripperMount)
    name: str | None = None
    version: str | None = None
    sha256: str | None = None

    @classmethod
    def from_points(
        cls,
        pairs: Any,
        robot: Any = None,
        *,
        image_size: tuple[int, int] | None = None,
        max_rms_px: float = DEFAULT_MAX_RMS_PX,
    ) -> Calibration:
        """From a point-pairs document and an optional robot document (see the module docstring)."""
        pixels, table = point_pairs_from_document(pairs)
        frame, mount = robot_from_document(robot)
        return cls(fit_table(pixels, table, image_size=image_size, max_rms_px=max_rms_px), frame, mount)

    def with_identity(self, name: str | None, version: str | None, sha256: str | None) -> Calibration:
        return replace(self, name=name, version=version, sha256=sha256)

    def document(self) -> dict[str, Any]:
        """Plain JSON of everything needed to use this calibration (stored, and embedded in results)."""
        return {
            "kind": CALIBRATION_KIND,
            "table": self.table.document(),
            "robot": self.robot.document(),
            "mount": self.mount.document(),
        }

    @classmethod
    def from_document(
        cls, doc: Any, *, name: str | None = None, version: str | None = None, sha256: str | None = None
    ) -> Calibration:
        if not isinstance(doc, dict) or doc.get("kind") != CALIBRATION_KIND:
            raise InvalidInputError(f"not a calibration document (kind must be {CALIBRATION_KIND!r})")
        try:
            table = TableCalibration.from_document(doc["table"])
            robot = RobotFrame.from_document(doc["robot"])
        except KeyError as error:
            raise InvalidInputError(f"the calibration document has no {error}") from None
        return cls(table, robot, GripperMount.from_document(doc.get("mount")), name, version, sha256)

    def summary(self) -> dict[str, Any]:
        """The numbers a caller checks before trusting a calibration."""
        r = self.table.residuals
        return {
            "source": self.table.source,
            "points": len(self.table.pixels),
            "reprojection": r.document(),
            "image_size": None if self.table.image_size is None else list(self.table.image_size),
            "robot_frame": self.robot.source,
            "robot_fit_rms_mm": self.robot.fit_rms_mm,
        }
