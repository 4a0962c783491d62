"""Rigid transforms between the table, the robot base, the tool flange and the gripper.

Frames (all right-handed, mm and rad):

- table ``T``: x, y on the table, z up (see :mod:`app.core.calibration.table`);
- robot base ``B``: the arm's base frame, as its controller reports poses;
- gripper ``G``: origin at the gripper centre at the pins' tip level, x towards pin 1, y towards pin
  2 (SPEC §1), z up like the table's when the gripper points down at it;
- tool ``P`` (the TCP, UR convention): ``G`` turned half a turn about its x axis, so z points out of
  the flange, down into the table; x is still towards pin 1;
- flange ``F``: the robot's tool flange. The mounting gives the tool in the flange frame:
  ``T_F_P = Trans(offset_mm) Rz(pin1_yaw)``: the gripper centre at ``offset_mm`` in flange
  coordinates, its axis along the flange's z, pin 1 at ``pin1_yaw`` counter-clockwise from the flange's
  x axis about its z.

``A_X_Y`` is the pose of frame Y in frame X: ``p_X = A_X_Y p_Y``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from app.core.geometry import FloatArray
from app.errors import (
    CalibrationAccuracyError,
    CollinearPointsError,
    IllConditionedCalibrationError,
    InvalidInputError,
)

__all__ = [
    "DEFAULT_MAX_FIT_RMS_MM",
    "GripperMount",
    "RigidTransform",
    "RobotFrame",
    "fit_rigid",
    "matrix_from_rotation_vector",
    "rot_x",
    "rot_z",
    "rotation_vector",
]

#: A fitted table -> base transform with an RMS residual above this (mm) is refused: touching points
#: with a pointer tip is good to ~0.5 mm.
DEFAULT_MAX_FIT_RMS_MM = 2.0
#: Touched points spread across their best line by less than this fraction of their spread along it
#: are collinear (the rotation about that line is undetermined).
MIN_TOUCH_SPREAD_RATIO = 0.02
MAX_LENGTH_MM = 1e6


def rot_z(angle: float) -> FloatArray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_x(angle: float) -> FloatArray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle: float) -> FloatArray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rotation_vector(R: FloatArray) -> FloatArray:
    """Axis-angle vector (rad) of a rotation matrix, angle in [0, pi]; exact near pi too (via a
    quaternion, Shepperd's method), which matters for a tool pointing down."""
    m = np.asarray(R, dtype=np.float64)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    candidates = [tr, m[0, 0], m[1, 1], m[2, 2]]
    k = int(np.argmax(candidates))
    if k == 0:
        w = math.sqrt(max(1.0 + tr, 0.0)) / 2
        x, y, z = (m[2, 1] - m[1, 2]) / (4 * w), (m[0, 2] - m[2, 0]) / (4 * w), (m[1, 0] - m[0, 1]) / (4 * w)
    elif k == 1:
        x = math.sqrt(max(1.0 + m[0, 0] - m[1, 1] - m[2, 2], 0.0)) / 2
        w, y, z = (m[2, 1] - m[1, 2]) / (4 * x), (m[0, 1] + m[1, 0]) / (4 * x), (m[0, 2] + m[2, 0]) / (4 * x)
    elif k == 2:
        y = math.sqrt(max(1.0 - m[0, 0] + m[1, 1] - m[2, 2], 0.0)) / 2
        w, x, z = (m[0, 2] - m[2, 0]) / (4 * y), (m[0, 1] + m[1, 0]) / (4 * y), (m[1, 2] + m[2, 1]) / (4 * y)
    else:
        z = math.sqrt(max(1.0 - m[0, 0] - m[1, 1] + m[2, 2], 0.0)) / 2
        w, x, y = (m[1, 0] - m[0, 1]) / (4 * z), (m[0, 2] + m[2, 0]) / (4 * z), (m[1, 2] + m[2, 1]) / (4 * z)
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    norm = math.sqrt(x * x + y * y + z * z)
    if norm < 1e-15:
        return np.zeros(3)
    angle = 2 * math.atan2(norm, w)
    rotation_vector: FloatArray = np.array([x, y, z]) * (angle / norm)
    return rotation_vector


def matrix_from_rotation_vector(v: Any) -> FloatArray:
    """Rodrigues' formula: the rotation matrix of an axis-angle vector (rad)."""
    r = np.asarray(v, dtype=np.float64).reshape(3)
    angle = float(np.linalg.norm(r))
    if angle < 1e-15:
        return np.eye(3)
    k = r / angle
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    out: FloatArray = np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * (K @ K)
    return out


def _as_points3(points: Any) -> FloatArray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim == 1:
        pts = pts.reshape(1, -1)
    if pts.shape[1] == 2:
        pts = np.c_[pts, np.zeros(len(pts))]
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InvalidInputError(f"points must be (N, 2) or (N, 3), got shape {pts.shape}")
    return pts


@dataclass(frozen=True)
class RigidTransform:
    """p' = rotation p + translation (mm); ``rotation`` a proper 3 x 3 rotation matrix."""

    rotation: FloatArray = field(repr=False)
    translation: FloatArray = field(repr=False)

    @classmethod
    def identity(cls) -> RigidTransform:
        return cls(np.eye(3), np.zeros(3))

    @classmethod
    def from_parts(cls, rotation: Any, translation: Any) -> RigidTransform:
        R = np.asarray(rotation, dtype=np.float64).reshape(3, 3)
        t = np.asarray(translation, dtype=np.float64).reshape(3)
        if not (np.isfinite(R).all() and np.isfinite(t).all()):
            raise InvalidInputError("a rigid transform needs finite numbers")
        if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
            raise InvalidInputError("rotation must be a proper rotation matrix (orthonormal, det +1)")
        if np.abs(t).max() > MAX_LENGTH_MM:
            raise InvalidInputError(f"translation must be within +-{MAX_LENGTH_MM:g} mm")
        return cls(R, t)

    @classmethod
    def from_xyz_rpy(
        cls, x: float, y: float, z: float, yaw: float, pitch: float = 0.0, roll: float = 0.0
    ) -> RigidTransform:
        """Translation (mm) and Z-Y-X Euler angles (rad): R = Rz(yaw) Ry(pitch) Rx(roll)."""
        return cls.from_parts(rot_z(yaw) @ rot_y(pitch) @ rot_x(roll), [x, y, z])

    def apply(self, points: Any) -> FloatArray:
        """(N, 3) points (or (N, 2), taken at z = 0) mapped; returns (N, 3)."""
        out: FloatArray = _as_points3(points) @ self.rotation.T + self.translation
        return out

    def apply_direction(self, vectors: Any) -> FloatArray:
        out: FloatArray = _as_points3(vectors) @ self.rotation.T
        return out

    def compose(self, other: RigidTransform) -> RigidTransform:
        """self ∘ other: first ``other``, then ``self`` (A_X_Z = A_X_Y.compose(A_Y_Z))."""
        return RigidTransform(
            self.rotation @ other.rotation, self.rotation @ other.translation + self.translation
        )

    def inverse(self) -> RigidTransform:
        return RigidTransform(self.rotation.T, -(self.rotation.T @ self.translation))

    def matrix(self) -> FloatArray:
        m = np.eye(4)
        m[:3, :3], m[:3, 3] = self.rotation, self.translation
        return m

    @property
    def yaw(self) -> float:
        """The angle of the transformed x axis in the target's xy plane (rad), about its z."""
        return math.atan2(self.rotation[1, 0], self.rotation[0, 0])

    def pose_document(self) -> dict[str, float]:
        """x, y, z (mm) and the UR-style rotation vector rx, ry, rz (rad)."""
        rv = rotation_vector(self.rotation)
        x, y, z = (float(v) for v in self.translation)
        return {
            "x_mm": round(x, 6),
            "y_mm": round(y, 6),
            "z_mm": round(z, 6),
            "rx_rad": round(float(rv[0]), 9),
            "ry_rad": round(float(rv[1]), 9),
            "rz_rad": round(float(rv[2]), 9),
        }

    def document(self) -> dict[str, Any]:
        return {
            "rotation": [[float(v) for v in row] for row in self.rotation],
            "translation_mm": [float(v) for v in self.translation],
        }

    @classmethod
    def from_document(cls, doc: Any) -> RigidTransform:
        try:
            return cls.from_parts(doc["rotation"], doc["translation_mm"])
        except (KeyError, TypeError, ValueError) as error:
            raise InvalidInputError(f"not a rigid transform document ({error!r})") from None


def fit_rigid(
    source: Any, target: Any, *, max_rms_mm: float = DEFAULT_MAX_FIT_RMS_MM
) -> tuple[RigidTransform, FloatArray]:
    """The rigid transform (no scale) taking ``source`` points onto ``target`` points in the least-squares
    sense (Kabsch / Umeyama with the reflection fix), and the residual of each point (mm).

    Raises
    ------
    IllConditionedCalibrationError
        Fewer than 3 pairs.
    CollinearPointsError
        The points lie (nearly) on one line: the rotation about it is undetermined.
    CalibrationAccuracyError
        RMS residual above ``max_rms_mm`` (a mistyped point, or the table is not where it was touched).
    """
    src, dst = _as_points3(source), _as_points3(target)
    n = len(src)
    if len(dst) != n:
        raise InvalidInputError(f"{n} table points but {len(dst)} robot points: give them in pairs")
    if n < 3:
        raise IllConditionedCalibrationError(
            f"fitting the robot frame needs at least 3 touched points, got {n}", points=n
        )
    if not (np.isfinite(src).all() and np.isfinite(dst).all()):
        raise InvalidInputError("touched points must be finite numbers")
    for name, pts in (("table", src), ("robot", dst)):
        sv = np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False) / math.sqrt(n)
        ratio = float(sv[1] / sv[0]) if sv[0] > 0 else 0.0
        if ratio < MIN_TOUCH_SPREAD_RATIO:
            raise CollinearPointsError(
                f"the {n} touched {name} points are (nearly) collinear: RMS spread {sv[1]:.3g} mm across "
                f"their line vs {sv[0]:.3g} mm along it (ratio {ratio:.2g}, at least "
                f"{MIN_TOUCH_SPREAD_RATIO:g} needed)",
                points=n,
                spread_along=float(sv[0]),
                spread_across=float(sv[1]),
                ratio=ratio,
            )
    cs, cd = src.mean(axis=0), dst.mean(axis=0)
    M = (dst - cd).T @ (src - cs)
    U, _, Vt = np.linalg.svd(M)
    d = np.sign(np.linalg.det(U @ Vt)) or 1.0
    R = U @ np.diag([1.0, 1.0, d]) @ Vt
    t = cd - R @ cs
    transform = RigidTransform(R, t)
    residuals: FloatArray = np.linalg.norm(transform.apply(src) - dst, axis=1)
    rms = float(np.sqrt(np.mean(residuals**2)))
    if rms > max_rms_mm:
        worst = int(np.argmax(residuals))
        raise CalibrationAccuracyError(
            f"the table -> robot fit leaves an RMS residual of {rms:.3f} mm (worst point {worst}: "
            f"{residuals[worst]:.3f} mm), above the accepted {max_rms_mm:g} mm: check the touched points",
            rms_mm=rms,
            max_mm=float(residuals.max()),
            threshold_mm=max_rms_mm,
            worst_point=worst,
        )
    return transform, residuals


