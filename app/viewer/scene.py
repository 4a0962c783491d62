"""The 3-D scene of one result on a viser server: table, object, gripper and pins, configuration space.

World frame: the object frame at rest (origin at the silhouette's area centroid, SPEC §1), z up from
the table, in METRES (the core's mm times 1e-3). Scene frames are named after what they hold:

* ``/table``: the table plane (a 10 mm grid);
* ``/object``: the object extruded from its silhouette (``/object/solid``), textured from the photo
  when there is one; the squeeze animation moves this frame;
* ``/gripper/stable``, ``/gripper/start_1``, ...: a gripper placement each (palm, ``pin_1`` ..
  ``pin_4`` cylinders of the pin radius, at least 1 mm, and the pins' closing ``paths``); stable pins
  touch the object, start pins stand at the start opening. ``/gripper/squeeze`` is the animated one;
* ``/cspace``: the configuration-space panel beside the object: ``/cspace/landscape`` (g over
  (x, theta) at y = y0 as a surface, the caging section as a filled polygon at the spill level, X0
  and the starts marked) and ``/cspace/basin`` (the primary basin in (x, y, theta) by marching cubes,
  the section plane, X0 and the starts). x and y keep their scale (1 mm = 1 mm); theta runs
  theta0 +- pi over the panel's width.
"""

from __future__ import annotations

import math
import textwrap
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import trimesh
import viser

from app.core.caging import CagingResult
from app.core.pins import PinConfiguration
from app.core.vision.pipeline import ImageSilhouette
from app.pipeline import CageOutcome
from app.viewer.meshes import (
    basin_surface,
    box_edges,
    extruded_object,
    filled_rings,
    landscape_surface,
    ring_segments,
)
from app.viewer.model import (
    DEFAULT_OBJECT_HEIGHT_MM,
    GripperView,
    SqueezeFrame,
    SqueezeView,
    ViewModel,
    view_model,
)

__all__ = [
    "MIN_PIN_RADIUS_MM",
    "PIN_COLOUR",
    "Scene",
    "build_scene",
    "frame_camera",
    "yaw_quaternion",
]

M = 1e-3  # metres per mm
MIN_PIN_RADIUS_MM = 1.0
PALM_GAP_MM = 6.0

# the pins' magenta appears nowhere else in the scene (the browser tests look for it)
PIN_COLOUR = (235, 0, 150)
PALM_COLOUR = (60, 66, 78)
PATH_COLOUR = (20, 20, 20)
OBJECT_COLOUR = (214, 170, 110)
TABLE_COLOUR = (236, 236, 232)
SECTION_COLOUR = (40, 120, 255)
BASIN_COLOUR = (255, 140, 30)
X0_COLOUR = (255, 205, 0)
START_COLOUR = (0, 190, 110)
LEARNED_COLOUR = (255, 255, 255)
PANEL_COLOUR = (110, 110, 110)

# the panels' places, in multiples of the object's radius R: the landscape to the right of the object,
# the basin behind the landscape
CSPACE_OFFSET = (3.0, 0.0)
BASIN_OFFSET = (0.0, 2.7)
CAMERA_FOV_DEG = 45.0
# from the front (-y) and above, looking down about 50 degrees
CAMERA_DIRECTION = np.array([-0.05, -0.8, 1.0]) / np.linalg.norm([-0.05, -0.8, 1.0])
# the summary label (a static page has no GUI panel): back left, on the table behind the object
SUMMARY_AT = (-1.0, 3.0)

SQUEEZE_FPS = 12.0
REST_SECONDS = 1.5
HOLD_SECONDS = 1.0


def yaw_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """wxyz of a rotation by ``yaw`` about +z."""
    return math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)


def _pose3(pose: tuple[float, float, float], z: float = 0.0) -> dict[str, Any]:
    return {"position": (pose[0] * M, pose[1] * M, z), "wxyz": yaw_quaternion(pose[2])}


def _set_pose(handle: viser.SceneNodeHandle, pose: tuple[float, float, float]) -> None:
    handle.position = (pose[0] * M, pose[1] * M, float(handle.position[2]))
    handle.wxyz = yaw_quaternion(pose[2])


