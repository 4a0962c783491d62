"""RFC 9457 problem details: every error the service returns, and the status each cagenet error maps to."""

from __future__ import annotations

import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match, Mount

from app.errors import (
    CagenetError,
    CorruptStoreError,
    ImageDecodeError,
    ImageTooLargeError,
    InvalidInputError,
    NoDefaultModelError,
    ObjectCutError,
    ObjectNotFoundError,
    ObjectTooSmallError,
    PhysicsUnavailableError,
    SegmentationError,
    SeveralObjectsError,
    StoreBusyError,
    StoreConflictError,
    StoreError,
    UnsupportedImageTypeError,
    VersionNotFoundError,
)

__all__ = ["PROBLEM_MEDIA_TYPE", "Problem", "ProblemError", "install_problem_handlers", "problem_responses"]

PROBLEM_MEDIA_TYPE = "application/problem+json"
TYPE_PREFIX = "urn:cagenet:problem:"
_METHODS = ("GET", "HEAD", "POST", "PUT", "PATCH", "DELETE", "OPTIONS")
log = logging.getLogger("cagenet.api")


class Problem(BaseModel):
    """RFC 9457 problem details; extra members carry what the caller needs to act (e.g. ``bboxes``)."""

    model_config = ConfigDict(extra="allow")

    type: str = Field(description="URN naming the kind of problem", examples=[f"{TYPE_PREFIX}no-object"])
    title: str
    status: int = Field(ge=400, le=599)
    detail: str
    instance: str | None = None


class ProblemError(Exception):
    """Raised by route code for problems that are not core errors (unknown id, missing token...)."""

    def __init__(self, status: int, slug: str, title: str, detail: str, **extra: Any) -> None:
        super().__init__(detail)
        self.status, self.slug, self.title, self.detail, self.extra = status, slug, title, detail, extra
        self.headers: dict[str, str] = {}


# Most specific first: the first class an error is an instance of decides.
_MAPPING: tuple[tuple[type[CagenetError], int, str, str], ...] = (
    (ImageTooLargeError, 413, "too-large", "Image too large"),
    (UnsupportedImageTypeError, 415, "unsupported-type", "Unsupported image type"),
    (ImageDecodeError, 400, "undecodable", "Image cannot be decoded"),
    (SeveralObjectsError, 422, "several-objects", "Several objects in the image"),
    (ObjectCutError, 422, "object-cut", "Object cut by the image border"),
    (ObjectTooSmallError, 422, "object-too-small", "Object too small"),
    (SegmentationError, 422, "no-object", "No object found"),
    (VersionNotFoundError, 404, "unknown-model-version", "Unknown model version"),
    (ObjectNotFoundError, 404, "unknown-object", "Unknown object"),
    (PhysicsUnavailableError, 503, "physics-unavailable", "Physics engine not installed"),
    (NoDefaultModelError, 503, "no-model", "No model"),
    (StoreConflictError, 409, "conflict", "Conflict with the store's state"),
    (StoreBusyError, 503, "store-busy", "Model store busy"),
    (CorruptStoreError, 503, "corrupt-model", "Model version refused"),
    (StoreError, 503, "store-error", "Model store error"),
    (InvalidInputError, 422, "invalid-input", "Invalid input"),
)


def _response(
    status: int, slug: str, title: str, detail: str, request: Request, **extra: Any
) -> JSONResponse:
    body = Problem(
        type=TYPE_PREFIX + slug, title=title, status=status, detail=detail, instance=request.url.path, **extra
    )
    return JSONResponse(body.model_dump(exclude_none=True), status_code=status, media_type=PROBLEM_MEDIA_TYPE)


def problem_for(error: CagenetError) -> tuple[int, str, str, dict[str, Any]]:
    """(status, slug, title, extra members) of a core error."""
    for cls, status, slug, title in _MAPPING:
        if isinstance(error, cls):
            extra: dict[str, Any] = {}
            if isinstance(error, SeveralObjectsError):
                extra = {"count": error.count, "bboxes": [list(b) for b in error.bboxes]}
            return status, slug, title, extra
    return 500, "internal", "Internal error", {}


