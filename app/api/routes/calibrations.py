"""Calibrations (camera -> table -> robot) and the execution exports of calibrated results.

``POST /v1/calibrations`` (an image with ArUco markers and their layout, or point pairs), ``GET`` the
list or one, ``DELETE``; ``GET /v1/cages/{id}/urscript`` and ``/waypoints``. See docs/calibration.md.
"""

from __future__ import annotations

import json
from typing import Any, Literal

from fastapi import APIRouter, Depends, Query, Request, Response
from starlette.concurrency import run_in_threadpool
from starlette.datastructures import UploadFile

from app.api.auth import require_writer
from app.api.bodies import invalid, json_body, media_type, parse_json
from app.api.problems import ProblemError, problem_responses
from app.api.state import ServiceState, service_state
from app.core.calibration import Calibration, MarkerLayout, calibrate_markers, robot_from_document
from app.core.calibration.document import result_waypoints
from app.core.calibration.poses import GraspMotion
from app.core.calibration.urscript import UrScriptOptions, urscript_program
from app.errors import (
    CalibrationAccuracyError,
    CalibrationError,
    CalibrationNotFoundError,
    CollinearPointsError,
    CorruptStoreError,
    DuplicateMarkerError,
    IllConditionedCalibrationError,
    InvalidInputError,
    MissingMarkersError,
)
from app.store.calibrations import CalibrationStore, StoredCalibration, parse_reference
from app.store.names import validate_name

__all__ = ["request_calibration", "router"]

router = APIRouter(tags=["calibrations"])

ConfigKind = Literal["stable", "tolerant"]

_SLUGS: tuple[tuple[type[CalibrationError], str, str], ...] = (
    (MissingMarkersError, "missing-markers", "Markers missing"),
    (DuplicateMarkerError, "duplicate-markers", "Duplicate markers"),
    (CollinearPointsError, "collinear-points", "Collinear calibration points"),
    (IllConditionedCalibrationError, "ill-conditioned", "Calibration ill-conditioned"),
    (CalibrationAccuracyError, "calibration-inaccurate", "Calibration error too large"),
    (CalibrationError, "calibration-refused", "Calibration refused"),
)

CALIBRATION_REQUEST_BODY: dict[str, Any] = {
    "required": True,
    "content": {
        "multipart/form-data": {
            "schema": {
                "type": "object",
                "required": ["name", "image", "layout"],
                "properties": {
                    "name": {"type": "string", "pattern": "^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$"},
                    "image": {"type": "string", "format": "binary", "description": "photo of the markers"},
                    "layout": {
                        "type": "string",
                        "description": 'JSON {"dictionary": "DICT_6X6_50", "marker_size_mm": 40, '
                        '"markers": {"3": [x_mm, y_mm, yaw_deg], ...}} (text or file)',
                    },
                    "robot": {
                        "type": "string",
                        "description": "JSON {table_to_base: {x_mm, y_mm, z_mm, yaw_deg}} or "
                        "{touched_points: [{table_mm, base_mm}, ...]}, optional mount",
                    },
                    "max_rms_px": {"type": "number", "exclusiveMinimum": 0},
                    "min_markers": {"type": "integer", "minimum": 1},
                },
            }
        },
        "application/json": {
            "schema": {
                "type": "object",
                "required": ["name", "pairs"],
                "properties": {
                    "name": {"type": "string"},
                    "pairs": {
                        "type": "array",
                        "minItems": 4,
                        "items": {
                            "type": "object",
                            "properties": {
                                "px": {"type": "array", "items": {"type": "number"}},
                                "table_mm": {"type": "array", "items": {"type": "number"}},
                            },
                        },
                    },
                    "image_size": {"type": "array", "items": {"type": "integer"}},
                    "robot": {"type": "object"},
                    "max_rms_px": {"type": "number", "exclusiveMinimum": 0},
                },
            }
        },
    },
}


def _store(state: ServiceState) -> CalibrationStore:
    return CalibrationStore(state.settings.resolved_calibrations_dir)