@dataclass
class Scene:
    """The nodes of one result's view, by name, and what moves them."""

    server: viser.ViserServer
    model: ViewModel
    nodes: dict[str, viser.SceneNodeHandle] = field(default_factory=dict)
    cspace_origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # g -> height in the landscape panel: (g at the floor, g at the top, top height in metres)
    g_range: tuple[float, float, float] = (0.0, 1.0, 0.0)
    _current_squeeze: int | None = None

    def add(self, handle: viser.SceneNodeHandle) -> viser.SceneNodeHandle:
        self.nodes[handle.name] = handle
        return handle

    def remove(self) -> None:
        """Remove every node of this view (the live viewer swaps results this way)."""
        for name in sorted(self.nodes, key=lambda n: -n.count("/")):
            handle = self.nodes[name]
            if not handle._impl.removed:
                handle.remove()
        self.nodes.clear()

    # --- squeeze animation ---------------------------------------------------------------------

    def set_squeeze(self, index: int | None, frame: int = 0) -> None:
        """Show frame ``frame`` of squeeze ``index`` (None: the result at rest, every gripper shown)."""
        obj = self.nodes["/object"]
        if index is None or not self.model.squeezes:
            _set_pose(obj, (0.0, 0.0, 0.0))
            self._show_rest(True)
            self._current_squeeze = None
            return
        view = self.model.squeezes[index]
        f = view.frames[max(0, min(frame, len(view.frames) - 1))]
        if self._current_squeeze != index:
            self._show_rest(False)
            _set_pose(self.nodes["/gripper/squeeze"], view.gripper_pose)
            self._current_squeeze = index
        _set_pose(obj, view.object_pose(f))
        self._place_pins("/gripper/squeeze", f.opening)
        self._mark_current(view, f)

    def _show_rest(self, rest: bool) -> None:
        for gv in self.model.grippers:
            self.nodes[f"/gripper/{gv.name}"].visible = rest
        if "/gripper/squeeze" in self.nodes:
            self.nodes["/gripper/squeeze"].visible = not rest
        for name in ("/cspace/landscape/current", "/cspace/basin/current"):
            if name in self.nodes:
                self.nodes[name].visible = not rest

    def _place_pins(self, frame: str, opening: tuple[float, float]) -> None:
        dx, dy = opening
        z = self.nodes[f"{frame}/pin_1"].position[2]
        for k, (px, py) in enumerate([(dx / 2, 0.0), (0.0, dy / 2), (-dx / 2, 0.0), (0.0, -dy / 2)], 1):
            self.nodes[f"{frame}/pin_{k}"].position = (px * M, py * M, z)

    def _mark_current(self, view: SqueezeView, f: SqueezeFrame) -> None:
        cs = self.model.cspace
        if cs is None:
            return
        x, y, theta = f.X
        t = cs.unwrap(theta)
        if "/cspace/landscape/current" in self.nodes:
            g = f.opening[0] + f.opening[1]
            self.nodes["/cspace/landscape/current"].position = self._landscape_point(x, t, g)
        if "/cspace/basin/current" in self.nodes:
            self.nodes["/cspace/basin/current"].position = self._basin_point(x, y, t)

    def record_squeeze(self, serializer: viser.infra.StateSerializer, index: int = 0) -> float:
        """Record squeeze ``index`` into a scene recording: the result at rest, the squeeze, a hold at
        its end, and back. Returns the recording's length in seconds (0 when there is nothing to play)."""
        if not self.model.squeezes:
            return 0.0
        frames = self.model.squeezes[index].frames
        serializer.insert_sleep(REST_SECONDS)
        for k in range(len(frames)):
            self.set_squeeze(index, k)
            serializer.insert_sleep(1.0 / SQUEEZE_FPS)
        serializer.insert_sleep(HOLD_SECONDS)
        self.set_squeeze(None)
        serializer.insert_sleep(0.1)
        return REST_SECONDS + len(frames) / SQUEEZE_FPS + HOLD_SECONDS + 0.1

    # --- configuration-space coordinates ---------------------------------------------------------

    @property
    def _radius_m(self) -> float:
        return self.model.radius * M

    @property
    def _theta_scale(self) -> float:
        """Metres per radian in the panels: theta0 +- pi spans the panel's width 2R."""
        return self._radius_m / math.pi

    def _g_height(self, g: float) -> float:
        lo, hi, height = self.g_range
        v = hi if not math.isfinite(g) else min(max(g, lo), hi)
        return (v - lo) / (hi - lo) * height

    def _landscape_point(self, x: float, theta_unwrapped: float, g: float) -> tuple[float, float, float]:
        cs = self.model.cspace
        assert cs is not None
        return x * M, (theta_unwrapped - cs.theta0) * self._theta_scale, self._g_height(g)

    def _basin_point(self, x: float, y: float, theta_unwrapped: float) -> tuple[float, float, float]:
        cs = self.model.cspace
        assert cs is not None
        return x * M, y * M, (theta_unwrapped - cs.theta0) * self._theta_scale + self._radius_m


