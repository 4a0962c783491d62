"""POST /v1/cages and the recent results: the caging set of an object from its image or polygon."""

from __future__ import annotations

import gc
import uuid
from typing import Any

import anyio
from fastapi import APIRouter, Request, Response
from starlette.datastructures import UploadFile

from app.api.bodies import invalid, json_body, media_type, validated
from app.api.problems import ProblemError, problem_responses
from app.api.routes.calibrations import request_calibration
from app.api.schemas import CageFormParams, CageJsonRequest, CageResult
from app.api.state import ServiceState, service_state
from app.pipeline import CageOutcome, CageRequest, recompute_exact, run_cage

router = APIRouter(prefix="/v1/cages", tags=["cages"])

FORM_FIELDS = set(CageFormParams.model_fields)
FILE_FIELDS = {"image", "mask"}

CAGE_REQUEST_BODY: dict[str, Any] = {
    "required": True,
    "content": {
        "multipart/form-data": {
            "schema": {
                "type": "object",
                "required": ["image"],
                "properties": {
                    "image": {
                        "type": "string",
                        "format": "binary",
                        "description": "PNG, JPEG, BMP, TIFF or GIF photo of one object on a plain "
                        "background, or a binary mask (object non-zero)",
                    },
                    "mask": {
                        "type": "string",
                        "format": "binary",
                        "description": "optional binary mask of the same size: skips segmentation",
                    },
                    "mm_per_px": {"type": "number", "exclusiveMinimum": 0, "maximum": 1000, "default": 1.0},
                    "pin_radius_mm": {"type": "number", "minimum": 0, "maximum": 1000, "default": 0},
                    "method": {"type": "string", "enum": ["learned", "analytic", "both"], "default": "both"},
                    "model_version": {"type": "string"},
                    "roi": {"type": "string", "description": "x,y,w,h in px"},
                    "polarity": {"type": "string", "enum": ["auto", "dark", "light"], "default": "auto"},
                    "grabcut": {"type": "boolean", "default": False},
                    "clearance_mm": {"type": "number", "minimum": 0, "maximum": 1000, "default": 2.0},
                    "stroke_mm": {"type": "number", "exclusiveMinimum": 0, "maximum": 10000, "default": 150},
                    "calibration": {"type": "string", "description": "stored calibration name"},
                    "verify": {"type": "string", "enum": ["none", "physics"], "default": "none"},
                },
            }
        },
        "application/json": {"schema": {"$ref": "#/components/schemas/CageJsonRequest"}},
    },
}


async def _request_from_form(request: Request, state: ServiceState) -> CageRequest:
    form = await request.form(max_files=2, max_fields=len(FORM_FIELDS) + 2)
    try:
        unknown = sorted(set(form.keys()) - FORM_FIELDS - FILE_FIELDS)
        if unknown:
            raise invalid(unknown[0], "unknown form field", "extra_forbidden")
        files: dict[str, bytes] = {}
        for name in FILE_FIELDS:
            part = form.get(name)
            if part is None:
                continue
            if not isinstance(part, UploadFile):
                raise invalid(name, "must be a file part", "file_expected")
            files[name] = await part.read()
        fields: dict[str, Any] = {k: v for k, v in form.items() if k in FORM_FIELDS and isinstance(v, str)}
        if "roi" in fields:
            parts = fields["roi"].replace(" ", ",").split(",")
            fields["roi"] = [p for p in parts if p]
        params: CageFormParams = validated(CageFormParams, fields)
    finally:
        await form.close()
    if "image" not in files and "mask" not in files:
        raise invalid("image", "an image (or a mask) file part is required", "missing")
    image = files.get("image", files.get("mask"))
    assert image is not None
    s = state.settings
    calibration = await request_calibration(state, params.calibration, scale_given="mm_per_px" in fields)
    return CageRequest(
        method=params.method,
        image=image,
        mask=files.get("mask") if "image" in files else None,
        mm_per_px=params.mm_per_px,
        roi=params.roi,
        polarity=params.polarity,
        grabcut=params.grabcut,
        max_bytes=s.max_image_bytes,
        max_pixels=s.max_image_pixels,
        pin_radius_mm=params.pin_radius_mm,
        grid_shape=s.grid,
        clearance_mm=params.clearance_mm,
        stroke_mm=params.stroke_mm,
        model_version=params.model_version,
        verify=params.verify,
        verify_samples=state.settings.verify_samples,
        verify_time_budget_s=state.settings.verify_time_budget_s,
        calibration=calibration,
    )


