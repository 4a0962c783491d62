"""A URScript program that executes one grasp on a Universal Robots arm (sent to its script port).

The program is one ``def cagenet_grasp(): ... end`` block: a UR controller that receives it on its
primary/secondary client interface (port 30001/30002) runs it at once. Every line is explained in
docs/calibration.md. Units: URScript poses are metres and rotation vectors (rad), speeds m/s and
rad/s; this module converts from mm.

The gripper is driven through the controller's standard I/O (settings choose the channels):
analog outputs carry each pin pair's opening setpoint as a fraction of the stroke (0 closed, 1 fully
open), a rising "open" digital output moves the pins to the setpoints, and the "close" digital output
squeezes under the gripper's constant force.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any

from app.core.calibration.calibration import Calibration
from app.core.calibration.frames import RigidTransform, rotation_vector
from app.core.calibration.poses import Waypoint
from app.errors import InvalidInputError

__all__ = ["URSCRIPT_FUNCTIONS", "UrScriptOptions", "urscript_program"]

#: Every URScript function the program may call (the tests check against this list).
URSCRIPT_FUNCTIONS = frozenset(
    {"textmsg", "set_tcp", "set_standard_digital_out", "set_standard_analog_out", "movej", "movel", "sleep"}
)
_SAFE_TEXT = re.compile(r"[^A-Za-z0-9 ._:=,+/()-]")


@dataclass(frozen=True)
class UrScriptOptions:
    """Speeds, I/O channels and waits of the program (the service's ``ur_*`` settings)."""

    open_output: int = 0
    close_output: int = 1
    opening_analog_x: int = 0
    opening_analog_y: int = 1
    joint_speed_rad_s: float = 0.5
    joint_acceleration_rad_s2: float = 1.0
    linear_speed_mm_s: float = 100.0
    descent_speed_mm_s: float = 25.0
    linear_acceleration_mm_s2: float = 500.0
    open_wait_s: float = 1.0
    close_wait_s: float = 1.5

    def __post_init__(self) -> None:
        for name in ("open_output", "close_output"):
            if not 0 <= getattr(self, name) <= 7:
                raise InvalidInputError(f"{name} must be a standard digital output 0..7")
        if self.open_output == self.close_output:
            raise InvalidInputError("open_output and close_output must be different outputs")
        for name in ("opening_analog_x", "opening_analog_y"):
            if getattr(self, name) not in (0, 1):
                raise InvalidInputError(f"{name} must be a standard analog output, 0 or 1")
        if self.opening_analog_x == self.opening_analog_y:
            raise InvalidInputError("the two pin pairs need different analog outputs")
        for name in (
            "joint_speed_rad_s",
            "joint_acceleration_rad_s2",
            "linear_speed_mm_s",
            "descent_speed_mm_s",
            "linear_acceleration_mm_s2",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InvalidInputError(f"{name} must be > 0, got {value!r}")
        for name in ("open_wait_s", "close_wait_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0 <= value <= 60):
                raise InvalidInputError(f"{name} must be in [0, 60] s, got {value!r}")


def _f(v: float, nd: int = 6) -> str:
    text = f"{v:.{nd}f}"
    return "0." + "0" * nd if text.strip("-0.") == "" else text  # no "-0.000000"


def _pose(transform: RigidTransform) -> str:
    """A URScript pose literal p[x, y, z, rx, ry, rz] (m, rad)."""
    x, y, z = (float(v) / 1000 for v in transform.translation)
    rx, ry, rz = (float(v) for v in rotation_vector(transform.rotation))
    return f"p[{_f(x)}, {_f(y)}, {_f(z)}, {_f(rx)}, {_f(ry)}, {_f(rz)}]"


def _text(value: Any) -> str:
    return _SAFE_TEXT.sub("_", str(value))[:120]


def urscript_program(
    calibration: Calibration,
    waypoints: list[Waypoint],
    *,
    stroke_mm: float,
    options: UrScriptOptions,
    label: str = "",
) -> str:
    """The program for ``waypoints`` (from :func:`app.core.calibration.poses.grasp_waypoints`).

    Raises
    ------
    InvalidInputError
        The calibration has no robot frame, or a start opening exceeds the stroke.
    """
    if not calibration.robot.calibrated:
        raise InvalidInputError(
            "the calibration has no robot frame (table_to_base or touched_points): a program in table "
            "coordinates would send the arm to the wrong place"
        )
    if not (math.isfinite(stroke_mm) and stroke_mm > 0):
        raise InvalidInputError(f"stroke_mm must be > 0, got {stroke_mm!r}")
    by_name = {w.name: w for w in waypoints}
    missing = {"approach", "open", "descend", "close", "lift"} - set(by_name)
    if missing:
        raise InvalidInputError(f"the waypoints lack {sorted(missing)}")
    opening = by_name["open"].opening_mm
    assert opening is not None
    fractions = [o / stroke_mm for o in opening]
    if max(fractions) > 1:
        raise InvalidInputError(
            f"the start opening {opening[0]:.1f} x {opening[1]:.1f} mm exceeds the gripper's stroke "
            f"{stroke_mm:g} mm"
        )
    o = options
    v_lin, v_down = o.linear_speed_mm_s / 1000, o.descent_speed_mm_s / 1000
    a_lin = o.linear_acceleration_mm_s2 / 1000
    ident = " ".join(
        f"{k} {_text(v)}"
        for k, v in (
            ("calibration", calibration.name),
            ("version", calibration.version),
            ("sha256", calibration.sha256),
        )
        if v
    )
    lines = [
        "def cagenet_grasp():",
        f"  # cagenet caging grasp {_text(label)}".rstrip(),
        f"  # {ident or 'calibration not stored'}; robot frame {calibration.robot.source}",
        f'  textmsg("cagenet: {_text(label) or "grasp"}")',
        f"  set_tcp({_pose(calibration.mount.flange_to_tool)})",
        f"  set_standard_digital_out({o.close_output}, False)",
        f"  movej({_pose(by_name['approach'].tool)}, "
        f"a={_f(o.joint_acceleration_rad_s2, 4)}, v={_f(o.joint_speed_rad_s, 4)})",
        f"  set_standard_analog_out({o.opening_analog_x}, {_f(fractions[0], 5)})",
        f"  set_standard_analog_out({o.opening_analog_y}, {_f(fractions[1], 5)})",
        f"  set_standard_digital_out({o.open_output}, True)",
        f"  sleep({_f(o.open_wait_s, 3)})",
        f"  movel({_pose(by_name['descend'].tool)}, a={_f(a_lin, 4)}, v={_f(v_down, 4)})",
        f"  set_standard_digital_out({o.open_output}, False)",
        f"  set_standard_digital_out({o.close_output}, True)",
        f"  sleep({_f(o.close_wait_s, 3)})",
        f"  movel({_pose(by_name['lift'].tool)}, a={_f(a_lin, 4)}, v={_f(v_lin, 4)})",
        '  textmsg("cagenet: grasp done")',
        "end",
    ]
    return "\n".join(lines) + "\n"