# ---------------------------------------------------------------------------------------------------
# building


def _add_gripper(scene: Scene, name: str, gv: GripperView | None, opening: tuple[float, float]) -> None:
    """A gripper frame with its palm (a cross of rails) and four pins at ``opening`` (mm)."""
    server, model = scene.server, scene.model
    h = model.object_height
    r = max(model.pin_radius, MIN_PIN_RADIUS_MM)
    top = h + PALM_GAP_MM
    pose = gv.pose if gv is not None else (0.0, 0.0, 0.0)
    frame = f"/gripper/{name}"
    scene.add(server.scene.add_frame(frame, show_axes=False, **_pose3(pose), visible=gv is not None))
    span = max(opening) + 2 * r + 12.0
    width, thick = 2 * r + 4.0, 3.0
    for axis, dims in (("x", (span, width, thick)), ("y", (width, span, thick))):
        scene.add(
            server.scene.add_box(
                f"{frame}/palm/{axis}",
                color=PALM_COLOUR,
                dimensions=(dims[0] * M, dims[1] * M, dims[2] * M),
                opacity=0.35,
                position=(0.0, 0.0, (top + thick / 2) * M),
                cast_shadow=False,
            )
        )
    bottom = 0.5
    dx, dy = opening
    for k, (px, py) in enumerate([(dx / 2, 0.0), (0.0, dy / 2), (-dx / 2, 0.0), (0.0, -dy / 2)], 1):
        scene.add(
            server.scene.add_cylinder(
                f"{frame}/pin_{k}",
                radius=r * M,
                height=(top - bottom) * M,
                color=PIN_COLOUR,
                position=(px * M, py * M, (top + bottom) / 2 * M),
                radial_segments=24,
                # start placements are ghosts of where the pins wait before the squeeze
                opacity=0.5 if gv is not None and gv.is_start else None,
            )
        )
    if gv is not None:
        # the closing paths: each pin from where it stops before the squeeze to first contact
        z = (h + 1.0) * M
        starts = gv.pins_start * M
        contacts = gv.pins_contact * M
        segments = np.stack([np.c_[starts, np.full(4, z)], np.c_[contacts, np.full(4, z)]], axis=1).astype(
            np.float64
        )
        scene.add(
            server.scene.add_line_segments(
                f"{frame}/paths", segments, PATH_COLOUR, thickness=max(0.6, 0.5 * r) * M
            )
        )


def _add_object(scene: Scene) -> None:
    server, model = scene.server, scene.model
    scene.add(server.scene.add_frame("/object", show_axes=False))
    mesh = extruded_object(model.polygon, model.object_height, OBJECT_COLOUR, model.photo, scale=M)
    if model.photo is not None:
        scene.add(server.scene.add_mesh_trimesh("/object/solid", mesh))
    else:
        scene.add(
            server.scene.add_mesh_simple(
                "/object/solid",
                np.asarray(mesh.vertices, dtype=np.float32),
                np.asarray(mesh.faces, dtype=np.uint32),
                color=OBJECT_COLOUR,
                flat_shading=True,
            )
        )
    ring = np.c_[model.polygon * M, np.full(len(model.polygon), model.object_height * M + 1e-5)]
    scene.add(
        server.scene.add_line_segments("/object/outline", ring_segments(ring), (60, 45, 25), thickness=4e-4)
    )