async def _request_from_json(request: Request, state: ServiceState) -> CageRequest:
    body = validated(CageJsonRequest, await json_body(request))
    limit = state.settings.max_polygon_vertices
    if len(body.polygon_mm) > limit:
        raise ProblemError(
            413,
            "too-large",
            "Polygon too large",
            f"polygon_mm has {len(body.polygon_mm):,} vertices, more than the limit of {limit:,}",
        )
    return CageRequest(
        method=body.method,
        polygon_mm=[list(p) for p in body.polygon_mm],
        pin_radius_mm=body.pin_radius_mm,
        grid_shape=state.settings.grid,
        clearance_mm=body.clearance_mm,
        stroke_mm=body.stroke_mm,
        model_version=body.model_version,
        verify=body.verify,
        verify_samples=state.settings.verify_samples,
        verify_time_budget_s=state.settings.verify_time_budget_s,
        calibration=await request_calibration(state, body.calibration, scale_given=False),
    )


def _links(result_id: str, outcome_doc: dict[str, Any]) -> dict[str, str]:
    base = f"/v1/cages/{result_id}"
    links = {"self": base, "view": f"{base}/view"}
    if "analytic" in outcome_doc["caging_set"]:
        links["plot"] = f"{base}/plot.png"
    if "calibration" in outcome_doc:  # calibration: the execution exports
        links |= {"urscript": f"{base}/urscript", "waypoints": f"{base}/waypoints"}
    return links


@router.post(
    "",
    response_model=CageResult,
    summary="Caging set and pin configurations of the object in an image, or of a polygon",
    openapi_extra={"requestBody": CAGE_REQUEST_BODY},
    responses=problem_responses(400, 404, 413, 415, 422, 503),
)
async def create_cage(request: Request) -> dict[str, Any]:
    state = service_state(request)
    content_type = media_type(request)
    if content_type == "multipart/form-data":
        cage_request = await _request_from_form(request, state)
    elif content_type == "application/json":
        cage_request = await _request_from_json(request, state)
    else:
        raise ProblemError(
            415,
            "unsupported-type",
            "Unsupported media type",
            "send multipart/form-data (an image) or application/json (a polygon), "
            f"not {content_type or 'nothing'}",
        )
    outcome: CageOutcome = await state.compute(run_cage, cage_request, state.predictors.get)
    result_id = uuid.uuid4().hex
    doc = outcome.document
    doc["id"] = result_id
    doc["links"] = _links(result_id, doc)
    doc.setdefault("model_version", None)
    # in a thread: the document goes to the workers' shared folder, which the event loop should not
    # wait on; it is there before the answer is, for a GET that reaches another worker
    await anyio.to_thread.run_sync(state.results.put, result_id, outcome)
    state.metrics.results.set(len(state.results))
    state.metrics.observe_stages(doc["timings_ms"])
    return doc


def _not_found(result_id: str) -> ProblemError:
    return ProblemError(
        404,
        "unknown-result",
        "Unknown result",
        f"no recent result with id {result_id[:40]!r} (results are kept for the last few requests)",
    )


@router.get("/{result_id}", response_model=CageResult, responses=problem_responses(404))
def get_cage(result_id: str, request: Request) -> dict[str, Any]:
    doc = service_state(request).results.document(result_id)
    if doc is None:
        raise _not_found(result_id)
    return doc


@router.get(
    "/{result_id}/plot.png",
    response_class=Response,
    responses={200: {"content": {"image/png": {}}}, **problem_responses(404, 409)},
    summary="The caging set over the g landscape, and the object between its pins",
)
async def get_plot(result_id: str, request: Request) -> Response:
    state = service_state(request)
    png = await state.compute(_plot, state, result_id)
    return Response(png, media_type="image/png", headers={"Cache-Control": "private, max-age=3600"})


def _plot(state: ServiceState, result_id: str) -> bytes:
    """The PNG of a recent result; recomputing its exact set when this worker no longer holds it is
    a caging computation, so it runs in a compute slot like one."""
    from app.plotting import render_caging_png

    outcome = state.results.outcome(result_id)
    if outcome is None or outcome.result is None:
        doc = state.results.document(result_id)
        if doc is None:
            raise _not_found(result_id)
        if "analytic" not in doc["caging_set"]:
            raise ProblemError(
                409,
                "no-analytic-result",
                "No exact caging set",
                "the plot shows the exact caging set: this result was computed with method 'learned'",
            )
        # Another worker (or an older request) computed it: recompute the exact set from the document.
        outcome = recompute_exact(doc)
    assert outcome.result is not None
    png: bytes = render_caging_png(outcome.result, outcome.pins)
    # A matplotlib figure is ~10,000 objects in reference cycles, promoted to the oldest generation
    # while it is drawn; left to the collector's own schedule, tens of figures (~6 MB each) wait for
    # a full collection. Collecting here is ~3 ms, the worker's start-up objects being frozen.
    gc.collect()
    return png
