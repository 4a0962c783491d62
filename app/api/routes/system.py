"""Health, readiness, metrics and service information."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request, Response
from fastapi.responses import JSONResponse

from app import __version__
from app.api.metrics import CONTENT_TYPE_LATEST
from app.api.schemas import Health, Info, Readiness
from app.api.state import service_state

router = APIRouter(tags=["system"])


@router.get("/healthz", response_model=Health, summary="The process answers")
def healthz() -> dict[str, str]:
    return {"status": "ok"}


@router.get(
    "/readyz",
    response_model=Readiness,
    responses={503: {"model": Readiness, "description": "no model can be served, or still warming up"}},
    summary="A model is loaded, the worker has warmed up, and predictions can be served",
)
def readyz(request: Request) -> Any:
    state = service_state(request)
    r = state.predictors.readiness()
    body = {"ready": r.ready, "model_version": r.version, "detail": r.detail}
    if r.ready and state.warm_up is not None and state.warm_up.pending:
        body |= {"ready": False, "detail": "warming up: a first caging loads the compiled kernels"}
    return body if body["ready"] else JSONResponse(body, status_code=503)


@router.get(
    "/metrics",
    response_class=Response,
    responses={200: {"content": {CONTENT_TYPE_LATEST: {}}}},
    summary="Prometheus metrics of this worker",
)
def metrics(request: Request) -> Response:
    return Response(service_state(request).metrics.exposition(), media_type=CONTENT_TYPE_LATEST)


@router.get("/v1/info", response_model=Info)
def info(request: Request) -> dict[str, Any]:
    state = service_state(request)
    s = state.settings
    try:
        default = state.store.default_version()
    except Exception:  # a damaged pointer is reported by /readyz; info stays up
        default = None
    return {
        "name": "cagenet",
        "version": __version__,
        "api_version": "1",
        "default_model": default,
        "limits": {
            "max_request_bytes": s.max_request_bytes,
            "max_image_bytes": s.max_image_bytes,
            "max_image_pixels": s.max_image_pixels,
            "max_polygon_vertices": s.max_polygon_vertices,
            "max_mesh_bytes": s.max_mesh_bytes,
        },
        "auth_required_for_writes": s.api_token is not None,
        "viewer_url": s.viewer_url,
        "links": {
            "docs": "/docs",
            "openapi": "/openapi.json",
            "models": "/v1/models",
            "objects": "/v1/objects",
        },
    }