def _add_landscape(scene: Scene, origin: tuple[float, float, float]) -> None:
    server, model = scene.server, scene.model
    cs = model.cspace
    assert cs is not None
    R, k = scene._radius_m, scene._theta_scale
    base = "/cspace/landscape"
    scene.add(server.scene.add_frame(base, show_axes=False, position=origin))
    height = 0.8 * R
    if cs.landscape is not None and cs.xs is not None and cs.thetas is not None:
        g = cs.landscape
        finite = g[np.isfinite(g)]
        lo = float(finite.min()) if finite.size else 0.0
        # the top of the panel: most of the landscape, and well above the spill level
        hi = float(np.percentile(finite, 80)) if finite.size else lo + 1.0
        if cs.sigma is not None and cs.g0 is not None:
            hi = max(hi, cs.sigma + 2.0 * (cs.sigma - cs.g0))
        hi = max(hi, lo + 1e-6)
        scene.g_range = (lo, hi, height)
        clipped = np.where(np.isfinite(g), np.clip(g, lo, hi), hi)
        t = (clipped - lo) / (hi - lo)
        verts, faces, colours = landscape_surface(cs.xs * M, (cs.thetas - cs.theta0) * k, t * height, t)
        surface = trimesh.Trimesh(verts, faces, vertex_colors=colours, process=False)
        scene.add(server.scene.add_mesh_trimesh(f"{base}/surface", surface))
        water = scene._g_height(cs.sigma) if cs.sigma is not None else 0.0
    else:
        scene.g_range = (0.0, 1.0, 0.0)
        water = 0.0
    scene.add(
        server.scene.add_line_segments(
            f"{base}/frame",
            box_edges((-R, -R, 0.0), (R, R, height if cs.landscape is not None else 1e-4)),
            PANEL_COLOUR,
            thickness=3e-4,
        )
    )
    z = water + 2e-4
    for i, (exterior, holes) in enumerate(cs.pieces):
        verts2, faces2 = filled_rings(exterior, holes)
        if len(faces2):
            v3 = np.c_[verts2[:, 0] * M, (verts2[:, 1] - cs.theta0) * k, np.full(len(verts2), z)]
            scene.add(
                server.scene.add_mesh_simple(
                    f"{base}/section_{i}",
                    v3.astype(np.float32),
                    faces2.astype(np.uint32),
                    color=SECTION_COLOUR,
                    opacity=0.65,
                    side="double",
                    cast_shadow=False,
                )
            )
        for j, ring in enumerate((exterior, *holes)):
            pts = np.c_[ring[:, 0] * M, (ring[:, 1] - cs.theta0) * k, np.full(len(ring), z + 1e-4)]
            scene.add(
                server.scene.add_line_segments(
                    f"{base}/section_{i}_ring_{j}", ring_segments(pts), SECTION_COLOUR, thickness=5e-4
                )
            )
    if cs.learned_outline is not None:
        ring = cs.learned_outline
        pts = np.c_[ring[:, 0] * M, (ring[:, 1] - cs.theta0) * k, np.full(len(ring), z + 3e-4)]
        scene.add(
            server.scene.add_line_segments(
                f"{base}/learned", ring_segments(pts), LEARNED_COLOUR, thickness=5e-4
            )
        )
    marker = 0.05 * R
    g0 = cs.g0 if cs.g0 is not None else math.nan
    x0_z = scene._g_height(g0) if cs.g0 is not None else z
    scene.add(server.scene.add_icosphere(f"{base}/X0", marker, X0_COLOUR, position=(cs.X0[0] * M, 0.0, x0_z)))
    for name, x, theta, gs in cs.starts:
        pz = scene._g_height(gs) if gs is not None and cs.landscape is not None else z
        scene.add(
            server.scene.add_icosphere(
                f"{base}/{name}",
                0.8 * marker,
                START_COLOUR,
                position=(x * M, (theta - cs.theta0) * k, pz),
            )
        )
    if model.squeezes:
        scene.add(
            server.scene.add_icosphere(
                f"{base}/current", 0.6 * marker, PALM_COLOUR, position=(0.0, 0.0, 0.0), visible=False
            )
        )
    title = "g at y = y0 over (x, θ)" if cs.landscape is not None else f"{cs.method} section (x, θ)"
    scene.add(
        server.scene.add_label(
            f"{base}/title", title, position=(-R, R, height + 0.1 * R), anchor="bottom-left"
        )
    )