def _refused(error: CalibrationError) -> ProblemError:
    slug, title = next((s, t) for cls, s, t in _SLUGS if isinstance(error, cls))
    numbers = json.loads(json.dumps(error.numbers, default=str))
    return ProblemError(422, slug, title, str(error), numbers=numbers)


def _unknown(name: str) -> ProblemError:
    return ProblemError(404, "unknown-calibration", "Unknown calibration", f"no calibration {name[:80]!r}")


def _corrupt(error: CorruptStoreError) -> ProblemError:
    return ProblemError(
        503,
        "corrupt-calibration",
        "Calibration refused",
        f"the stored calibration is refused: {error.reason}",
    )


def _load(state: ServiceState, name: str, version: str | None) -> StoredCalibration:
    try:
        return _store(state).get(name, version)
    except CalibrationNotFoundError as error:
        raise ProblemError(404, "unknown-calibration", "Unknown calibration", str(error)) from None
    except CorruptStoreError as error:
        raise _corrupt(error) from None


async def request_calibration(
    state: ServiceState, reference: str | None, *, scale_given: bool
) -> Calibration | None:
    """The stored calibration a cage request names (``name`` or ``name@vNNNN``), or None.

    Raises
    ------
    ProblemError
        422 when ``mm_per_px`` is given too, 404 for an unknown name, 503 for a refused file.
    """
    if reference is None:
        return None
    if scale_given:
        raise ProblemError(
            422,
            "invalid-input",
            "Invalid input",
            "give calibration or mm_per_px, not both: the calibration maps pixels to table millimetres",
        )
    name, version = parse_reference(reference)
    stored = await run_in_threadpool(_load, state, name, version)
    try:
        return Calibration.from_document(
            stored.calibration, name=stored.name, version=stored.version, sha256=stored.sha256
        )
    except InvalidInputError as error:
        raise ProblemError(
            503, "corrupt-calibration", "Calibration refused", f"the stored calibration is unusable: {error}"
        ) from None


def _document(state: ServiceState, stored: StoredCalibration, *, full: bool) -> dict[str, Any]:
    calibration = Calibration.from_document(stored.calibration)
    doc: dict[str, Any] = {
        "name": stored.name,
        "version": stored.version,
        "created_at": stored.created_at,
        "sha256": stored.sha256,
        "summary": calibration.summary(),
        "links": {"self": f"/v1/calibrations/{stored.name}"},
    }
    if full:
        doc["versions"] = _store(state).versions(stored.name)
        doc["calibration"] = stored.calibration
    return doc


def _json_field(text: str | None, field: str) -> Any:
    return None if text is None else parse_json(text, field)


def _number(value: Any, field: str, default: float, kind: type = float) -> Any:
    if value is None:
        return default
    try:
        out = kind(value)
    except (TypeError, ValueError):
        raise invalid(field, f"must be a {kind.__name__}", "type_error") from None
    if not out > 0:
        raise invalid(field, "must be > 0", "greater_than")
    return out


async def _text_part(part: Any) -> str | None:
    if part is None:
        return None
    if isinstance(part, UploadFile):
        return (await part.read()).decode("utf-8", errors="replace")
    return str(part)


def _from_markers(
    state: ServiceState, image: bytes, layout_text: str, robot: Any, max_rms: float, minimum: int
) -> Calibration:
    from app.core.vision.decode import decode_image

    s = state.settings
    layout = MarkerLayout.from_json(layout_text)
    decoded = decode_image(image, max_bytes=s.max_image_bytes, max_pixels=s.max_image_pixels)
    table = calibrate_markers(decoded.rgb, layout, min_markers=minimum, max_rms_px=max_rms)
    frame, mount = robot_from_document(robot)
    return Calibration(table, frame, mount)


