"""One caging request, from a polygon or image bytes to the result document: what the CLI and the service run.

The request names what to compute (``method``) and how; the outcome holds the document of SPEC §7 and
the objects behind it (the exact caging result, its pin configurations, the silhouette), so that a
caller can draw or re-use them without recomputing.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

from app.core.caging import CagingResult, caging_set
from app.core.pins import PinConfiguration, pin_configurations
from app.core.vision import Polarity
from app.core.vision.decode import DEFAULT_MAX_BYTES, DEFAULT_MAX_PIXELS
from app.core.vision.pipeline import ImageSilhouette, image_silhouette
from app.errors import InvalidInputError

if TYPE_CHECKING:
    from app.core.calibration import Calibration
    from app.training.models import StoredPredictor

__all__ = [
    "METHODS",
    "VERIFY_MODES",
    "CageOutcome",
    "CageRequest",
    "Method",
    "PredictorSource",
    "Verify",
    "recompute_exact",
    "run_cage",
]

Method = Literal["analytic", "learned", "both"]
METHODS: tuple[Method, ...] = ("analytic", "learned", "both")
Verify = Literal["none", "physics"]
VERIFY_MODES: tuple[Verify, ...] = ("none", "physics")

# Returns the predictor of a version (None: the current default) and the milliseconds its load took
# (0 when it came from a cache). The CLI reads the store each time, the service keeps loaded versions.
PredictorSource = Callable[[str | None], "tuple[StoredPredictor, float]"]


@dataclass(frozen=True)
class CageRequest:
    """What to compute. Exactly one of ``polygon_mm`` and ``image`` is given."""

    method: Method = "analytic"
    polygon_mm: Any = None
    image: bytes | None = None
    mask: bytes | None = None
    mm_per_px: float = 1.0
    roi: tuple[int, int, int, int] | None = None
    polarity: Polarity = Polarity.AUTO
    grabcut: bool = False
    max_bytes: int = DEFAULT_MAX_BYTES
    max_pixels: int = DEFAULT_MAX_PIXELS
    pin_radius_mm: float = 0.0
    grid_shape: tuple[int, int, int] | None = None
    tolerance_mm: float | None = None
    clearance_mm: float = 2.0
    stroke_mm: float = 150.0
    model_version: str | None = None
    # physics verification (issue 8): simulate the suggested starts and samples in pymunk
    verify: Verify = "none"
    verify_samples: int = 20
    verify_seed: int = 0
    verify_time_budget_s: float = 5.0
    # calibration (issue 10): camera -> table -> robot; replaces mm_per_px (docs/calibration.md)
    calibration: Calibration | None = None

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise InvalidInputError(f"method must be one of {', '.join(METHODS)}, got {self.method!r}")
        if (self.polygon_mm is None) == (self.image is None):
            raise InvalidInputError("give exactly one of a polygon (polygon_mm) and an image")
        if not self.mm_per_px > 0:
            raise InvalidInputError(f"mm_per_px must be > 0, got {self.mm_per_px!r}")
        if not self.pin_radius_mm >= 0:
            raise InvalidInputError(f"pin_radius_mm must be >= 0, got {self.pin_radius_mm!r}")
        if self.verify not in VERIFY_MODES:
            raise InvalidInputError(f"verify must be one of {', '.join(VERIFY_MODES)}, got {self.verify!r}")
        if self.verify == "physics" and self.method == "learned":
            raise InvalidInputError(
                "verify=physics simulates the exact caging set's starts: use method analytic or both"
            )
        if self.calibration is not None and self.mm_per_px != 1.0:
            raise InvalidInputError("give calibration or mm_per_px, not both (the calibration is the scale)")


@dataclass
class CageOutcome:
    document: dict[str, Any]
    result: CagingResult | None = None
    pins: list[PinConfiguration] = field(default_factory=list)
    found: ImageSilhouette | None = None
    version: str | None = None


def run_cage(request: CageRequest, predictors: PredictorSource | None = None) -> CageOutcome:
    """Compute what ``request`` asks for.

    Raises
    ------
    InvalidInputError, ImageError, SegmentationError
        Bad input; the message names what is wrong.
    StoreError
        ``learned`` or ``both`` and the model cannot be loaded (no default, unknown or corrupt version).
    """
    from app.report import (
        add_learned,
        caging_document,
        learned_document,
        silhouette_document,
    )

    started = time.perf_counter()
    found = None
    if request.image is not None:
        found = image_silhouette(
            request.image,
            request.mm_per_px,
            roi=request.roi,
            mask_data=request.mask,
            polarity=request.polarity,
            grabcut=request.grabcut,
            max_bytes=request.max_bytes,
            max_pixels=request.max_pixels,
        )
        points = found.silhouette.polygon_mm
        if request.calibration is not None:  # calibration: the sub-pixel contour onto the table plane
            sil = found.silhouette
            points = request.calibration.table.rectify(sil.contour_px, sil.image_size)
    else:
        points = request.polygon_mm
    learned = None
    if request.method in ("learned", "both"):
        if predictors is None:
            raise InvalidInputError(f"method {request.method!r} needs a model store")
        stored, load_ms = predictors(request.model_version)
        learned = (stored, stored.predictor.predict(points), load_ms)
    image_ms = {} if found is None else {f"image_{k}": v for k, v in found.timings_ms.items() if k != "total"}
    if request.method == "learned":
        assert learned is not None
        doc = learned_document(points, learned[0].version, learned[1], request.pin_radius_mm)
        doc["timings_ms"] = (
            {k: round(v, 3) for k, v in image_ms.items()}
            | {"load_model": round(learned[2], 3)}
            | doc["timings_ms"]
        )
        outcome = CageOutcome(doc, found=found, version=learned[0].version)
    else:
        result = caging_set(
            points,
            pin_radius=request.pin_radius_mm,
            grid_shape=request.grid_shape,
            tolerance_mm=request.tolerance_mm,
        )
        t_pins = time.perf_counter()
        pins = pin_configurations(result, clearance_mm=request.clearance_mm, stroke_mm=request.stroke_mm)
        extra = image_ms | {"pins": 1e3 * (time.perf_counter() - t_pins)}
        scale = request.mm_per_px if found is not None and request.calibration is None else None
        doc = caging_document(result, pins, extra, scale)
        _add_trust(doc, result)
        if request.verify == "physics":
            _add_verification(doc, result, pins, request)
        version = None
        if learned is not None:
            add_learned(doc, result, learned[0].version, learned[1], learned[2])
            version = learned[0].version
        outcome = CageOutcome(doc, result, pins, found, version)
    if found is not None:
        outcome.document["object"]["image"] = silhouette_document(found)
    outcome.document["method"] = request.method
    # what is needed to recompute this result exactly (a plot or 3-D view on another worker)
    outcome.document["request"] = {
        "method": request.method,
        "pin_radius_mm": request.pin_radius_mm,
        "grid_shape": None if request.grid_shape is None else list(request.grid_shape),
        "tolerance_mm": request.tolerance_mm,
        "clearance_mm": request.clearance_mm,
        "stroke_mm": request.stroke_mm,
        "mm_per_px": request.mm_per_px if request.image is not None else None,
        "verify": request.verify,
    }
    if request.calibration is not None:  # calibration: robot poses, image px, the calibration used
        from app.core.calibration.document import add_calibration

        add_calibration(outcome.document, request.calibration, points if found is not None else None)
    outcome.document["timings_ms"]["total"] = round(1e3 * (time.perf_counter() - started), 3)
    return outcome


def _add_trust(doc: dict[str, Any], result: CagingResult) -> None:
    """Flag a caging set outside the regime where physics verified it (docs/method.md), rather than
    returning it as if it were as good as the others."""
    from app.physics import trust_regime

    if result.primary is None:
        return
    trust = trust_regime(result.polygon, result, pin_radius=result.pin_radius)
    doc["caging_set"]["analytic"]["trust"] = {
        "trusted": trust["trusted"],
        "reason": trust["reason"],
        "solidity": round(float(trust["solidity"]), 6),
        "thin_part_cells": round(float(trust["thin_part_cells"]), 3),
        "cliff_ratio": None if trust["cliff_ratio"] is None else round(float(trust["cliff_ratio"]), 3),
    }
    if not trust["trusted"]:
        doc.setdefault("warnings", []).append(f"caging set not trusted: {trust['reason']}")


def _add_verification(
    doc: dict[str, Any], result: CagingResult, pins: list[PinConfiguration], request: CageRequest
) -> None:
    from app.physics import verify_caging

    started = time.perf_counter()
    verification = verify_caging(
        result,
        pins,
        request.verify_samples,
        request.verify_samples,
        seed=request.verify_seed,
        time_budget_s=request.verify_time_budget_s,
    )
    doc["verification"] = {"engine": "pymunk", **verification.to_dict()}
    doc["timings_ms"]["verify"] = round(1e3 * (time.perf_counter() - started), 3)


def recompute_exact(document: dict[str, Any]) -> CageOutcome:
    """The exact result behind a stored result document, recomputed from its polygon and request.

    The grid is the one the document reports, so the caging set and pin configurations equal the
    original ones (the computation is deterministic).
    """
    asked = document.get("request", {})
    grid = document["grid"]
    return run_cage(
        CageRequest(
            polygon_mm=document["object"]["polygon_mm"],
            pin_radius_mm=document["pin_radius_mm"],
            grid_shape=(grid["nx"], grid["ny"], grid["nt"]),
            tolerance_mm=grid["tolerance_mm"],
            clearance_mm=asked.get("clearance_mm", 2.0),
            stroke_mm=asked.get("stroke_mm", 150.0),
        )
    )
