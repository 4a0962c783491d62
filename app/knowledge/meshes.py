"""The built-in objects as triangle meshes, in mm, built in code (no files, no boolean engine).

Every mesh is a closed, outward-oriented surface (or a union of such components that meet face to
face), so that trimesh's centre of mass and stable poses are meaningful. Solids are made of three
boolean-free constructions: extrusions of shapely polygons (holes allowed), surfaces of revolution of a
closed (r, z) profile, and convex hulls of point sets. Where two components must join (a handle on a
cup wall) they overlap by a fraction of a millimetre: the overlap's volume is counted twice by the mass
properties (well under 1 % of the object's volume) and is invisible in the top-down silhouettes, which
are unions.

Sets:

* ``paper``: the paper's four training objects (polyhedral block, cup with handle, hexagon-head bolt,
  piston with its pin boss);
* ``novel``: the paper's test objects (computer mouse, mug, knife);
* ``parts``: 28 common parts generated parametrically (nuts, washers, gears, brackets, profiles, tools,
  bottles, boxes...); the ``extended`` knowledge base is ``paper`` + ``parts``.

An object may be given by several instances (``ObjectSpec.instances``): the hexagon-head bolt rests in
only two distinct ways (on its head or tip, which look alike from above, and on its side), so the
paper's "at least 4 views" come from three lengths of the same M10 bolt: three side views and the
head-on hexagon they share (merged into one view by the knowledge base).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import trimesh
from numpy.typing import NDArray
from shapely.geometry import Point, Polygon
from shapely.ops import unary_union

from app.errors import InvalidInputError

FloatArray = NDArray[np.float64]

__all__ = [
    "NOVEL",
    "PAPER",
    "PARTS",
    "SETS",
    "ObjectSpec",
    "builtin_objects",
]

SECTIONS = 64  # facets of a round surface


@dataclass(frozen=True)
class ObjectSpec:
    """A built-in object: a name, what it is, and one or more mesh instances (mm)."""

    name: str
    description: str
    instances: tuple[tuple[str, trimesh.Trimesh], ...]


# ---------------------------------------------------------------------------------------------------
# construction helpers


def _rx(angle: float) -> FloatArray:
    """4 x 4 homogeneous rotation about the x-axis (y towards z)."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1]], dtype=np.float64)


