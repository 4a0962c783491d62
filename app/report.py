"""The result document (SPEC §7): plain JSON-ready dicts built from the core's value objects.

The CLI prints it and the service will return it, so both speak one format.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from app.core.caging import Basin, BasinFamily, CagingResult, Section
from app.core.geometry import FloatArray, as_polygon, polygon_area, polygon_centroid
from app.core.learning.zero_shot import LearnedCaging
from app.core.pins import PinConfiguration
from app.core.vision.pipeline import ImageSilhouette

__all__ = [
    "add_learned",
    "caging_document",
    "caging_set_document",
    "learned_caging_set_document",
    "learned_document",
    "section_iou",
    "silhouette_document",
    "summary_lines",
]

TOP_SIMILARITIES = 5

Json = dict[str, Any]


def _r(v: float, nd: int = 6) -> float | None:
    """Round for JSON; non-finite values become null (JSON has no inf)."""
    return round(float(v), nd) if math.isfinite(v) else None


def _ring(ring: FloatArray) -> list[list[float | None]]:
    return [[_r(x), _r(t)] for x, t in ring]


def _config(X: tuple[float, float, float]) -> Json:
    return {"x_mm": _r(X[0]), "y_mm": _r(X[1]), "theta_rad": _r(X[2])}


def _section(section: Section) -> Json:
    return {
        "y_mm": _r(section.y0),
        "area": _r(section.area),
        "pieces": [
            {"exterior": _ring(p.exterior), "holes": [_ring(h) for h in p.holes], "area": _r(p.area)}
            for p in section.pieces
        ],
    }


def _basin(b: Basin) -> Json:
    return {
        "stable_config": _config(b.X0),
        "g0": _r(b.g0),
        "sigma_star": _r(b.sigma),
        "spill_depth": _r(b.depth),
        "stop_reason": b.stop_reason,
        "volume": _r(b.volume),
    }


def _family(f: BasinFamily) -> Json:
    doc = _basin(f.representative)
    doc["members"] = [_config(b.X0) for b in f.members]
    return doc


def _pins(pc: PinConfiguration, centroid_input: FloatArray, mm_per_px: float | None) -> Json:
    ox, oy, yaw = pc.T_object_gripper
    gripper_input = np.array([ox, oy]) + centroid_input
    pins_input = {
        "contact": pc.pins_in_object_frame(pc.pins_contact_gripper_mm) + centroid_input,
        "start": pc.pins_in_object_frame(pc.pins_start_gripper_mm) + centroid_input,
    }

    def pins(p: FloatArray, nd: int = 6) -> list[list[float | None]]:
        return [[_r(x, nd), _r(y, nd)] for x, y in p]

    doc: Json = {
        "kind": pc.kind,
        "config": _config(pc.X),
        "g": _r(pc.g),
        "margins": {
            "x_mm": _r(pc.margins.x),
            "theta_rad": _r(pc.margins.theta),
            "x_minus_mm": _r(pc.margins.x_minus),
            "x_plus_mm": _r(pc.margins.x_plus),
            "theta_minus_rad": _r(pc.margins.theta_minus),
            "theta_plus_rad": _r(pc.margins.theta_plus),
        },
        "contact_opening_mm": {
            "x_pair": _r(pc.contact_opening_mm[0]),
            "y_pair": _r(pc.contact_opening_mm[1]),
        },
        "start_opening_mm": {"x_pair": _r(pc.start_opening_mm[0]), "y_pair": _r(pc.start_opening_mm[1])},
        "fits_stroke": pc.fits_stroke,
        "squeeze": {"outcome": pc.squeeze.value, "final_config": _config(pc.squeeze_final)},
        "pins_gripper_mm": {
            "contact": pins(pc.pins_contact_gripper_mm),
            "start": pins(pc.pins_start_gripper_mm),
        },
        "pins_input_mm": {k: pins(v) for k, v in pins_input.items()},
        "gripper_pose_input": {
            "x_mm": _r(gripper_input[0]),
            "y_mm": _r(gripper_input[1]),
            "yaw_rad": _r(yaw),
        },
    }
    if mm_per_px is not None:
        # the polygon came from an image: input frame x = u s, y = -v s
        flip = np.array([1.0, -1.0]) / mm_per_px
        doc["pins_image_px"] = {k: pins(v * flip, 3) for k, v in pins_input.items()}
        u, v = gripper_input * flip
        doc["gripper_pose_image_px"] = {
            "u_px": _r(u, 3),
            "v_px": _r(v, 3),
            # the gripper's x-axis makes this angle with the image u axis, counter-clockwise as seen
            # with y up (clockwise on screen, where v points down)
            "yaw_rad": _r(yaw),
        }
    return doc


def caging_set_document(result: CagingResult) -> Json:
    """SPEC §7's caging-set object for the primary basin (or the no_cage outcome)."""
    if result.primary is None or result.section is None:
        return {
            "status": result.status.value,
            "reason": result.reason,
            "polygon": [],
            "area": 0.0,
            "volume": 0.0,
            "stable_config": None,
            "spill_depth": None,
        }
    pieces = [_ring(p.exterior) for p in result.section.pieces]
    doc = {
        "status": result.status.value,
        "reason": result.reason,
        "polygon": pieces[0] if len(pieces) == 1 and not result.section.pieces[0].holes else pieces,
        "area": _r(result.section.area),
        **_basin(result.primary),
        "section": _section(result.section),
        "family_size": len(result.families[0].members),
    }
    return doc