def _add_basin(scene: Scene, origin: tuple[float, float, float]) -> None:
    server, model = scene.server, scene.model
    cs = model.cspace
    assert cs is not None and cs.basin is not None and cs.xs is not None and cs.ys is not None
    assert cs.thetas is not None
    R, k = scene._radius_m, scene._theta_scale
    base = "/cspace/basin"
    scene.add(server.scene.add_frame(base, show_axes=False, position=origin))
    dx, dy = float(cs.xs[1] - cs.xs[0]), float(cs.ys[1] - cs.ys[0])
    dt = float(cs.thetas[1] - cs.thetas[0])
    verts, faces = basin_surface(
        cs.basin,
        origin=(cs.xs[0] * M, cs.ys[0] * M, (cs.thetas[0] - cs.theta0) * k + R),
        spacing=(dx * M, dy * M, dt * k),
    )
    if len(faces):
        scene.add(
            server.scene.add_mesh_simple(
                f"{base}/mesh",
                verts.astype(np.float32),
                faces.astype(np.uint32),
                color=BASIN_COLOUR,
                opacity=0.6,
                side="double",
                flat_shading=False,
            )
        )
    scene.add(
        server.scene.add_line_segments(
            f"{base}/box", box_edges((-R, -R, 0.0), (R, R, 2 * R)), PANEL_COLOUR, thickness=3e-4
        )
    )
    y0 = (cs.y0 if cs.y0 is not None else cs.X0[1]) * M
    for i, (exterior, holes) in enumerate(cs.pieces):
        verts2, faces2 = filled_rings(exterior, holes)
        if len(faces2):
            v3 = np.c_[verts2[:, 0] * M, np.full(len(verts2), y0), (verts2[:, 1] - cs.theta0) * k + R]
            scene.add(
                server.scene.add_mesh_simple(
                    f"{base}/section_{i}",
                    v3.astype(np.float32),
                    faces2.astype(np.uint32),
                    color=SECTION_COLOUR,
                    opacity=0.5,
                    side="double",
                    cast_shadow=False,
                )
            )
    marker = 0.05 * R
    scene.add(
        server.scene.add_icosphere(
            f"{base}/X0", marker, X0_COLOUR, position=scene._basin_point(*cs.X0[:2], cs.theta0)
        )
    )
    for gv in model.grippers:
        if gv.is_start:
            scene.add(
                server.scene.add_icosphere(
                    f"{base}/{gv.name}",
                    0.8 * marker,
                    START_COLOUR,
                    position=scene._basin_point(gv.X[0], gv.X[1], cs.unwrap(gv.X[2])),
                )
            )
    if model.squeezes:
        scene.add(
            server.scene.add_icosphere(
                f"{base}/current", 0.6 * marker, PALM_COLOUR, position=(0.0, 0.0, 0.0), visible=False
            )
        )
    scene.add(
        server.scene.add_label(
            f"{base}/title", "basin in (x, y, θ)", position=(-R, R, 2.1 * R), anchor="bottom-left"
        )
    )


def _summary_at(model: ViewModel) -> tuple[float, float, float]:
    """Where the summary label goes: back left, behind the object (closer without a panel beside it)."""
    R = model.radius * M
    back = SUMMARY_AT[1] if model.cspace is not None else 1.7
    return SUMMARY_AT[0] * R, back * R, 0.0


def _fit_view(corners: np.ndarray, size: float, panel_fraction: float) -> tuple[float, np.ndarray]:
    """The nearest camera distance along CAMERA_DIRECTION, and the point it looks at, that show every
    corner in a 16:9 view with a margin, leaving the right ``panel_fraction`` of the width free."""
    centre = corners.mean(axis=0)
    forward = -CAMERA_DIRECTION
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    q = corners - centre
    x, y, z = q @ right, q @ up, q @ forward
    tan_v = math.tan(math.radians(CAMERA_FOV_DEG / 2))
    tan_h = tan_v * 16 / 9
    margin = 0.06
    left_edge, right_edge = 1 - margin, 1 - 2 * panel_fraction - margin
    for distance in np.geomspace(0.5 * size, 200 * size, 600):
        w = distance + z  # depth of each corner in front of the camera
        if (w <= 0.05 * distance).any():
            continue
        # shifting the view by s across and t up moves each corner's offsets by -s and -t
        s_lo, s_hi = (x - right_edge * w * tan_h).max(), (x + left_edge * w * tan_h).min()
        t_lo, t_hi = (y - (1 - margin) * w * tan_v).max(), (y + (1 - margin) * w * tan_v).min()
        if s_lo <= s_hi and t_lo <= t_hi:
            look_at = centre + (s_lo + s_hi) / 2 * right + (t_lo + t_hi) / 2 * up
            return float(distance), look_at
    return 200 * size, centre  # pragma: no cover - the loop always fits a finite box