def _ry(angle: float) -> FloatArray:
    """4 x 4 homogeneous rotation about the y-axis (z towards x)."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, 0], [0, 0, 0, 1]], dtype=np.float64)


def _moved(
    mesh: trimesh.Trimesh, matrix: FloatArray | None = None, offset: Sequence[float] = (0, 0, 0)
) -> trimesh.Trimesh:
    out = mesh.copy()
    if matrix is not None:
        out.apply_transform(matrix)
    out.apply_translation(np.asarray(offset, dtype=np.float64))
    return out


def _prism(outline: Polygon, height: float, z0: float = 0.0) -> trimesh.Trimesh:
    """``outline`` (a shapely polygon in the xy plane, holes allowed) extruded from z0 to z0 + height."""
    mesh = trimesh.creation.extrude_polygon(outline, height)
    return _moved(mesh, offset=(0.0, 0.0, z0))


def _revolved(profile_rz: Sequence[tuple[float, float]], sections: int = SECTIONS) -> trimesh.Trimesh:
    """Solid of revolution about z of a closed (r, z) profile that starts and ends on the axis."""
    return trimesh.creation.revolve(np.asarray(profile_rz, dtype=np.float64), sections=sections)


def _cylinder(radius: float, z0: float, z1: float, sections: int = SECTIONS) -> trimesh.Trimesh:
    mesh = trimesh.creation.cylinder(radius=radius, height=z1 - z0, sections=sections)
    return _moved(mesh, offset=(0.0, 0.0, 0.5 * (z0 + z1)))


def _box(x0: float, x1: float, y0: float, y1: float, z0: float, z1: float) -> trimesh.Trimesh:
    mesh = trimesh.creation.box(extents=(x1 - x0, y1 - y0, z1 - z0))
    return _moved(mesh, offset=(0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.5 * (z0 + z1)))


def _hull(points: FloatArray) -> trimesh.Trimesh:
    hull: trimesh.Trimesh = trimesh.convex.convex_hull(points)
    return hull


def _join(*parts: trimesh.Trimesh) -> trimesh.Trimesh:
    joined = trimesh.util.concatenate(list(parts))
    if not isinstance(joined, trimesh.Trimesh):  # pragma: no cover - meshes concatenate to a mesh
        raise TypeError(f"concatenating meshes gave a {type(joined).__name__}")
    return joined


def _regular(
    n: int, circumradius: float, phase: float = 0.0, centre: tuple[float, float] = (0, 0)
) -> Polygon:
    a = phase + 2 * math.pi * np.arange(n) / n
    return Polygon(np.stack([centre[0] + circumradius * np.cos(a), centre[1] + circumradius * np.sin(a)], 1))


def _hexagon(across_flats: float, centre: tuple[float, float] = (0, 0)) -> Polygon:
    """Flats at top and bottom (normal +-y)."""
    return _regular(6, across_flats / math.sqrt(3), 0.0, centre)


def _disc(radius: float, centre: tuple[float, float] = (0, 0), n: int = SECTIONS) -> Polygon:
    return _regular(n, radius, 0.0, centre)


def _with_hole(outline: Polygon, hole_radius: float, centre: tuple[float, float] = (0, 0)) -> Polygon:
    hole = _disc(hole_radius, centre, 32)
    return Polygon(outline.exterior.coords, [list(hole.exterior.coords)[::-1]])


def _ellipse_arc(cx: float, cz: float, a: float, b: float, n: int = 24) -> list[tuple[float, float]]:
    """Points of the right half of an ellipse (x >= cx), bottom to top."""
    t = np.linspace(-math.pi / 2, math.pi / 2, n)
    return [(cx + a * math.cos(v), cz + b * math.sin(v)) for v in t]


def _handle(
    wall: Callable[[float], float], z_low: float, z_high: float, reach: float, bar: float, thickness: float
) -> trimesh.Trimesh:
    """A D-shaped handle on a wall of radius ``wall(z)``, in the xz plane at y = 0.

    The handle's outer edge reaches x = ``reach``; its bar is ``bar`` wide in the plane and
    ``thickness`` across (y). It is cut along the wall 0.4 mm inside it, so that it joins the wall
    without a gap (on a round wall of radius ~20 mm the chord of a 8 mm wide handle sags 0.4 mm).
    """
    zc, b_out = 0.5 * (z_low + z_high), 0.5 * (z_high - z_low)
    xc = wall(zc) - 1.0
    a_out = reach - xc
    outer = Polygon([(xc - 5.0, z_low), *_ellipse_arc(xc, zc, a_out, b_out), (xc - 5.0, z_high)])
    inner = Polygon(
        [(xc - 5.0, z_low + bar), *_ellipse_arc(xc, zc, a_out - bar, b_out - bar), (xc - 5.0, z_high - bar)]
    )
    z_pad = 5.0
    outside_wall = Polygon(
        [
            (wall(z_low - z_pad) - 0.4, z_low - z_pad),
            (reach + 10.0, z_low - z_pad),
            (reach + 10.0, z_high + z_pad),
            (wall(z_high + z_pad) - 0.4, z_high + z_pad),
        ]
    )
    shape = outer.difference(inner).intersection(outside_wall)
    if shape.geom_type != "Polygon":  # pragma: no cover - the parameters above always give one piece
        raise InvalidInputError(f"handle outline is a {shape.geom_type}")
    slab = trimesh.creation.extrude_polygon(shape, thickness)
    # polygon (x, z) in the xy plane -> the xz plane; the extrusion (+z) becomes -y, then centre it
    return _moved(slab, _rx(math.pi / 2), (0.0, thickness / 2, 0.0))


# ---------------------------------------------------------------------------------------------------
# the paper's training objects


def polyhedral_block() -> trimesh.Trimesh:
    """A 60 x 40 x 30 mm block with a sloped top end (down to 16 mm) and one vertical edge chamfered
    12 mm: no two faces alike, so each resting face gives its own silhouette."""
    slope = (30.0 - 16.0) / (60.0 - 38.0)
    points = [
        (0, 0, 0), (60, 0, 0), (60, 28, 0), (48, 40, 0), (0, 40, 0),
        (0, 0, 30), (38, 0, 30), (38, 40, 30), (0, 40, 30),
        (60, 0, 16), (60, 28, 16), (48, 40, 30 - slope * (48 - 38)),
    ]  # fmt: skip
    return _hull(np.asarray(points, dtype=np.float64))


def cup() -> trimesh.Trimesh:
    """A tapered cup, 40 mm across the foot and 50 across the rim, 60 high, 3 mm wall and 4 mm base,
    with a D handle from 10 to 50 mm height reaching 40 mm from the axis (the golden ``cup_side``)."""

    def wall(z: float) -> float:
        return 20.0 + 5.0 * z / 60.0

    body = _revolved([(0, 0), (20, 0), (25, 60), (22, 60), (wall(4.0) - 3.0, 4), (0, 4)])
    return _join(body, _handle(wall, 10.0, 50.0, reach=40.0, bar=6.0, thickness=8.0))


def hex_bolt(
    length: float = 50.0, thread: float = 10.0, across_flats: float = 16.0, head: float = 6.4
) -> trimesh.Trimesh:
    """ISO 4017 hexagon-head bolt, M10 by default: 16 mm across flats, 6.4 mm head, 10 mm shank."""
    head_mesh = _prism(_hexagon(across_flats), head)
    shank = _cylinder(thread / 2, head, head + length, sections=48)
    return _join(head_mesh, shank)


def piston() -> trimesh.Trimesh:
    """A 50 mm piston, 45 high, with its pin boss below the skirt (15 x 20 x 40 mm, the golden ``piston``
    side view) and the 12 mm wrist pin's ends standing 5 mm out of the boss on both sides."""
    body = _cylinder(25.0, 0.0, 45.0)
    boss = _box(-7.5, 7.5, -10.0, 10.0, -40.0, 0.0)
    pin_axis = _rx(math.pi / 2)  # cylinder axis z -> y
    pin = trimesh.creation.cylinder(radius=6.0, height=5.0, sections=32)
    ends = [_moved(pin, pin_axis, (0.0, side * 12.5, -28.0)) for side in (-1.0, 1.0)]
    return _join(body, boss, *ends)