def caging_document(
    result: CagingResult,
    pins: list[PinConfiguration],
    extra_timings_ms: dict[str, float] | None = None,
    mm_per_px: float | None = None,
) -> Json:
    """The document `cagenet cage --json` prints: SPEC §7's fields that an analytic run computes.

    ``extra_timings_ms``: stages run after the caging set (pin configurations, ...); they are added to
    the per-stage timings and to ``total``. ``mm_per_px``: the polygon came from an image at this
    scale; the pin configurations then also carry image pixels.
    """
    timings = {k: v for k, v in result.timings_ms.items() if k != "total"}
    timings.update(extra_timings_ms or {})
    timings["total"] = result.timings_ms["total"] + sum((extra_timings_ms or {}).values())
    g = result.grid
    nx, ny, nt = g.shape
    return {
        "object": {
            "polygon_mm": _ring(result.polygon + result.centroid_input),
            "centroid_mm": [_r(c) for c in result.centroid_input],
            "area_mm2": _r(polygon_area(result.polygon)),
            "symmetry": {
                "rotation_order": result.symmetry.rotation_order,
                "mirror_angle_rad": None
                if result.symmetry.mirror_angle is None
                else _r(result.symmetry.mirror_angle),
            },
        },
        "pin_radius_mm": result.pin_radius,
        "caging_set": {"analytic": caging_set_document(result)},
        "basins": [_family(f) for f in result.families],
        "pin_configurations": [_pins(pc, result.centroid_input, mm_per_px) for pc in pins],
        "grid": {
            "nx": nx,
            "ny": ny,
            "nt": nt,
            "R_mm": _r(g.radius),
            "dx_mm": _r(g.dx),
            "dy_mm": _r(g.dy),
            "dtheta_rad": _r(g.dtheta),
            "tolerance_mm": _r(result.tolerance),
        },
        "timings_ms": {k: round(v, 3) for k, v in timings.items()},
        "frames": "X = (x, y, theta): object pose in the gripper frame, p_gripper = R(theta) p + (x, y); "
        "object frame = input axes, origin at the area centroid (object.centroid_mm)",
    }


def summary_lines(doc: Json) -> list[str]:
    """A few human-readable lines for the terminal."""
    cs = doc["caging_set"]["analytic"]
    grid = doc["grid"]
    lines = [
        f"grid {grid['nx']} x {grid['ny']} x {grid['nt']}, tolerance {grid['tolerance_mm']:.3f} mm, "
        f"{len(doc['basins'])} basin {'family' if len(doc['basins']) == 1 else 'families'}"
    ]
    if cs["status"] != "caged":
        lines.append(f"no cage: {cs['reason']}")
    else:
        sc = cs["stable_config"]
        lines.append(
            f"caged: X0 = ({sc['x_mm']:.2f} mm, {sc['y_mm']:.2f} mm, "
            f"{math.degrees(sc['theta_rad']):.1f} deg), "
            f"g0 = {cs['g0']:.2f} mm, spill {cs['sigma_star']:.2f} mm ({cs['stop_reason']}), "
            f"depth {cs['spill_depth']:.2f} mm"
        )
        lines.append(f"section area {cs['area']:.3f} mm rad, basin volume {cs['volume']:.2f} mm^2 rad")
        for pc in doc["pin_configurations"]:
            c, m = pc["config"], pc["margins"]
            lines.append(
                f"{pc['kind']:>8}: x {c['x_mm']:.2f} mm, theta {math.degrees(c['theta_rad']):.1f} deg, "
                f"margins +-{m['x_mm']:.2f} mm / +-{math.degrees(m['theta_rad']):.1f} deg, start opening "
                f"{pc['start_opening_mm']['x_pair']:.1f} x {pc['start_opening_mm']['y_pair']:.1f} mm"
                + ("" if pc["fits_stroke"] else " (exceeds the stroke)")
                + f", squeeze: {pc['squeeze']['outcome']}"
            )
    lines.append(f"time {doc['timings_ms']['total']:.1f} ms")
    return lines


