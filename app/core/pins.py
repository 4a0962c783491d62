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
from app.core.squeeze import SqueezeOutcome, classify_squeeze, squeeze
from app.errors import InvalidInputError

__all__ = ["Margins", "PinConfiguration", "pin_configurations", "section_margins"]

DEFAULT_CLEARANCE_MM = 2.0
DEFAULT_STROKE_MM = 150.0
MAX_LENGTH_MM = 1e6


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
    ``squeeze``: where the quasi-static squeeze from X ends, checked against the stable grasp
    (``squeeze_final`` is the configuration it ends at).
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
    squeeze: SqueezeOutcome
    squeeze_final: tuple[float, float, float]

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
    crossings: list[float] = []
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


def section_margins(section: Section, x: float, theta: float, full_turn: bool = False) -> Margins:
    """Margins measured on the section's outline along the lines through (x, theta).

    ``full_turn``: the section holds every theta at this x, so any orientation error is tolerated (the
    outline's edge at theta0 +- pi is the unwrap seam, not a boundary).
    """
    xm, xp = _interval_around(section, 0, theta, x)
    tm, tp = (math.pi, math.pi) if full_turn else _interval_around(section, 1, x, theta)
    return Margins(xm, xp, tm, tp)


def _most_tolerant(result: CagingResult) -> tuple[int, int]:
    """(ix, column) of the section cell deepest inside it in the normalised plane (x / l, theta).

    theta is periodic: the mask is padded around in theta (its x edges count as outside). Among cells
    of equal depth the one nearest X0 wins, so a flat-bottomed section does not report a corner.
    """
    assert result.section is not None and result.primary is not None
    mask = result.section.mask
    nt = mask.shape[1]
    half = nt // 2
    padded = np.pad(np.pad(mask, ((0, 0), (half, half)), mode="wrap"), ((1, 1), (0, 0)))
    scale = result.scale_mm
    depth = ndimage.distance_transform_edt(padded, sampling=(result.grid.dx / scale, result.grid.dtheta))
    depth = depth[1:-1, half : half + nt]
    ix0, j0 = result.primary.cell[0], nt // 2
    ii, jj = np.nonzero(depth >= depth.max() * (1 - 1e-9))
    nearest = np.argmin(((ii - ix0) * result.grid.dx / scale) ** 2 + ((jj - j0) * result.grid.dtheta) ** 2)
    return int(ii[nearest]), int(jj[nearest])


def _configuration(
    result: CagingResult, kind: str, cell: tuple[int, int], clearance: float, stroke: float
) -> PinConfiguration:
    """The configuration at section cell (ix, column)."""
    assert result.section is not None and result.primary is not None
    ix, j = cell
    x, y = float(result.grid.xs[ix]), result.section.y0
    theta_unwrapped = float(result.section.thetas[j])
    theta = math.remainder(theta_unwrapped, 2 * math.pi)
    X = (x, y, theta)
    contacts = axis_contacts(result.polygon, np.array([X]), result.pin_radius)
    dx, dy = float(contacts.dx[0]), float(contacts.dy[0])
    descent = squeeze(result.polygon, X, result.grid, result.pin_radius)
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
        margins=section_margins(result.section, x, theta_unwrapped, bool(result.section.mask[ix].all())),
        fits_stroke=max(start) <= stroke,
        squeeze=classify_squeeze(descent, result.primary, result.grid, result.tolerance),
        squeeze_final=descent.final,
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
    if not (math.isfinite(clearance_mm) and 0 <= clearance_mm <= MAX_LENGTH_MM):
        raise InvalidInputError(f"clearance_mm must be in [0, {MAX_LENGTH_MM:g}], got {clearance_mm!r}")
    if not (math.isfinite(stroke_mm) and 0 < stroke_mm <= MAX_LENGTH_MM):
        raise InvalidInputError(f"stroke_mm must be in (0, {MAX_LENGTH_MM:g}], got {stroke_mm!r}")
    if result.primary is None or result.section is None:
        return []
    stable_cell = (result.primary.cell[0], len(result.section.thetas) // 2)
    stable = _configuration(result, "stable", stable_cell, clearance_mm, stroke_mm)
    tolerant = _configuration(result, "tolerant", _most_tolerant(result), clearance_mm, stroke_mm)
    return [stable, tolerant]
