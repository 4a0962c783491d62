"""The squeeze in a rigid-body engine: pymunk (Chipmunk2D), independent of the grasping function g.

Scene, in the gripper frame (mm; the gripper is the world, fixed):

* the object: one dynamic body made of the polygon's convex pieces (``pymunk.autogeometry``'s exact
  convex decomposition), its centre of gravity at the area centroid, so that the body's position and
  angle are the configuration X = (x, y, theta). No gravity in the plane; the table is frictionless and
  its drag is the engine's velocity damping, strong enough that every body relaxes to its terminal
  velocity within a few steps: the motion is quasi-static (an overdamped gradient flow of the
  potential), not ballistic.
* four pins: circles of the pin radius, each on its own body sliding in a groove along its gripper
  axis (pins 1, 3 on x, pins 2, 4 on y), frictionless against the object.
* each pair is a symmetric linkage, a toggle: an auxiliary body (no shape, it touches nothing) slides
  along the *other* axis and is tied to both pins of the pair by rods of one length L (pin joints).
  Then a1^2 + c^2 = L^2 = a3^2 + c^2, so the pins stay at +-a: the pair has one degree of freedom, its
  opening, whatever pushes on either pin. This is a real mechanism (half of a lazy tongs), solved by
  the engine's own constraint solver; nothing here integrates anything. Between rest checks the rods
  are re-chosen to stay near 45 degrees (``_Scene._brace``): a toggle far from that passes the forces
  through huge rod tensions, which the iterative solver does not hold.
* each pin is pushed inward by the same constant force F. The work of the four forces is
  -F d(dx + dy), so at contact the potential is F g (SPEC §4).
* pins thinner than 0.5 % of l (point pins) are simulated at that radius (``min_pin_radius``).

Outcome: at rest when nothing moves by more than 2e-5 l a step over three windows of ten steps;
escaped when an axis slides off the object (g = inf at the pose, checked every window), a pair closes
on its stops, or the object leaves the gripper.

Start modes: ``"contact"`` puts each pair just outside first contact at X (the opening a suggested
start stops at), ``"far"`` opens both pairs equally wide, clear of the object wherever it is, and
lets them close together under the same force (equal speed while free): the first pair to touch
shoves the object before the other arrives, as a gripper without per-pair stops does.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from app.core.geometry import FloatArray, as_polygon, polygon_area
from app.core.grasping import axis_contacts, check_pin_radius
from app.errors import InvalidInputError, PhysicsUnavailableError

__all__ = [
    "PhysicsUnavailableError",
    "SimulationSettings",
    "SqueezeSimulation",
    "StartMode",
    "convex_pieces",
    "pymunk_version",
    "require_engine",
    "simulate_squeeze",
]

StartMode = Literal["contact", "far"]
START_MODES: tuple[StartMode, ...] = ("contact", "far")


def _pymunk() -> Any:
    try:
        import pymunk
    except ImportError as exc:  # pragma: no cover - exercised only without the optional group
        raise PhysicsUnavailableError(
            "the physics verification needs pymunk: pip install 'cagenet[physics]' (or pip install pymunk)"
        ) from exc
    return pymunk


def require_engine() -> None:
    """Raise ``PhysicsUnavailableError`` (with how to install it) unless pymunk imports."""
    _pymunk()


def pymunk_version() -> str | None:
    """The installed pymunk's version, None without it."""
    try:
        import pymunk
    except ImportError:  # pragma: no cover
        return None
    return str(pymunk.version)