# ---------------------------------------------------------------------------------------------------
# the paper's novel objects


def computer_mouse() -> trimesh.Trimesh:
    """A 115 x 62 x 38 mm mouse: an egg-shaped footprint (wider at the back) under a dome whose top is
    at a third of the length from the back; convex."""
    length, width, height = 115.0, 62.0, 38.0
    a = length / 2
    xs = np.linspace(-a, a, 41)
    rows: list[FloatArray] = []
    for x in xs:
        half = 0.5 * width * math.sqrt(max(1.0 - (x / a) ** 2, 0.0)) * (1.0 - 0.12 * x / a)
        ys = np.linspace(-half, half, 17)
        peak = -a / 3
        span = a + abs(peak) if x < peak else a - peak
        along = max(1.0 - ((x - peak) / (span * 1.02)) ** 2, 0.0)
        across = np.clip(1.0 - (ys / max(half * 1.05, 1e-9)) ** 2, 0.0, None)
        z = height * np.sqrt(along * across)
        rows.append(np.stack([np.full_like(ys, x), ys, z], 1))
        rows.append(np.stack([np.full_like(ys, x), ys, np.zeros_like(ys)], 1))
    return _hull(np.concatenate(rows))


def mug() -> trimesh.Trimesh:
    """An 80 mm mug, 95 high, 4 mm wall, 6 mm base, with a handle 12 mm thick reaching 25 mm out
    (the golden ``mug_top``) between 15 and 80 mm height."""

    def wall(z: float) -> float:
        return 40.0

    body = _revolved([(0, 0), (40, 0), (40, 95), (36, 95), (36, 6), (0, 6)])
    return _join(body, _handle(wall, 15.0, 80.0, reach=65.0, bar=10.0, thickness=12.0))


def knife() -> trimesh.Trimesh:
    """A kitchen knife: 150 x 20 mm blade, 2 mm thick, tip tapered over 35 mm to the spine, and a
    90 x 25 x 18 mm handle (the golden ``knife``)."""
    blade = _prism(Polygon([(0, -10), (115, -10), (150, 10), (0, 10)]), 2.0, -1.0)
    handle = _box(-90.0, 0.0, -12.5, 12.5, -9.0, 9.0)
    return _join(blade, handle)


# ---------------------------------------------------------------------------------------------------
# common parts, parametric


