"""What the 3-D view shows, as plain numbers and meshes: read from a result document and, when there is
one, the exact caging result behind it. Nothing here knows viser (see ``scene``).

Frames (SPEC §1): the view's world is the object frame at rest, origin at the silhouette's area
centroid, z up from the table; the gripper of a configuration X = (x, y, theta) sits at
``T_object_gripper``: origin -R(-theta) (x, y), yaw -theta. Lengths are mm here; the scene converts to
metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from app.core.caging import CagingResult
from app.core.geometry import FloatArray, max_radius, polygon_centroid, rotation
from app.core.grasping import axis_contacts
from app.core.pins import PinConfiguration
from app.core.squeeze import squeeze
from app.core.vision.pipeline import ImageSilhouette

__all__ = [
    "DEFAULT_OBJECT_HEIGHT_MM",
    "CSpaceView",
    "GripperView",
    "Photo",
    "SqueezeFrame",
    "SqueezeView",
    "ViewModel",
    "view_model",
]

DEFAULT_OBJECT_HEIGHT_MM = 20.0
MAX_SQUEEZE_FRAMES = 48
APPROACH_FRAMES = 8
MAX_TEXTURE_PX = 512

Json = dict[str, Any]
Pose = tuple[float, float, float]  # x mm, y mm, yaw rad


def _pins(dx: float, dy: float) -> FloatArray:
    """Pin centres (4, 2) in the gripper frame for pair openings dx, dy: pins 1..4 on +x, +y, -x, -y."""
    return np.array([[dx / 2, 0.0], [0.0, dy / 2], [-dx / 2, 0.0], [0.0, -dy / 2]])


def compose(a: Pose, b: Pose) -> Pose:
    """The planar pose a * b (b expressed in a's frame)."""
    x, y = np.array(a[:2]) + rotation(a[2]) @ np.array(b[:2])
    return float(x), float(y), float(a[2] + b[2])


def gripper_pose(X: tuple[float, float, float]) -> Pose:
    """The gripper's pose in the object frame for the object's pose X in the gripper frame."""
    x, y, theta = X
    origin = -(rotation(-theta) @ np.array([x, y]))
    return float(origin[0]), float(origin[1]), float(math.remainder(-theta, 2 * math.pi))


@dataclass(frozen=True)
class GripperView:
    """One gripper placement. ``name`` is its scene frame (stable, start_1, ...)."""

    name: str
    kind: str
    X: tuple[float, float, float]
    pose: Pose
    pins_contact: FloatArray  # (4, 2) gripper mm
    pins_start: FloatArray  # (4, 2) gripper mm
    g: float | None
    squeeze: str | None

    def pins_world(self, which: str = "contact") -> FloatArray:
        """(4, 2) pin centres in the object (world) frame, mm."""
        pins = self.pins_contact if which == "contact" else self.pins_start
        world: FloatArray = pins @ rotation(self.pose[2]).T + np.array(self.pose[:2])
        return world

    @property
    def is_start(self) -> bool:
        return self.name != "stable"


@dataclass(frozen=True)
class SqueezeFrame:
    X: tuple[float, float, float]  # object pose in the (fixed) gripper frame
    opening: tuple[float, float]  # pin-centre separation of the x and y pairs, mm


@dataclass(frozen=True)
class SqueezeView:
    """The core's quasi-static squeeze from a start: the pins approach to the start opening's contact,
    then close along the descent of g (``app.core.squeeze``) while the object slides to its end."""

    start: str  # the gripper frame name it starts from
    gripper_pose: Pose
    frames: tuple[SqueezeFrame, ...]
    outcome: str

    def object_pose(self, frame: SqueezeFrame) -> Pose:
        """The object's pose in the world while the gripper stays at ``gripper_pose``."""
        return compose(self.gripper_pose, frame.X)


@dataclass(frozen=True)
class CSpaceView:
    """The caging set in configuration space. theta is unwrapped about theta0 = X0's angle.

    ``pieces``: the (x mm, theta rad) section as (exterior, holes) rings. ``landscape``: g on the
    section plane y = y0, (nx, nt) over ``xs`` and ``thetas``. ``basin``: the primary basin's cells,
    (nx, ny, nt) over ``xs``, ``ys``, ``thetas``.
    """

    method: str
    X0: tuple[float, float, float]
    pieces: tuple[tuple[FloatArray, tuple[FloatArray, ...]], ...]
    starts: tuple[tuple[str, float, float, float | None], ...]  # name, x, theta (unwrapped), g
    g0: float | None = None
    sigma: float | None = None
    y0: float | None = None
    xs: FloatArray | None = field(default=None, repr=False)
    ys: FloatArray | None = field(default=None, repr=False)
    thetas: FloatArray | None = field(default=None, repr=False)
    landscape: FloatArray | None = field(default=None, repr=False)
    basin: NDArray[np.bool_] | None = field(default=None, repr=False)
    learned_outline: FloatArray | None = field(default=None, repr=False)

    @property
    def theta0(self) -> float:
        return self.X0[2]

    def unwrap(self, theta: float) -> float:
        return self.theta0 + math.remainder(theta - self.theta0, 2 * math.pi)


@dataclass(frozen=True)
class Photo:
    """A crop of the photo around the object and how object-frame mm map to its texture coordinates."""

    rgb: NDArray[np.uint8]
    origin_px: tuple[float, float]  # (u, v) of the crop's top-left corner in the full image
    scale: float  # crop px per full-image px
    mm_per_px: float
    centroid_input: tuple[float, float]

    def uv(self, points_mm: FloatArray) -> FloatArray:
        """Texture coordinates (OpenGL: v up) of object-frame points (N, 2) mm."""
        cx, cy = self.centroid_input
        u = (points_mm[:, 0] + cx) / self.mm_per_px
        v = -(points_mm[:, 1] + cy) / self.mm_per_px
        h, w = self.rgb.shape[:2]
        cu = (u - self.origin_px[0]) * self.scale / w
        cv = (v - self.origin_px[1]) * self.scale / h
        uv: FloatArray = np.clip(np.stack([cu, 1.0 - cv], axis=1), 0.0, 1.0)
        return uv


@dataclass(frozen=True)
class ViewModel:
    """Everything the scene draws, in mm and rad."""

    result_id: str | None
    polygon: FloatArray  # object frame
    centroid_input: tuple[float, float]
    radius: float  # largest vertex distance from the centroid, plus the pin radius
    pin_radius: float
    object_height: float
    grippers: tuple[GripperView, ...]
    cspace: CSpaceView | None
    squeezes: tuple[SqueezeView, ...]
    numbers: tuple[tuple[str, str], ...]
    photo: Photo | None = None


# ---------------------------------------------------------------------------------------------------
# building the model


def _array(rows: Any) -> FloatArray:
    return np.asarray(rows, dtype=np.float64).reshape(-1, 2)


def _grippers_from_pins(pins: list[PinConfiguration]) -> list[GripperView]:
    out = []
    starts = 0
    for pc in pins:
        if pc.kind == "stable":
            name = "stable"
        else:
            starts += 1
            name = f"start_{starts}"
        out.append(
            GripperView(
                name=name,
                kind=pc.kind,
                X=pc.X,
                pose=pc.T_object_gripper,
                pins_contact=np.asarray(pc.pins_contact_gripper_mm, dtype=np.float64),
                pins_start=np.asarray(pc.pins_start_gripper_mm, dtype=np.float64),
                g=pc.g,
                squeeze=pc.squeeze.value,
            )
        )
    return out


def _grippers_from_document(doc: Json, centroid: FloatArray) -> list[GripperView]:
    out = []
    starts = 0
    for pc in doc.get("pin_configurations") or []:
        if pc["kind"] == "stable":
            name = "stable"
        else:
            starts += 1
            name = f"start_{starts}"
        c = pc["config"]
        pose = pc["gripper_pose_input"]
        out.append(
            GripperView(
                name=name,
                kind=pc["kind"],
                X=(float(c["x_mm"]), float(c["y_mm"]), float(c["theta_rad"])),
                pose=(float(pose["x_mm"]) - centroid[0], float(pose["y_mm"]) - centroid[1], pose["yaw_rad"]),
                pins_contact=_array(pc["pins_gripper_mm"]["contact"]),
                pins_start=_array(pc["pins_gripper_mm"]["start"]),
                g=pc.get("g"),
                squeeze=(pc.get("squeeze") or {}).get("outcome"),
            )
        )
    return out


def _config(doc: Json | None) -> tuple[float, float, float] | None:
    if not doc:
        return None
    return float(doc["x_mm"]), float(doc["y_mm"]), float(doc["theta_rad"])


def _learned_outline(doc: Json, theta0: float) -> FloatArray | None:
    learned = doc.get("caging_set", {}).get("learned")
    if not learned or not learned.get("polygon"):
        return None
    ring = _array(learned["polygon"])
    # the prediction may be unwrapped about another angle: shift it by whole turns next to theta0
    turns = round((float(np.mean(ring[:, 1])) - theta0) / (2 * math.pi))
    ring[:, 1] -= 2 * math.pi * turns
    return ring


def _cspace_from_result(result: CagingResult, grippers: list[GripperView], doc: Json) -> CSpaceView | None:
    basin, section = result.primary, result.section
    if basin is None or section is None:
        return None
    theta0 = basin.X0[2]
    starts = tuple(
        (gv.name, gv.X[0], theta0 + math.remainder(gv.X[2] - theta0, 2 * math.pi), gv.g)
        for gv in grippers
        if gv.is_start
    )
    nx, ny, nt = result.grid.shape
    flat = np.zeros(nx * ny * nt, dtype=bool)
    flat[basin.region] = True
    mask = flat.reshape(nx, ny, nt)[:, :, section.columns]
    return CSpaceView(
        method="analytic",
        X0=basin.X0,
        pieces=tuple((p.exterior, p.holes) for p in section.pieces),
        starts=starts,
        g0=basin.g0,
        sigma=basin.sigma,
        y0=section.y0,
        xs=result.grid.xs,
        ys=result.grid.ys,
        thetas=section.thetas,
        landscape=section.landscape_slice(result.landscape, result.grid),
        basin=mask,
        learned_outline=_learned_outline(doc, theta0),
    )


def _cspace_from_document(doc: Json, grippers: list[GripperView]) -> CSpaceView | None:
    sets = doc.get("caging_set", {})
    analytic = sets.get("analytic")
    if analytic and analytic.get("status") == "caged" and analytic.get("stable_config"):
        X0 = _config(analytic["stable_config"])
        assert X0 is not None
        pieces = tuple(
            (_array(p["exterior"]), tuple(_array(h) for h in p.get("holes", [])))
            for p in analytic.get("section", {}).get("pieces", [])
        )
        method = "analytic"
        g0, sigma = analytic.get("g0"), analytic.get("sigma_star")
        y0 = analytic.get("section", {}).get("y_mm")
    else:
        learned = sets.get("learned")
        if not learned or not learned.get("stable_config"):
            return None
        X0 = _config(learned["stable_config"])
        assert X0 is not None
        pieces = ((_array(learned["polygon"]), ()),)
        method, g0, sigma, y0 = "learned", None, None, X0[1]
    theta0 = X0[2]
    starts = tuple(
        (gv.name, gv.X[0], theta0 + math.remainder(gv.X[2] - theta0, 2 * math.pi), gv.g)
        for gv in grippers
        if gv.is_start
    )
    return CSpaceView(
        method=method,
        X0=X0,
        pieces=pieces,
        starts=starts,
        g0=g0,
        sigma=sigma,
        y0=y0,
        learned_outline=_learned_outline(doc, theta0) if method == "analytic" else None,
    )


def squeeze_view(result: CagingResult, gripper: GripperView) -> SqueezeView:
    """The animation of the core's squeeze from ``gripper``'s start configuration."""
    descent = squeeze(result.polygon, gripper.X, result.grid, result.pin_radius)
    path = descent.path
    if len(path) > MAX_SQUEEZE_FRAMES:
        keep = np.unique(np.linspace(0, len(path) - 1, MAX_SQUEEZE_FRAMES).round().astype(int))
        path = path[keep]
    contacts = axis_contacts(result.polygon, path, result.pin_radius)
    dx, dy = contacts.dx, contacts.dy
    # where an axis slides off the object the pins close fully on nothing: draw them at the last
    # finite opening
    for d in (dx, dy):
        finite = np.isfinite(d)
        if not finite.all():
            last = float(d[finite][-1]) if finite.any() else 2 * result.grid.radius
            d[~finite] = last
    frames = []
    x0, y0 = float(gripper.pins_start[0, 0]) * 2, float(gripper.pins_start[1, 1]) * 2
    first = path[0]
    for k in range(APPROACH_FRAMES):
        t = k / APPROACH_FRAMES
        opening = (x0 + t * (float(dx[0]) - x0), y0 + t * (float(dy[0]) - y0))
        frames.append(SqueezeFrame((float(first[0]), float(first[1]), float(first[2])), opening))
    for X, ox, oy in zip(path, dx, dy, strict=True):
        frames.append(SqueezeFrame((float(X[0]), float(X[1]), float(X[2])), (float(ox), float(oy))))
    outcome = gripper.squeeze or ("escaped" if descent.escaped else "ended")
    return SqueezeView(gripper.name, gripper.pose, tuple(frames), outcome)


def _photo(found: ImageSilhouette, polygon: FloatArray, centroid: FloatArray) -> Photo | None:
    rgb = found.image.rgb
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        return None
    s = found.silhouette.mm_per_px
    u = (polygon[:, 0] + centroid[0]) / s
    v = -(polygon[:, 1] + centroid[1]) / s
    h, w = rgb.shape[:2]
    pad = 4
    u0, u1 = max(int(u.min()) - pad, 0), min(math.ceil(u.max()) + pad, w)
    v0, v1 = max(int(v.min()) - pad, 0), min(math.ceil(v.max()) + pad, h)
    if u1 - u0 < 2 or v1 - v0 < 2:
        return None
    crop = rgb[v0:v1, u0:u1]
    scale = min(1.0, MAX_TEXTURE_PX / max(crop.shape[:2]))
    if scale < 1.0:
        import cv2

        size = (max(2, round(crop.shape[1] * scale)), max(2, round(crop.shape[0] * scale)))
        crop = cv2.resize(crop, size, interpolation=cv2.INTER_AREA)
        scale = crop.shape[1] / (u1 - u0)
    return Photo(
        np.ascontiguousarray(crop, dtype=np.uint8),
        (float(u0), float(v0)),
        float(scale),
        float(s),
        (float(centroid[0]), float(centroid[1])),
    )


def _fmt(v: Any, spec: str, unit: str = "") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return f"{v:{spec}}{unit}"


def _numbers(doc: Json) -> tuple[tuple[str, str], ...]:
    rows: list[tuple[str, str]] = []
    if doc.get("id"):
        rows.append(("result", str(doc["id"])))
    sets = doc.get("caging_set", {})
    for method in ("analytic", "learned"):
        cs = sets.get(method)
        if not cs:
            continue
        status = cs.get("status", "?")
        rows.append((f"{method}", status if status == "caged" else f"{status}: {cs.get('reason', '')}"))
        if status != "caged":
            continue
        rows.append((f"{method} area", _fmt(cs.get("area"), ".3f", " mm rad")))
        if cs.get("spill_depth") is not None:
            rows.append((f"{method} depth", _fmt(cs.get("spill_depth"), ".2f", " mm")))
        if cs.get("volume") is not None:
            rows.append((f"{method} volume", _fmt(cs.get("volume"), ".1f", " mm² rad")))
        sc = cs.get("stable_config")
        if sc:
            rows.append(
                (
                    f"{method} X0",
                    f"({sc['x_mm']:.2f} mm, {sc['y_mm']:.2f} mm, {math.degrees(sc['theta_rad']):.1f}°)",
                )
            )
    for pc in doc.get("pin_configurations") or []:
        m = pc["margins"]
        theta = m.get("theta_rad")
        rows.append(
            (
                f"{pc['kind']} margins",
                f"±{_fmt(m.get('x_mm'), '.2f', ' mm')} / "
                f"±{_fmt(None if theta is None else math.degrees(theta), '.1f', '°')}",
            )
        )
        rows.append((f"{pc['kind']} squeeze", str(pc.get("squeeze", {}).get("outcome", "n/a"))))
    rows.append(("model version", str(doc.get("model_version") or "none (analytic only)")))
    sims = doc.get("similarities") or {}
    for k, s in enumerate(sims.get("top", [])[:3]):
        rows.append((f"similar #{k + 1}", f"{s['task']} ({s['view']}) Sv {_fmt(s.get('score'), '.3f')}"))
    if doc.get("agreement"):
        rows.append(("IoU learned vs exact", _fmt(doc["agreement"].get("iou"), ".3f")))
    return tuple(rows)


def view_model(
    document: Json,
    result: CagingResult | None = None,
    pins: list[PinConfiguration] | None = None,
    found: ImageSilhouette | None = None,
    *,
    object_height_mm: float = DEFAULT_OBJECT_HEIGHT_MM,
    animate: bool = True,
) -> ViewModel:
    """The view of one result: its document, and the exact result and pins when the caller has them
    (without them: the object and the section only, no basin, landscape or animation)."""
    if not (math.isfinite(object_height_mm) and object_height_mm > 0):
        raise ValueError(f"object_height_mm must be > 0, got {object_height_mm!r}")
    obj = document["object"]
    if result is not None:
        polygon = np.asarray(result.polygon, dtype=np.float64)
        centroid = np.asarray(result.centroid_input, dtype=np.float64)
        pin_radius = result.pin_radius
    else:
        raw = _array(obj["polygon_mm"])
        centroid = (
            np.asarray(obj["centroid_mm"], dtype=np.float64)
            if obj.get("centroid_mm")
            else polygon_centroid(raw)
        )
        polygon = raw - centroid
        pin_radius = float(document.get("pin_radius_mm") or 0.0)
    if result is not None and pins is not None:
        grippers = _grippers_from_pins(pins)
    else:
        grippers = _grippers_from_document(document, centroid)
    cspace = (
        _cspace_from_result(result, grippers, document)
        if result is not None
        else _cspace_from_document(document, grippers)
    )
    squeezes: tuple[SqueezeView, ...] = ()
    if animate and result is not None:
        squeezes = tuple(squeeze_view(result, gv) for gv in grippers if gv.is_start)
    photo = _photo(found, polygon, centroid) if found is not None else None
    return ViewModel(
        result_id=document.get("id"),
        polygon=polygon,
        centroid_input=(float(centroid[0]), float(centroid[1])),
        radius=max_radius(polygon, np.zeros(2)) + pin_radius,
        pin_radius=pin_radius,
        object_height=float(object_height_mm),
        grippers=tuple(grippers),
        cspace=cspace,
        squeezes=squeezes,
        numbers=_numbers(document),
        photo=photo,
    )