@dataclass(frozen=True)
class SimulationSettings:
    """Numerical settings, all relative to the object's size l = sqrt(area).

    ``step_fraction``: how far a free pin travels per step, in l (sets F from the damping).
    ``retain``: fraction of every body's velocity kept per step (the damping; small = overdamped).
    ``contact_gap``: in the contact mode, how far outside first contact each pair starts, in l.
    ``far_clearance``: in the far mode, how far clear of the object's circumcircle the pins start, in l.
    ``rest_window``/``rest_windows``: the object is at rest when, over ``rest_windows`` successive
    windows of ``rest_window`` steps, it moves less than ``rest_tolerance`` l (and rad, times l for the
    angle) and both openings change less than that.
    ``max_steps``: give up (not at rest) after this many steps.
    ``iterations``: the engine's solver iterations per step. ``slop``: allowed contact overlap, in l.
    ``min_pin_radius``: thinner pins (point pins, radius 0) are simulated with this radius, in l: a point
    that overlaps the object by the slop is inside a convex piece, and the engine then pushes it out
    through the nearest edge, which may be a seam between two pieces: the pin slips into the object.
    """

    step_fraction: float = 3e-3
    retain: float = 0.3
    dt: float = 0.01
    contact_gap: float = 2e-3
    far_clearance: float = 0.05
    rest_window: int = 10
    rest_windows: int = 3
    rest_tolerance: float = 2e-5
    max_steps: int = 4000
    iterations: int = 10
    slop: float = 2e-4
    friction: float = 0.0
    min_pin_radius: float = 5e-3


DEFAULT_SETTINGS = SimulationSettings()


@dataclass(frozen=True)
class SqueezeSimulation:
    """Where one simulated squeeze ends.

    ``start`` and ``final``: the object's configuration X = (x mm, y mm, theta rad) in the gripper frame
    (theta wrapped to [-pi, pi)). ``openings``: the pins' centre separations (dx, dy) at the end;
    ``model_openings``: g's two terms at ``final`` for the simulated pins (``pin_radius``: the given
    radius, or ``min_pin_radius`` l for thinner pins): where the model says the pins touch, +inf when an
    axis misses the object. ``start_openings``: where the pairs started. ``at_rest``: the rest test
    held before ``max_steps``. ``escaped``: an axis slid off the object (g = inf at the pose), a
    pair closed on its inner stops, or the object left the gripper; ``escape_reason`` says which.
    ``asymmetry_mm``: the largest |a1 - a3| (or |a2 - a4|) seen, how well the linkage held.
    ``first_touch``: "x", "y" or "both" (within one window of ten steps), the pair that touched first
    (closed slower than a free pair); ``touch_config``: X when the second pair touched (the far mode's
    real start).
    """

    mode: StartMode
    pin_radius: float
    start: tuple[float, float, float]
    final: tuple[float, float, float]
    openings: tuple[float, float]
    model_openings: tuple[float, float]
    start_openings: tuple[float, float]
    at_rest: bool
    escaped: bool
    escape_reason: str
    steps: int
    sim_time_s: float
    wall_ms: float
    asymmetry_mm: float
    first_touch: str
    touch_config: tuple[float, float, float] | None

    @property
    def g_final(self) -> float:
        return self.model_openings[0] + self.model_openings[1]

    @property
    def opening_error_mm(self) -> float:
        """Largest |physical - model| opening at the end (inf when the model has no contact)."""
        return max(abs(a - b) for a, b in zip(self.openings, self.model_openings, strict=True))


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


def convex_pieces(polygon: FloatArray) -> list[FloatArray]:
    """The polygon (object frame, counter-clockwise) as convex pieces covering it exactly.

    Chipmunk's convex decomposition with zero tolerance (a convex polygon is one piece), each piece
    counter-clockwise, slivers of no area dropped: the engine aborts the process (a C assertion, not
    an exception) on a non-positive moment of inertia, so nothing degenerate may reach it.
    """
    _pymunk()
    import pymunk.autogeometry

    poly = as_polygon(polygon)
    area = abs(polygon_area(poly))
    closed = [(float(x), float(y)) for x, y in poly] + [(float(poly[0, 0]), float(poly[0, 1]))]
    pieces = []
    for hull in pymunk.autogeometry.convex_decomposition(closed, 0.0):
        piece = np.array([(v.x, v.y) for v in hull], dtype=np.float64)
        if len(piece) > 3 and np.allclose(piece[0], piece[-1]):
            piece = piece[:-1]  # the hulls come closed
        signed = polygon_area(piece) if len(piece) >= 3 else 0.0
        if abs(signed) <= 1e-9 * area:
            continue
        pieces.append(piece if signed > 0 else piece[::-1].copy())
    covered = sum(polygon_area(p) for p in pieces)
    if not pieces or abs(covered - area) > 1e-6 * area:
        raise InvalidInputError(
            f"the convex decomposition covers {covered:.6g} mm^2 of a {area:.6g} mm^2 polygon"
        )
    return pieces