@dataclass(frozen=True)
class RobotFrame:
    """The table frame in the robot base frame, ``A_B_T``; how it was obtained and its fit residuals.

    ``source``: ``given`` (x, y, z, yaw typed in), ``fitted`` (touched points) or ``identity`` (not
    calibrated: base = table; URScript is refused for it).
    """

    table_to_base: RigidTransform
    source: str = "identity"
    fit_points: int = 0
    fit_rms_mm: float | None = None
    fit_max_mm: float | None = None

    @property
    def calibrated(self) -> bool:
        return self.source != "identity"

    def document(self) -> dict[str, Any]:
        A = self.table_to_base
        x, y, z = (float(v) for v in A.translation)
        return {
            "source": self.source,
            "table_to_base": A.document()
            | {"x_mm": x, "y_mm": y, "z_mm": z, "yaw_deg": round(math.degrees(A.yaw), 9)},
            "fit": None
            if self.source != "fitted"
            else {"points": self.fit_points, "rms_mm": self.fit_rms_mm, "max_mm": self.fit_max_mm},
        }

    @classmethod
    def from_document(cls, doc: Any) -> RobotFrame:
        try:
            fit = doc.get("fit") or {}
            return cls(
                RigidTransform.from_document(doc["table_to_base"]),
                str(doc["source"]),
                int(fit.get("points", 0)),
                fit.get("rms_mm"),
                fit.get("max_mm"),
            )
        except (KeyError, TypeError, AttributeError, ValueError) as error:
            raise InvalidInputError(f"not a robot frame document ({error!r})") from None