async def _parse(request: Request, state: ServiceState) -> tuple[str, Calibration]:
    s = state.settings
    content_type = media_type(request)
    if content_type == "application/json":
        body = await json_body(request)
        if not isinstance(body, dict) or "name" not in body or "pairs" not in body:
            raise invalid(None, "expected an object with name and pairs", "missing")
        unknown = sorted(set(body) - {"name", "pairs", "image_size", "robot", "max_rms_px"})
        if unknown:
            raise invalid(unknown[0], "unknown field", "extra_forbidden")
        name = validate_name("calibration", body["name"])
        size = body.get("image_size")
        if size is not None and not (
            isinstance(size, list) and len(size) == 2 and all(isinstance(v, int) and v > 0 for v in size)
        ):
            raise invalid("image_size", "must be [width, height] px", "value_error")
        max_rms = _number(body.get("max_rms_px"), "max_rms_px", s.calibration_max_rms_px)
        calibration = await run_in_threadpool(
            Calibration.from_points,
            {"pairs": body["pairs"]},
            body.get("robot"),
            image_size=None if size is None else (size[0], size[1]),
            max_rms_px=max_rms,
        )
        return name, calibration
    if content_type != "multipart/form-data":
        raise ProblemError(
            415,
            "unsupported-type",
            "Unsupported media type",
            "send multipart/form-data (an image with markers and their layout) "
            "or application/json (point pairs)",
        )
    form = await request.form(max_files=3, max_fields=8)
    try:
        known = {"name", "image", "layout", "robot", "max_rms_px", "min_markers"}
        unknown = sorted(set(form.keys()) - known)
        if unknown:
            raise invalid(unknown[0], "unknown form field", "extra_forbidden")
        image_part, name_field = form.get("image"), form.get("name")
        if not isinstance(name_field, str):
            raise invalid("name", "field required", "missing")
        if not isinstance(image_part, UploadFile):
            raise invalid("image", "an image file part is required", "missing")
        image = await image_part.read()
        layout_text = await _text_part(form.get("layout"))
        robot = _json_field(await _text_part(form.get("robot")), "robot")
        max_rms = _number(form.get("max_rms_px"), "max_rms_px", s.calibration_max_rms_px)
        minimum = _number(form.get("min_markers"), "min_markers", s.calibration_min_markers, int)
    finally:
        await form.close()
    if layout_text is None:
        raise invalid("layout", "the marker layout (JSON) is required", "missing")
    name = validate_name("calibration", name_field)
    calibration = await run_in_threadpool(_from_markers, state, image, layout_text, robot, max_rms, minimum)
    return name, calibration


@router.post(
    "/v1/calibrations",
    status_code=201,
    dependencies=[Depends(require_writer)],
    openapi_extra={"requestBody": CALIBRATION_REQUEST_BODY},
    responses=problem_responses(400, 401, 403, 413, 415, 422, 503),
    summary="Calibrate the camera to the table (markers or point pairs) and the table to the robot",
)
async def create_calibration(request: Request, response: Response) -> dict[str, Any]:
    state = service_state(request)
    try:
        name, calibration = await _parse(request, state)
    except CalibrationError as error:
        raise _refused(error) from None
    stored = await run_in_threadpool(_store(state).save, name, calibration.document())
    response.headers["Location"] = f"/v1/calibrations/{stored.name}"
    return _document(state, stored, full=True)


@router.get("/v1/calibrations", summary="The stored calibrations (latest version of each)")
def list_calibrations(request: Request) -> dict[str, Any]:
    state = service_state(request)
    entries: list[dict[str, Any]] = []
    for item in _store(state).latest():
        if isinstance(item, CorruptStoreError):
            entries.append({"name": item.path.rsplit("/", 2)[-2], "valid": False, "reason": item.reason})
        else:
            entries.append(_document(state, item, full=False) | {"valid": True})
    return {"calibrations": entries}


@router.get("/v1/calibrations/{name}", responses=problem_responses(404, 422, 503))
def get_calibration(
    name: str, request: Request, version: str | None = Query(None, pattern=r"^v[0-9]{4,12}$")
) -> dict[str, Any]:
    state = service_state(request)
    validate_name("calibration", name)
    return _document(state, _load(state, name, version), full=True)