def hex_nut(across_flats: float = 18.0, height: float = 10.8, bore: float = 12.0) -> trimesh.Trimesh:
    """ISO 4032 hexagon nut (M12 by default)."""
    return _prism(_with_hole(_hexagon(across_flats), bore / 2), height)


def square_nut(side: float = 13.0, height: float = 6.5, bore: float = 8.0) -> trimesh.Trimesh:
    """DIN 557 square nut (M8 by default)."""
    h = side / 2
    return _prism(_with_hole(Polygon([(-h, -h), (h, -h), (h, h), (-h, h)]), bore / 2), height)


def washer(outer: float = 30.0, inner: float = 17.0, thickness: float = 3.0) -> trimesh.Trimesh:
    """ISO 7089 flat washer (M16 by default)."""
    return _prism(_with_hole(_disc(outer / 2), inner / 2), thickness)


def spur_gear(
    teeth: int = 16, module: float = 2.5, width: float = 10.0, bore: float = 8.0
) -> trimesh.Trimesh:
    """A spur gear with trapezoidal teeth: tip radius m (z + 2) / 2, root radius m (z - 2.5) / 2."""
    r_tip = module * (teeth + 2) / 2
    r_root = module * (teeth - 2.5) / 2
    pitch = 2 * math.pi / teeth
    points = []
    for k in range(teeth):
        a = k * pitch
        for frac, r in ((0.0, r_root), (0.2, r_root), (0.35, r_tip), (0.65, r_tip), (0.8, r_root)):
            points.append((r * math.cos(a + frac * pitch), r * math.sin(a + frac * pitch)))
    return _prism(_with_hole(Polygon(points), bore / 2), width)


def pliers(length: float = 180.0, thickness: float = 12.0) -> trimesh.Trimesh:
    """Combination pliers, closed: a tapered nose, the pivot and two splayed handles, as one plate."""
    s = length / 180.0
    jaw = Polygon(
        [(0, -12 * s), (20 * s, -9 * s), (70 * s, -3 * s), (70 * s, 3 * s), (20 * s, 9 * s), (0, 12 * s)]
    )
    pivot = Point(0, 0).buffer(13 * s, 16)
    handles = [
        Polygon(
            [
                (-2 * s, sign * 1 * s),
                (-110 * s, sign * 14 * s),
                (-110 * s, sign * 28 * s),
                (-2 * s, sign * 11 * s),
            ]
        )
        for sign in (-1.0, 1.0)
    ]
    outline = unary_union([jaw, pivot, *handles])
    return _prism(outline, thickness)


def wrench(length: float = 150.0, opening: float = 13.0, thickness: float = 5.0) -> trimesh.Trimesh:
    """An open-end spanner: a 14 mm shank between a slotted head (jaw opening ``opening``, at 15 deg)
    and a ring end."""
    shank = Polygon([(0, -7), (length, -7), (length, 7), (0, 7)])
    head = Point(0, 0).buffer(opening * 1.25, 24)
    ring = Point(length, 0).buffer(opening, 24)
    a = math.radians(15.0)
    direction = np.array([-math.cos(a), math.sin(a)])
    normal = np.array([-direction[1], direction[0]])
    mouth_end = direction * 3 * opening
    slot = Polygon(
        [
            tuple(normal * opening / 2),
            tuple(mouth_end + normal * opening / 2),
            tuple(mouth_end - normal * opening / 2),
            tuple(-normal * opening / 2),
        ]
    ).union(Point(0, 0).buffer(opening / 2, 16))
    outline = unary_union([shank, head, ring]).difference(slot)
    return _prism(outline, thickness)


def screwdriver(handle_length: float = 100.0, shaft_length: float = 100.0) -> trimesh.Trimesh:
    """A screwdriver: a 12-sided 28 mm handle and a 6 mm shaft."""
    handle = _cylinder(14.0, 0.0, handle_length, sections=12)
    shaft = _cylinder(3.0, handle_length, handle_length + shaft_length, sections=24)
    return _join(handle, shaft)


def bottle(diameter: float = 65.0, height: float = 200.0) -> trimesh.Trimesh:
    """A 500 ml bottle: body, shoulder, 25 mm neck and a 28 mm cap (solid of revolution)."""
    r = diameter / 2
    body_top = 0.72 * height
    neck = 0.88 * height
    profile = [
        (0, 0),
        (r, 0),
        (r, body_top),
        (12.5, neck),
        (12.5, height - 14),
        (14.0, height - 14),
        (14.0, height),
        (0, height),
    ]
    return _revolved(profile)