# collision categories: pins touch the object only (not each other, not the linkages' bodies)
_OBJECT, _PIN = 0b01, 0b10
# the pins' inner stops, in l from the gripper centre: a pair this closed holds nothing
_INNER_STOP = 0.005


class _Scene:
    """One pymunk space: the object, four pins, two toggle linkages; the gripper frame is the world."""

    directions = ((1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0))

    def __init__(
        self,
        pieces: list[FloatArray],
        scale: float,
        pin_radius: float,
        start: tuple[float, float, float],
        half_openings: tuple[float, float],
        reach: float,
        settings: SimulationSettings,
    ) -> None:
        pm = _pymunk()
        space = pm.Space()
        space.gravity = (0.0, 0.0)
        space.iterations = settings.iterations
        space.damping = settings.retain ** (1.0 / settings.dt)  # velocity kept per second
        space.collision_slop = settings.slop * scale
        self.space = space
        # the object: unit mass, its moment about the area centroid (the body's origin) from the pieces
        total = sum(abs(polygon_area(p)) for p in pieces)
        moment = sum(
            abs(pm.moment_for_poly(abs(polygon_area(p)) / total, [tuple(v) for v in p])) for p in pieces
        )
        if not (math.isfinite(moment) and moment > 0):  # the engine would abort the process
            raise InvalidInputError(f"the object's moment of inertia is {moment!r}")
        body = pm.Body(1.0, moment)
        body.position = (start[0], start[1])
        body.angle = start[2]
        shapes = []
        for p in pieces:
            shape = pm.Poly(body, [tuple(v) for v in p])
            shape.friction = settings.friction
            shape.elasticity = 0.0
            shape.filter = pm.ShapeFilter(categories=_OBJECT, mask=_PIN)
            shapes.append(shape)
        space.add(body, *shapes)
        self.body = body
        # the force: a free pin (unit mass) settles at step_fraction * l per step under the damping
        dt = settings.dt
        self.force = settings.step_fraction * scale * (1.0 - settings.retain) / (dt * dt)
        static = space.static_body
        stroke = 2.0 * max(reach, *half_openings)
        inner = _INNER_STOP * scale
        self.pins: list[Any] = []
        for k, (ux, uy) in enumerate(self.directions):
            a = half_openings[k % 2]
            pin = pm.Body(1.0, math.inf)  # circles need not spin: frictionless, and no moment
            pin.position = (ux * a, uy * a)
            circle = pm.Circle(pin, pin_radius)
            circle.friction = settings.friction
            circle.elasticity = 0.0
            circle.filter = pm.ShapeFilter(categories=_PIN, mask=_OBJECT)
            groove = pm.GrooveJoint(static, pin, (ux * inner, uy * inner), (ux * stroke, uy * stroke), (0, 0))
            space.add(pin, circle, groove)
            self.pins.append(pin)
        # the toggles: pair x's auxiliary body slides on the y-axis, pair y's on the x-axis
        self.links: list[tuple[Any, Any, Any]] = []
        for pair in (0, 1):
            ox, oy = self.directions[1 - pair]
            aux = pm.Body(1.0, math.inf)  # no shape: it touches nothing
            slide = pm.GrooveJoint(
                static, aux, (ox * inner, oy * inner), (ox * 2 * stroke, oy * 2 * stroke), (0, 0)
            )
            rods = (pm.PinJoint(aux, self.pins[pair]), pm.PinJoint(aux, self.pins[pair + 2]))
            space.add(aux, slide, *rods)
            self.links.append((aux, *rods))
            self._brace(pair)

    def _brace(self, pair: int) -> None:
        """Set pair's rods to L = sqrt(2) a at its current half-opening a, the auxiliary body to c = a.

        A toggle transmits the pins' forces through rods at angle phi, sin(phi) = a / L: the rod
        tension is F / sin(phi), so as a pair closes far below L the engine's iterative solver no
        longer holds a1 = a3 (on an 87 mm bolt at a = 9 mm, L = 350 mm, the pins drifted 1.5 mm
        apart). Any L keeps the same constraint a1 = a3; re-choosing it when sin(phi) leaves
        [0.5, 0.9] keeps the rods near 45 degrees. The auxiliary body is massless in effect (no
        shape, no force on it): moving it to its new place changes nothing the object feels.
        """
        aux, rod1, rod3 = self.links[pair]
        h = self.halves()
        a = 0.5 * (h[pair] + h[pair + 2])
        ox, oy = self.directions[1 - pair]
        aux.position = (ox * a, oy * a)
        aux.velocity = (0.0, 0.0)
        rod1.distance = rod3.distance = math.sqrt(2.0) * a

    def run(self, steps: int, dt: float) -> None:
        """``steps`` engine steps, each pin pushed inward by F (the engine clears forces every step)."""
        for pair in (0, 1):
            h = self.halves()
            ratio = 0.5 * (h[pair] + h[pair + 2]) / self.links[pair][1].distance
            if not 0.5 <= ratio <= 0.9:
                self._brace(pair)
        pushes = [
            (pin, (-ux * self.force, -uy * self.force))
            for pin, (ux, uy) in zip(self.pins, self.directions, strict=True)
        ]
        step = self.space.step
        for _ in range(steps):
            for pin, f in pushes:
                pin.force = f
            step(dt)

    def halves(self) -> tuple[float, float, float, float]:
        """a1..a4: each pin's distance from the gripper centre along its axis."""
        p = [pin.position for pin in self.pins]
        return float(p[0].x), float(p[1].y), float(-p[2].x), float(-p[3].y)

    def pose(self) -> tuple[float, float, float]:
        pos = self.body.position
        return float(pos.x), float(pos.y), float(self.body.angle)