def frame_camera(
    server: viser.ViserServer,
    model: ViewModel,
    cspace_origin: tuple[float, float, float],
    panel_fraction: float = 0.0,
) -> None:
    """Point the initial camera at the object, with the configuration-space panel beside it in view:
    viser's default camera sits metres away, where a 60 mm object is a dot."""
    R = model.radius * M
    h = model.object_height * M
    lo = np.array([-R, -R, 0.0])
    # room behind the object for the summary label
    hi = np.array([R, _summary_at(model)[1], h])
    if model.cspace is not None:
        cx, cy, _ = cspace_origin
        hi = np.maximum(hi, [cx + R, cy + R, 0.8 * R])
        if model.cspace.basin is not None:
            bx, by = cx + BASIN_OFFSET[0] * R, cy + BASIN_OFFSET[1] * R
            hi = np.maximum(hi, [bx + R, by + R, 2 * R])
    corners = np.array([[(lo, hi)[(k >> i) & 1][i] for i in range(3)] for k in range(8)])
    distance, look_at = _fit_view(corners, R, panel_fraction)
    position = look_at + distance * CAMERA_DIRECTION
    server.initial_camera.fov = math.radians(CAMERA_FOV_DEG)
    server.initial_camera.look_at = (float(look_at[0]), float(look_at[1]), float(look_at[2]))
    server.initial_camera.position = (float(position[0]), float(position[1]), float(position[2]))
    server.initial_camera.near = max(1e-4, distance / 200)
    server.initial_camera.far = max(10.0, 50 * distance)


def build_scene(
    server: viser.ViserServer,
    source: CageOutcome | ViewModel | dict[str, Any],
    *,
    result: CagingResult | None = None,
    pins: list[PinConfiguration] | None = None,
    found: ImageSilhouette | None = None,
    object_height_mm: float = DEFAULT_OBJECT_HEIGHT_MM,
    camera: bool = True,
    summary: bool = True,
    panel_fraction: float = 0.0,
) -> Scene:
    """Add one result's scene to ``server``: from a CageOutcome, a prepared ViewModel, or a result
    document with (optionally) its exact CagingResult and pins. Learned-only results (no CagingResult)
    show the object and the learned section: no basin, landscape, pins or animation. ``summary``: the
    result's numbers as a label in the scene (a static page has no GUI panel to show them in).
    ``panel_fraction``: the share of the screen's width on the right that the camera leaves free."""
    if isinstance(source, ViewModel):
        model = source
    elif isinstance(source, CageOutcome):
        model = view_model(
            source.document,
            source.result,
            source.pins if source.result is not None else None,
            source.found,
            object_height_mm=object_height_mm,
        )
    else:
        model = view_model(source, result, pins, found, object_height_mm=object_height_mm)
    scene = Scene(server, model)
    R = model.radius * M
    cspace_origin = (CSPACE_OFFSET[0] * R, CSPACE_OFFSET[1] * R, 0.0)
    scene.cspace_origin = cspace_origin
    scene.add(
        server.scene.add_grid(
            "/table",
            width=12 * R,
            height=12 * R,
            cell_size=0.01,
            section_size=0.05,
            plane_color=TABLE_COLOUR,
            plane_opacity=1.0,
            cell_color=(205, 205, 200),
            section_color=(170, 170, 165),
            position=(1.5 * R, 1.0 * R, -1e-4),
        )
    )
    _add_object(scene)
    scene.add(server.scene.add_frame("/gripper", show_axes=False))
    for gv in model.grippers:
        at = gv.pins_start if gv.is_start else gv.pins_contact
        _add_gripper(scene, gv.name, gv, (float(at[0, 0] * 2), float(at[1, 1] * 2)))
    if model.squeezes:
        first = model.squeezes[0].frames[0].opening
        _add_gripper(scene, "squeeze", None, first)
    if model.cspace is not None:
        scene.add(server.scene.add_frame("/cspace", show_axes=False, position=cspace_origin))
        _add_landscape(scene, (0.0, 0.0, 0.0))
        if model.cspace.basin is not None:
            _add_basin(scene, (BASIN_OFFSET[0] * R, BASIN_OFFSET[1] * R, 0.0))
    if summary:
        lines = [f"{k}: {v}" for k, v in model.numbers]
        text = "\n".join(textwrap.fill(line, 72, subsequent_indent="    ") for line in lines)
        position = _summary_at(model)
        scene.add(
            server.scene.add_label(
                "/summary", text, position=position, anchor="top-left", font_screen_scale=0.8
            )
        )
    if camera:
        frame_camera(server, model, cspace_origin, panel_fraction)
    return scene