# The 503s that pass by themselves (a lock held by a writer, a default not yet trained): the others
# (a damaged version, no physics engine) stay until an operator acts, and a retry loop would only hide them
_PASSING = (StoreBusyError, NoDefaultModelError)


def _without_paths(detail: str, request: Request) -> str:
    """The core's messages name files for a local user; a remote caller gets no server paths."""
    settings = getattr(getattr(request.app.state, "cagenet", None), "settings", None)
    if settings is None:
        return detail
    for root, label in ((settings.store, "<store>"), (settings.resolved_results_dir, "<results>")):
        for form in sorted({str(root.resolve()), str(root)}, key=len, reverse=True):
            if len(form) > 1:
                detail = detail.replace(form, label)
    return detail


def install_problem_handlers(app: FastAPI) -> None:
    """Make every error path answer with problem+json, validation errors (422) included."""

    @app.exception_handler(CagenetError)
    async def _cagenet(request: Request, error: CagenetError) -> JSONResponse:
        status, slug, title, extra = problem_for(error)
        response = _response(status, slug, title, _without_paths(str(error), request), request, **extra)
        if isinstance(error, _PASSING):
            response.headers["Retry-After"] = "5"
        return response

    @app.exception_handler(ProblemError)
    async def _api(request: Request, error: ProblemError) -> JSONResponse:
        response = _response(error.status, error.slug, error.title, error.detail, request, **error.extra)
        response.headers.update(error.headers)
        return response

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, error: RequestValidationError) -> JSONResponse:
        errors = [
            {
                "loc": [str(p) for p in e.get("loc", ())],
                "msg": str(e.get("msg", "")),
                "type": str(e.get("type")),
            }
            for e in error.errors()
        ]
        first = errors[0] if errors else {"loc": [], "msg": "invalid request"}
        where = ".".join(first["loc"][1:] if len(first["loc"]) > 1 else first["loc"]) or "request"
        detail = f"{where}: {first['msg']}" + (f" (and {len(errors) - 1} more)" if len(errors) > 1 else "")
        return _response(422, "validation", "Request validation failed", detail, request, errors=errors)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, error: StarletteHTTPException) -> JSONResponse:
        path = request.url.path
        known = {
            # FastAPI's JSON body that is not text, a malformed multipart body
            400: ("unparsable-body", "Request body cannot be parsed", str(error.detail)),
            404: ("not-found", "Not found", f"nothing at {path}: see /docs for the endpoints"),
            405: ("method-not-allowed", "Method not allowed", f"{request.method} is not allowed on {path}"),
        }
        slug, title, detail = known.get(error.status_code, ("http", "HTTP error", str(error.detail)))
        response = _response(error.status_code, slug, title, detail, request)
        if error.headers:
            response.headers.update(error.headers)
        allowed = _allowed_methods(request) if error.status_code == 405 else []
        if allowed:  # else the 405 is a mount's (static files), whose Allow is right
            response.headers["Allow"] = ", ".join(allowed)
        return response

    @app.exception_handler(Exception)
    async def _internal(request: Request, error: Exception) -> JSONResponse:
        # The traceback goes to the log, never to the client.
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return _response(500, "internal", "Internal error", "the service failed; see its log", request)


def _allowed_methods(request: Request) -> list[str]:
    """Every method some route takes on the request's path. Starlette's 405 names only the methods of
    the first route that matched the path, and FastAPI has one route per operation; asking each route
    whether it takes the path with each method needs nothing of how FastAPI nests included routers."""
    routes = [route for route in request.app.router.routes if not isinstance(route, Mount)]
    return [
        method
        for method in _METHODS
        if any(route.matches({**request.scope, "method": method})[0] is Match.FULL for route in routes)
    ]


def problem_responses(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses`` entries documenting problem+json bodies for ``statuses``."""
    return {
        s: {"model": Problem, "content": {PROBLEM_MEDIA_TYPE: {"schema": Problem.model_json_schema()}}}
        for s in statuses
    }