def silhouette_document(found: ImageSilhouette) -> Json:
    """`cagenet segment --json`: the silhouette in mm and px, with where it came from."""
    sil = found.silhouette
    return {
        "polygon_mm": _ring(sil.polygon_mm),
        "contour_px": _ring(sil.contour_px),
        "area_px": _r(sil.area_px, 3),
        "area_mm2": _r(sil.area_mm2, 6),
        "area_fraction": _r(sil.area_fraction),
        "image_size": list(sil.image_size),
        "bbox_px": list(sil.bbox_px),
        "centroid_px": [_r(c, 3) for c in sil.centroid_px],
        "alpha_rad": _r(sil.alpha_rad),
        "mm_per_px": sil.mm_per_px,
        "method": found.segmentation.method,
        "frames": "polygon_mm: x = u mm_per_px, y = -v mm_per_px (image u right, v down; y up)",
        "timings_ms": {k: round(v, 3) for k, v in found.timings_ms.items()},
    }


def learned_caging_set_document(learned: LearnedCaging) -> Json:
    """The caging-set object of a prediction: the analytic one's keys; what the model does not predict
    (basin volume, spill depth) is null."""
    x0, y0, theta0 = learned.stable_config
    if learned.grasps_object:
        status = "caged"
        reason = "predicted by the model" + (
            ": no stored view is similar, the nearest object's code was used" if learned.extrapolated else ""
        )
    else:
        # the prediction is reported (a caller may want to see it) but never offered as a cage
        status = "no_cage"
        reason = "the model's predicted stable grasp misses the object (the pins do not touch it there)"
    return {
        "status": status,
        "reason": reason,
        "polygon": _ring(learned.polygon),
        "area": _r(learned.area),
        "volume": None,
        "stable_config": _config((x0, y0, theta0)),
        "spill_depth": None,
        "extrapolated": learned.extrapolated,
        "g_at_stable_mm": _r(learned.g_at_stable) if learned.grasps_object else None,
    }


def _similarities(version: str, learned: LearnedCaging, task_names: tuple[str, ...]) -> Json:
    return {
        "model_version": version,
        "top": [
            {"task": s.task, "view": s.view, "score": _r(s.score), "distance": _r(s.distance)}
            for s in learned.similarities[:TOP_SIMILARITIES]
        ],
        "weights": {
            name: _r(w) for name, w in zip(task_names, learned.weights / learned.weights.sum(), strict=True)
        },
    }


def section_iou(pieces: list[FloatArray], predicted: FloatArray, scale_mm: float) -> float:
    """IoU of two caging sections in the normalised plane (x / l, theta) (SPEC §3), the best over
    shifts of theta by whole turns (the two may be unwrapped about different angles)."""
    import shapely

    def norm(ring: FloatArray, shift: float = 0.0) -> Any:
        return shapely.Polygon(np.c_[ring[:, 0] / scale_mm, ring[:, 1] + shift]).buffer(0)

    truth = shapely.union_all([norm(p) for p in pieces])
    best = 0.0
    for turns in (-1, 0, 1):
        guess = norm(predicted, 2 * math.pi * turns)
        union = truth.union(guess).area
        if union > 0:
            best = max(best, truth.intersection(guess).area / union)
    return best


def add_learned(
    doc: Json, result: CagingResult, version: str, learned: LearnedCaging, load_ms: float
) -> None:
    """Add the learned set, the similarities and their agreement with the exact set to ``doc``."""
    doc["model_version"] = version
    doc["caging_set"]["learned"] = learned_caging_set_document(learned)
    doc["similarities"] = _similarities(version, learned, learned.task_names)
    if result.section is not None:
        pieces = [p.exterior for p in result.section.pieces]
        doc["agreement"] = {
            "iou": _r(section_iou(pieces, learned.polygon, result.scale_mm)),
            "plane": "x/l, theta",
        }
    else:
        doc["agreement"] = {"iou": 0.0, "plane": "x/l, theta", "note": "no exact cage"}
    timings = doc["timings_ms"]
    learned_ms = {f"learned_{k}": round(v, 3) for k, v in learned.timings_ms.items()}
    timings.update({"load_model": round(load_ms, 3), **learned_ms})
    timings["total"] = round(timings["total"] + load_ms + sum(learned.timings_ms.values()), 3)


def learned_document(points: Any, version: str, learned: LearnedCaging, pin_radius: float) -> Json:
    """The result document of a learned-only run: no grid, no basins; pin configurations need the
    exact landscape to check their squeeze and are left to the analytic method."""
    polygon = as_polygon(points)
    centroid = polygon_centroid(polygon)
    return {
        "object": {
            "polygon_mm": _ring(polygon),
            "centroid_mm": [_r(c) for c in centroid],
            "area_mm2": _r(abs(polygon_area(polygon))),
        },
        "pin_radius_mm": pin_radius,
        "model_version": version,
        "caging_set": {"learned": learned_caging_set_document(learned)},
        "similarities": _similarities(version, learned, learned.task_names),
        "pin_configurations": [],
        "timings_ms": {k: round(v, 3) for k, v in learned.timings_ms.items()}
        | {"total": round(sum(learned.timings_ms.values()), 3)},
        "frames": "X = (x, y, theta): object pose in the gripper frame, p_gripper = R(theta) p + (x, y); "
        "object frame = input axes, origin at the area centroid (object.centroid_mm)",
    }