def jar(diameter: float = 80.0, height: float = 90.0) -> trimesh.Trimesh:
    """A jar with a lid 4 mm wider than its body."""
    r = diameter / 2
    return _revolved([(0, 0), (r, 0), (r, height - 15), (r + 2, height - 15), (r + 2, height), (0, height)])


def carton(x: float = 120.0, y: float = 80.0, z: float = 50.0) -> trimesh.Trimesh:
    """A closed cardboard box (solid)."""
    return _box(0.0, x, 0.0, y, 0.0, z)


def tin_can(diameter: float = 73.0, height: float = 110.0) -> trimesh.Trimesh:
    """A food can with rolled rims 1.5 mm proud of the body."""
    r = diameter / 2
    return _revolved(
        [
            (0, 0),
            (r + 1.5, 0),
            (r + 1.5, 4),
            (r, 5),
            (r, height - 5),
            (r + 1.5, height - 4),
            (r + 1.5, height),
            (0, height),
        ]
    )


def tube(outer: float = 40.0, inner: float = 32.0, length: float = 100.0) -> trimesh.Trimesh:
    """A length of pipe."""
    return _prism(_with_hole(_disc(outer / 2), inner / 2), length)


def hinge(
    length: float = 60.0, leaf: float = 36.0, thickness: float = 2.0, knuckle: float = 4.0
) -> trimesh.Trimesh:
    """A butt hinge lying open: two leaves either side of the knuckle."""
    pin = _moved(
        trimesh.creation.cylinder(radius=knuckle, height=length, sections=32),
        _ry(math.pi / 2),
        (length / 2, 0.0, knuckle),
    )
    leaves = [
        _box(0.0, length, lo, hi, 0.0, thickness)
        for lo, hi in ((knuckle, knuckle + leaf), (-knuckle - leaf, -knuckle))
    ]
    return _join(pin, *leaves)


def allen_key(across_flats: float = 6.0, long_arm: float = 100.0, short_arm: float = 30.0) -> trimesh.Trimesh:
    """A hexagon key: two hexagonal bars at a right angle, the short one standing on a flat of the long."""
    hexagon = _regular(6, across_flats / math.sqrt(3), math.pi / 6)  # flats normal to +-x after rotation
    long_bar = _moved(_prism(hexagon, long_arm), _ry(math.pi / 2))  # along +x, centred on y = z = 0
    short_bar = _moved(
        _prism(_hexagon(across_flats), short_arm),
        _rx(-math.pi / 2),
        (across_flats / math.sqrt(3), across_flats / 2, 0.0),
    )
    return _join(long_bar, short_bar)


def _profile_bar(outline: Polygon, length: float) -> trimesh.Trimesh:
    """A constant cross-section (given in the xz plane as x, z) extruded ``length`` along y."""
    return _moved(trimesh.creation.extrude_polygon(outline, length), _rx(math.pi / 2), (0.0, length / 2, 0.0))


def l_bracket(
    leg_a: float = 50.0, leg_b: float = 40.0, thickness: float = 5.0, width: float = 30.0
) -> trimesh.Trimesh:
    t = thickness
    return _profile_bar(Polygon([(0, 0), (leg_a, 0), (leg_a, t), (t, t), (t, leg_b), (0, leg_b)]), width)


def t_profile(
    flange: float = 40.0, web: float = 40.0, thickness: float = 5.0, length: float = 80.0
) -> trimesh.Trimesh:
    h, t = flange / 2, thickness / 2
    outline = Polygon(
        [
            (-h, web - 2 * t),
            (-t, web - 2 * t),
            (-t, 0),
            (t, 0),
            (t, web - 2 * t),
            (h, web - 2 * t),
            (h, web),
            (-h, web),
        ]
    )
    return _profile_bar(outline, length)


def u_channel(
    width: float = 40.0, height: float = 25.0, thickness: float = 4.0, length: float = 70.0
) -> trimesh.Trimesh:
    w, t = width / 2, thickness
    outline = Polygon(
        [
            (-w, 0),
            (w, 0),
            (w, height),
            (w - t, height),
            (w - t, t),
            (-w + t, t),
            (-w + t, height),
            (-w, height),
        ]
    )
    return _profile_bar(outline, length)


