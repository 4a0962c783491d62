"""Pin configurations to execute for a caging-set section (SPEC §4).

Frames: X = (x, y, theta) is the object's pose in the gripper frame, p_gripper = R(theta) p_object +
(x, y). The gripper's pose in the object frame is the inverse: origin -R(-theta) (x, y), yaw -theta.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from app.core.caging import CagingResult, Section
from app.core.geometry import FloatArray, rotation
from app.core.grasping import axis_contacts
from app.errors import InvalidInputError

__all__ = ["Margins", "PinConfiguration", "pin_configurations", "section_margins"]

DEFAULT_CLEARANCE_MM = 2.0
DEFAULT_STROKE_MM = 150.0


@dataclass(frozen=True)
class Margins:
    """How far x (mm) and theta (rad) may err from a configuration and stay inside the section."""

    x_minus: float
    x_plus: float
    theta_minus: float
    theta_plus: float

    @property
    def x(self) -> float:
        return min(self.x_minus, self.x_plus)

    @property
    def theta(self) -> float:
        return min(self.theta_minus, self.theta_plus)


@dataclass(frozen=True)
class PinConfiguration:
    """A configuration to execute: where the pins touch, where they must start, and the margins.

    ``contact_opening_mm``: pin-centre separation of the (x, y) pairs at first contact, = (dx, dy) of
    g. ``start_opening_mm``: where each pair must stop before the squeeze, the contact opening plus
    twice the clearance; starting wider lets the first pair to touch shove the object (SPEC §4).
    ``pins_contact_gripper_mm`` and ``pins_start_gripper_mm``: (4, 2) pin centres, pins 1..4 on +x,
    +y, -x, -y. ``T_object_gripper``: the gripper's (x mm, y mm, yaw rad) in the object frame.
    """

    kind: str
    X: tuple[float, float, float]
    g: float
    contact_opening_mm: tuple[float, float]
    start_opening_mm: tuple[float, float]
    pins_contact_gripper_mm: FloatArray
    pins_start_gripper_mm: FloatArray
    T_object_gripper: tuple[float, float, float]
    margins: Margins
    fits_stroke: bool

    def pins_in_object_frame(self, pins_gripper_mm: FloatArray) -> FloatArray:
        """(4, 2) pin centres mapped from the gripper frame into the object frame (mm)."""
        x, y, theta = self.X
        local: FloatArray = (pins_gripper_mm - np.array([x, y])) @ rotation(theta)  # rows: R(-theta) p
        return local


def _pins(dx: float, dy: float) -> FloatArray:
    return np.array([[dx / 2, 0.0], [0.0, dy / 2], [-dx / 2, 0.0], [0.0, -dy / 2]])


def _interval_around(section: Section, axis: int, line_value: float, at: float) -> tuple[float, float]:
    """Extent of the section along a line through a point: returns (below, above) distances.

    ``axis`` 0: the line theta = line_value, measured in x; 1: the line x = line_value, in theta.
    Crossings of every ring edge with the line are collected; the point lies between two of them.
    """
    crossings = []
    for piece in section.pieces:
        for ring in (piece.exterior, *piece.holes):
            a = ring
            b = np.roll(ring, -1, axis=0)
            other = 1 - axis  # coordinate fixed by the line
            lo = np.minimum(a[:, other], b[:, other])
            hi = np.maximum(a[:, other], b[:, other])
            hit = (lo <= line_value) & (line_value < hi)
            t = (line_value - a[hit, other]) / (b[hit, other] - a[hit, other])
            crossings.extend(a[hit, axis] + t * (b[hit, axis] - a[hit, axis]))
    c = np.sort(np.asarray(crossings))
    below = c[c <= at]
    above = c[c > at]
    if not len(below) or not len(above):
        return 0.0, 0.0
    return float(at - below[-1]), float(above[0] - at)


def section_margins(section: Section, x: float, theta: float) -> Margins:
    xm, xp = _interval_around(section, 0, theta, x)
    tm, tp = _interval_around(section, 1, x, theta)
    return Margins(xm, xp, tm, tp)


def _most_tolerant(result: CagingResult) -> tuple[float, float]:
    """(x, theta) deepest inside the section in the normalised plane (x / l, theta)."""
    assert result.section is not None
    mask = result.section.mask
    padded = np.pad(mask, 1)  # the slice's own edge is outside
    depth = ndimage.distance_transform_edt(
        padded, sampling=(result.grid.dx / result.scale_mm, result.grid.dtheta)
    )[1:-1, 1:-1]
    ix, j = np.unravel_index(int(np.argmax(depth)), depth.shape)
    return float(result.grid.xs[ix]), float(result.section.thetas[j])


def _configuration(
    result: CagingResult, kind: str, X: tuple[float, float, float], clearance: float, stroke: float
) -> PinConfiguration:
    contacts = axis_contacts(result.polygon, np.array([X]), result.pin_radius)
    dx, dy = float(contacts.dx[0]), float(contacts.dy[0])
    x, y, theta = X
    assert result.section is not None
    start = (dx + 2 * clearance, dy + 2 * clearance)
    origin = -(rotation(-theta) @ np.array([x, y]))
    return PinConfiguration(
        kind=kind,
        X=X,
        g=dx + dy,
        contact_opening_mm=(dx, dy),
        start_opening_mm=start,
        pins_contact_gripper_mm=_pins(dx, dy),
        pins_start_gripper_mm=_pins(*start),
        T_object_gripper=(float(origin[0]), float(origin[1]), float(math.remainder(-theta, 2 * math.pi))),
        margins=section_margins(result.section, x, theta),
        fits_stroke=max(start) <= stroke,
    )


def pin_configurations(
    result: CagingResult,
    *,
    clearance_mm: float = DEFAULT_CLEARANCE_MM,
    stroke_mm: float = DEFAULT_STROKE_MM,
) -> list[PinConfiguration]:
    """The stable grasp X0 and the most tolerant start of the primary section (SPEC §4).

    Empty when there is no caging set. ``stroke_mm``: the gripper's largest pin-centre separation.
    """
    if not (math.isfinite(clearance_mm) and clearance_mm >= 0):
        raise InvalidInputError(f"clearance_mm must be >= 0, got {clearance_mm!r}")
    if not (math.isfinite(stroke_mm) and stroke_mm > 0):
        raise InvalidInputError(f"stroke_mm must be > 0, got {stroke_mm!r}")
    if result.primary is None or result.section is None:
        return []
    stable = _configuration(result, "stable", result.primary.X0, clearance_mm, stroke_mm)
    x_s, theta_s = _most_tolerant(result)
    tolerant = _configuration(result, "tolerant", (x_s, result.section.y0, theta_s), clearance_mm, stroke_mm)
    return [stable, tolerant]