@dataclass(frozen=True)
class GripperMount:
    """The gripper on the flange: its centre (pins' tip level) at ``offset_mm`` in the flange frame and pin
    1 at ``pin1_yaw`` (rad) about the flange's z axis, counter-clockwise from the flange's x axis."""

    offset_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    pin1_yaw: float = 0.0

    def __post_init__(self) -> None:
        if not all(math.isfinite(v) and abs(v) <= 10_000 for v in (*self.offset_mm, self.pin1_yaw)):
            raise InvalidInputError("the gripper mount needs finite offset_mm (within 10 m) and pin1_yaw")

    @property
    def flange_to_tool(self) -> RigidTransform:
        """``A_F_P``: the tool (TCP) frame in the flange frame."""
        return RigidTransform(rot_z(self.pin1_yaw), np.asarray(self.offset_mm, dtype=np.float64))

    def document(self) -> dict[str, Any]:
        return {
            "offset_mm": [float(v) for v in self.offset_mm],
            "pin1_yaw_deg": round(math.degrees(self.pin1_yaw), 9),
        }

    @classmethod
    def from_document(cls, doc: Any) -> GripperMount:
        if doc is None:
            return cls()
        if not isinstance(doc, dict) or set(doc) - {"offset_mm", "pin1_yaw_deg"}:
            raise InvalidInputError('mount must be {"offset_mm": [x, y, z], "pin1_yaw_deg": angle}')
        offset = doc.get("offset_mm", [0.0, 0.0, 0.0])
        yaw = doc.get("pin1_yaw_deg", 0.0)
        try:
            values = tuple(float(v) for v in offset)
            if len(values) != 3 or isinstance(yaw, bool):
                raise ValueError
            return cls((values[0], values[1], values[2]), math.radians(float(yaw)))
        except (TypeError, ValueError):
            raise InvalidInputError(
                f"mount offset_mm must be [x, y, z] mm and pin1_yaw_deg a number, got {offset!r}, {yaw!r}"
            ) from None