def z_bracket(
    flange: float = 30.0, web: float = 40.0, thickness: float = 5.0, width: float = 25.0
) -> trimesh.Trimesh:
    t = thickness
    outline = Polygon(
        [
            (0, 0),
            (flange, 0),
            (flange, web - t),
            (2 * flange - t, web - t),
            (2 * flange - t, web),
            (flange - t, web),
            (flange - t, t),
            (0, t),
        ]
    )
    return _profile_bar(outline, width)


def cross_plate(span: float = 60.0, arm: float = 15.0, thickness: float = 8.0) -> trimesh.Trimesh:
    h, a = span / 2, arm / 2
    outline = Polygon(
        [
            (-h, -a),
            (-a, -a),
            (-a, -h),
            (a, -h),
            (a, -a),
            (h, -a),
            (h, a),
            (a, a),
            (a, h),
            (-a, h),
            (-a, a),
            (-h, a),
        ]
    )
    return _prism(outline, thickness)


def gusset(
    leg_a: float = 60.0, leg_b: float = 40.0, thickness: float = 6.0, cut: float = 6.0
) -> trimesh.Trimesh:
    """A right-triangle gusset plate with its two acute corners cut ``cut`` mm back."""
    hyp = np.array([-leg_a, leg_b]) / math.hypot(leg_a, leg_b)
    a_end = np.array([leg_a, 0.0]) + cut * hyp
    b_end = np.array([0.0, leg_b]) - cut * hyp
    outline = Polygon([(0, 0), (leg_a - cut, 0), tuple(a_end), tuple(b_end), (0, leg_b - cut)])
    return _prism(outline, thickness)


def star_knob(
    lobes: int = 5, diameter: float = 40.0, thickness: float = 15.0, stud: float = 20.0
) -> trimesh.Trimesh:
    """A clamping knob: ``lobes`` round lobes on a hub, and an 8 mm threaded stud."""
    r = diameter / 2
    hub = Point(0, 0).buffer(0.62 * r, 32)
    lobe_r = 0.3 * r
    lobe_shapes = [
        Point((r - lobe_r) * math.cos(a), (r - lobe_r) * math.sin(a)).buffer(lobe_r, 16)
        for a in 2 * math.pi * np.arange(lobes) / lobes
    ]
    knob = _prism(unary_union([hub, *lobe_shapes]), thickness)
    return _join(knob, _cylinder(4.0, thickness, thickness + stud, sections=24))


def flange(
    diameter: float = 80.0, thickness: float = 10.0, hub: float = 40.0, hub_height: float = 20.0
) -> trimesh.Trimesh:
    """A flange with a raised hub (solid of revolution)."""
    return _revolved(
        [
            (0, 0),
            (diameter / 2, 0),
            (diameter / 2, thickness),
            (hub / 2, thickness),
            (hub / 2, thickness + hub_height),
            (0, thickness + hub_height),
        ]
    )


def c_clamp(size: float = 80.0, thickness: float = 10.0) -> trimesh.Trimesh:
    """The frame of a C-clamp: a thick C of 14 mm bars, open on one side, as one plate."""
    s = size
    outer = Polygon(
        [
            (0, 0),
            (s, 0),
            (s, 14),
            (14, 14),
            (14, 0.75 * s - 14),
            (s, 0.75 * s - 14),
            (s, 0.75 * s),
            (0, 0.75 * s),
        ]
    )
    return _prism(outer, thickness)


def spool(
    diameter: float = 50.0, core: float = 30.0, height: float = 40.0, rim: float = 4.0
) -> trimesh.Trimesh:
    """A thread spool: a core between two rims (solid of revolution)."""
    R, r = diameter / 2, core / 2
    return _revolved(
        [(0, 0), (R, 0), (R, rim), (r, rim), (r, height - rim), (R, height - rim), (R, height), (0, height)]
    )


def hammer_head(length: float = 110.0, face: float = 28.0) -> trimesh.Trimesh:
    """A claw hammer's head: a square striking block and a tapered claw, 25 mm thick."""
    outline = Polygon(
        [(0, -face / 2), (45, -face / 2), (length, -4), (length, 4), (45, face / 2), (0, face / 2)]
    )
    return _prism(outline, 25.0)


# ---------------------------------------------------------------------------------------------------
# catalogues