def simulate_squeeze(
    polygon: FloatArray,
    start: tuple[float, float, float],
    pin_radius: float = 0.0,
    mode: StartMode = "contact",
    settings: SimulationSettings = DEFAULT_SETTINGS,
    *,
    pieces: list[FloatArray] | None = None,
) -> SqueezeSimulation:
    """Squeeze the object from X = ``start`` (x mm, y mm, theta rad) until it rests or escapes.

    ``polygon``: (N, 2) mm in the object frame (origin at its area centroid, counter-clockwise), as
    ``CagingResult.polygon``. ``pieces``: its ``convex_pieces``, when the caller reuses them.
    """
    t0 = time.perf_counter()
    rho = check_pin_radius(pin_radius)
    if mode not in START_MODES:
        raise InvalidInputError(f"start mode must be one of {START_MODES}, got {mode!r}")
    poly = np.ascontiguousarray(polygon, dtype=np.float64)
    if pieces is None:
        pieces = convex_pieces(poly)
    X = (float(start[0]), float(start[1]), float(start[2]))
    if not all(math.isfinite(v) for v in X):
        raise InvalidInputError(f"the start configuration must be finite, got {start!r}")
    scale = math.sqrt(abs(polygon_area(poly)))
    rho = max(rho, settings.min_pin_radius * scale)
    offset = math.hypot(X[0], X[1])
    reach = float(np.hypot(poly[:, 0], poly[:, 1]).max()) + rho + offset  # the object's farthest point
    if mode == "contact":
        contacts = axis_contacts(poly, np.array([X]), rho)
        dx0, dy0 = float(contacts.dx[0]), float(contacts.dy[0])
        if not (math.isfinite(dx0) and math.isfinite(dy0)):
            return _infeasible(mode, rho, X, t0)
        gap = settings.contact_gap * scale
        halves = (dx0 / 2 + gap, dy0 / 2 + gap)
    else:
        h = reach + settings.far_clearance * scale
        halves = (h, h)
    scene = _Scene(pieces, scale, rho, X, halves, reach + scale, settings)
    collapsed = 3 * _INNER_STOP * scale  # an opening this small: the pins reached their stops
    window = settings.rest_window
    tol = settings.rest_tolerance * scale * window
    touch_below = settings.step_fraction * scale * window  # a free pair closes 2x this per window
    last_pose, last_half = scene.pose(), scene.halves()
    quiet = steps = 0
    asym = 0.0
    escaped, reason, at_rest = False, "", False
    touched: dict[str, int] = {}
    touch_config: tuple[float, float, float] | None = None
    while steps < settings.max_steps:
        scene.run(window, settings.dt)
        steps += window
        pose, half = scene.pose(), scene.halves()
        asym = max(asym, abs(half[0] - half[2]), abs(half[1] - half[3]))
        for name, i in (("x", 0), ("y", 1)):
            closed = (last_half[i] - half[i]) + (last_half[i + 2] - half[i + 2])
            if name not in touched and closed < touch_below:
                touched[name] = steps
        if touch_config is None and len(touched) == 2:
            touch_config = (pose[0], pose[1], _wrap(pose[2]))
        if not math.isfinite(float(axis_contacts(poly, np.array([pose]), rho).g[0])):
            escaped, reason = True, "an axis slid off the object"
            break
        if min(half[0] + half[2], half[1] + half[3]) < collapsed:
            escaped, reason = True, "a pair closed on its stops"
            break
        if math.hypot(pose[0], pose[1]) > reach + scale:
            escaped, reason = True, "the object left the gripper"
            break
        move = max(
            abs(pose[0] - last_pose[0]),
            abs(pose[1] - last_pose[1]),
            abs(pose[2] - last_pose[2]) * scale,
            *(abs(a - b) for a, b in zip(half, last_half, strict=True)),
        )
        quiet = quiet + 1 if move < tol else 0
        last_pose, last_half = pose, half
        if quiet >= settings.rest_windows:
            at_rest = True
            break
    pose, half = scene.pose(), scene.halves()
    final = (pose[0], pose[1], _wrap(pose[2]))
    model = axis_contacts(poly, np.array([final]), rho)
    model_openings = (float(model.dx[0]), float(model.dy[0]))
    if not escaped and not all(math.isfinite(v) for v in model_openings):
        escaped, reason = True, "an axis slid off the object"
    if len(touched) == 2:
        first = "both" if touched["x"] == touched["y"] else min(touched, key=lambda k: touched[k])
    else:
        first = next(iter(touched), "none")
    return SqueezeSimulation(
        mode=mode,
        pin_radius=rho,
        start=X,
        final=final,
        openings=(half[0] + half[2], half[1] + half[3]),
        model_openings=model_openings,
        start_openings=(2 * halves[0], 2 * halves[1]),
        at_rest=at_rest and not escaped,
        escaped=escaped,
        escape_reason=reason,
        steps=steps,
        sim_time_s=steps * settings.dt,
        wall_ms=1e3 * (time.perf_counter() - t0),
        asymmetry_mm=asym,
        first_touch=first,
        touch_config=touch_config,
    )


def _infeasible(mode: StartMode, rho: float, X: tuple[float, float, float], t0: float) -> SqueezeSimulation:
    inf = (math.inf, math.inf)
    return SqueezeSimulation(
        mode,
        rho,
        X,
        X,
        inf,
        inf,
        inf,
        False,
        True,
        "an axis misses the object at the start",
        0,
        0.0,
        1e3 * (time.perf_counter() - t0),
        0.0,
        "none",
        None,
    )