@router.delete(
    "/v1/calibrations/{name}",
    status_code=204,
    response_class=Response,
    dependencies=[Depends(require_writer)],
    responses=problem_responses(401, 403, 404, 422, 503),
)
def delete_calibration(name: str, request: Request) -> Response:
    state = service_state(request)
    try:
        _store(state).delete(name)
    except CalibrationNotFoundError:
        raise _unknown(name) from None
    return Response(status_code=204)


# ---------------------------------------------------------------------------------------------------
# execution exports of calibrated results


def _motion(state: ServiceState) -> GraspMotion:
    s = state.settings
    return GraspMotion(s.ur_approach_height_mm, s.ur_grasp_height_mm, s.ur_lift_height_mm)


def _options(state: ServiceState) -> UrScriptOptions:
    s = state.settings
    return UrScriptOptions(
        open_output=s.ur_open_output,
        close_output=s.ur_close_output,
        opening_analog_x=s.ur_opening_analog_x,
        opening_analog_y=s.ur_opening_analog_y,
        joint_speed_rad_s=s.ur_joint_speed_rad_s,
        joint_acceleration_rad_s2=s.ur_joint_acceleration_rad_s2,
        linear_speed_mm_s=s.ur_linear_speed_mm_s,
        descent_speed_mm_s=s.ur_descent_speed_mm_s,
        linear_acceleration_mm_s2=s.ur_linear_acceleration_mm_s2,
        open_wait_s=s.ur_open_wait_s,
        close_wait_s=s.ur_close_wait_s,
    )


def _calibrated_result(state: ServiceState, result_id: str, kind: str) -> tuple[dict[str, Any], Any]:
    doc = state.results.document(result_id)
    if doc is None:
        raise ProblemError(
            404,
            "unknown-result",
            "Unknown result",
            f"no recent result with id {result_id[:40]!r} (results are kept for the last few requests)",
        )
    if "calibration" not in doc:
        raise ProblemError(
            409,
            "not-calibrated",
            "Result has no robot frame",
            "this result was computed without a calibration (mm_per_px or a polygon): robot poses need "
            "POST /v1/cages with a calibration",
        )
    try:
        return doc, result_waypoints(doc, kind, _motion(state))
    except InvalidInputError as error:
        raise ProblemError(409, "no-configuration", "No such pin configuration", str(error)) from None


@router.get(
    "/v1/cages/{result_id}/urscript",
    response_class=Response,
    tags=["cages"],
    responses={200: {"content": {"text/plain": {}}}, **problem_responses(404, 409, 422)},
    summary="The grasp as a URScript program for a Universal Robots arm (calibrated results only)",
)
def get_urscript(result_id: str, request: Request, config: ConfigKind = "stable") -> Response:
    state = service_state(request)
    doc, (calibration, _, waypoints) = _calibrated_result(state, result_id, config)
    try:
        program = urscript_program(
            calibration,
            waypoints,
            stroke_mm=float(doc.get("request", {}).get("stroke_mm") or 150.0),
            options=_options(state),
            label=f"result {result_id} config {config}",
        )
    except InvalidInputError as error:
        raise ProblemError(409, "not-executable", "Grasp not executable", str(error)) from None
    return Response(
        program,
        media_type="text/plain; charset=utf-8",
        headers={"Content-Disposition": f'inline; filename="cagenet_{result_id[:12]}_{config}.script"'},
    )


@router.get(
    "/v1/cages/{result_id}/waypoints",
    tags=["cages"],
    responses=problem_responses(404, 409, 422),
    summary="The grasp as a plain list of base-frame waypoints (calibrated results only)",
)
def get_waypoints(result_id: str, request: Request, config: ConfigKind = "stable") -> list[dict[str, Any]]:
    state = service_state(request)
    _, (_, _, waypoints) = _calibrated_result(state, result_id, config)
    return [w.document() for w in waypoints]