def _single(name: str, description: str, build: Callable[[], trimesh.Trimesh]) -> ObjectSpec:
    return ObjectSpec(name, description, ((name, build()),))


def _paper() -> list[ObjectSpec]:
    return [
        _single(
            "polyhedral_block", "60 x 40 x 30 mm block, sloped top end, one chamfered edge", polyhedral_block
        ),
        _single("cup", "tapered cup 40/50 x 60 mm with a D handle", cup),
        ObjectSpec(
            "hex_bolt",
            "M10 hexagon-head bolt, 16 mm across flats; instances 30, 50 and 80 mm long",
            tuple((f"hex_bolt_m10x{n:.0f}", hex_bolt(n)) for n in (30.0, 50.0, 80.0)),
        ),
        _single("piston", "50 mm piston, 45 high, with its pin boss and pin ends", piston),
    ]


def _novel() -> list[ObjectSpec]:
    return [
        _single("mouse", "computer mouse 115 x 62 x 38 mm", computer_mouse),
        _single("mug", "mug 80 x 95 mm with a handle", mug),
        _single("knife", "kitchen knife, 150 mm blade, 90 mm handle", knife),
    ]


def _parts() -> list[ObjectSpec]:
    return [
        _single("hex_nut_m12", "ISO 4032 M12 nut, 18 mm across flats", hex_nut),
        _single("hex_nut_m6", "ISO 4032 M6 nut, 10 mm across flats", lambda: hex_nut(10.0, 5.2, 6.0)),
        _single("square_nut_m8", "DIN 557 M8 square nut", square_nut),
        _single("washer_m16", "ISO 7089 M16 washer 30/17 x 3", washer),
        _single("fender_washer_m10", "fender washer 40/10.5 x 1.5", lambda: washer(40.0, 10.5, 1.5)),
        _single("spur_gear_z16_m2.5", "spur gear 16 teeth, module 2.5, 10 wide", spur_gear),
        _single(
            "spur_gear_z12_m3",
            "spur gear 12 teeth, module 3, 12 wide",
            lambda: spur_gear(12, 3.0, 12.0, 10.0),
        ),
        _single("pliers", "combination pliers, 180 mm", pliers),
        _single("wrench_13", "13 mm open-end spanner, 150 mm", wrench),
        _single("screwdriver", "screwdriver, 28 mm handle, 100 mm shaft", screwdriver),
        _single("bottle", "500 ml bottle 65 x 200 mm", bottle),
        _single("jar", "jar 80 x 90 mm with a lid", jar),
        _single("carton", "box 120 x 80 x 50 mm", carton),
        _single("tin_can", "food can 73 x 110 mm", tin_can),
        _single("tube", "pipe 40/32 x 100 mm", tube),
        _single("hinge", "butt hinge 60 x 80 mm, open", hinge),
        _single("allen_key_6", "6 mm hexagon key 100 x 30 mm", allen_key),
        _single("l_bracket", "angle bracket 50 x 40 x 5, 30 wide", l_bracket),
        _single("t_profile", "T profile 40 x 40 x 5, 80 long", t_profile),
        _single("u_channel", "U channel 40 x 25 x 4, 70 long", u_channel),
        _single("z_bracket", "Z bracket 30/40/30 x 5, 25 wide", z_bracket),
        _single("cross_plate", "cross-shaped plate 60 x 60, arms 15, 8 thick", cross_plate),
        _single("gusset", "gusset plate 60 x 40 x 6", gusset),
        _single("star_knob", "5-lobe clamping knob 40 mm with an M8 stud", star_knob),
        _single("flange", "hub flange 80 x 10 with a 40 x 20 hub", flange),
        _single("c_clamp", "C-clamp frame 80 x 60 x 10", c_clamp),
        _single("spool", "thread spool 50 x 40 mm", spool),
        _single("hammer_head", "claw hammer head 110 x 28 x 25 mm", hammer_head),
    ]


PAPER = "paper"
NOVEL = "novel"
PARTS = "parts"
SETS: dict[str, Callable[[], list[ObjectSpec]]] = {PAPER: _paper, NOVEL: _novel, PARTS: _parts}


def builtin_objects(name: str) -> list[ObjectSpec]:
    """The objects of a built-in set: "paper", "novel", "parts" or "extended" (paper + parts)."""
    if name == "extended":
        return _paper() + _parts()
    if name not in SETS:
        raise KeyError(name)
    return SETS[name]()
