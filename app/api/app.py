"""The FastAPI application: a thin HTTP layer over the core (app.pipeline), the stores and the trainer."""

from __future__ import annotations

import gc
import logging
import sys
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from functools import partial
from pathlib import Path
from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app import __version__
from app.api.heap import keep_freed_heap
from app.api.problems import PROBLEM_MEDIA_TYPE, Problem, install_problem_handlers
from app.api.routes import cages, calibrations, models, objects, system, views
from app.api.schemas import CageJsonRequest, ObjectUpload
from app.api.settings import Settings
from app.api.state import ServiceState
from app.api.timeouts import install_body_timeout
from app.api.warmup import WarmUp, warm_up_kernels

__all__ = ["create_app", "static_dir"]

log = logging.getLogger("cagenet.api")


def static_dir() -> Path | None:
    """The web page's folder: beside the package in a checkout or image, where ``pip install`` put it
    (pyproject.toml's data-files), else under the working folder."""
    candidates = (
        Path(__file__).resolve().parents[2] / "static",
        Path(sys.prefix) / "share" / "cagenet" / "static",
        Path.cwd() / "static",
    )
    for candidate in candidates:
        if (candidate / "index.html").is_file():
            return candidate
    return None


class BodyLimit:
    """Refuse request bodies over ``limit`` bytes with 413 problem+json, counting what arrives (a client
    can lie in Content-Length or send chunks without one), so a huge upload is cut off, not buffered.

    A declared Content-Length over the limit is answered before any of the body is read (a client
    waiting on ``Expect: 100-continue`` never sends it). A body that grows past the limit is answered
    the moment it does, from here, and the application is told the client left (``http.disconnect``):
    whatever it makes of that (ClientDisconnect, a 400 from FastAPI, an ExceptionGroup out of a
    ``BaseHTTPMiddleware``) is dropped, so no layer between here and the route can turn the 413 into
    something else.

    The 413, and any answer given before the application read its whole body (a 401 to an upload
    without the token), say ``Connection: close``: uvicorn would otherwise keep the connection and read
    the rest of the upload, however long, only to discard it.
    """

    def __init__(self, app: ASGIApp, limit: int) -> None:
        self.app, self.limit = app, limit

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = dict(scope.get("headers", []))
        declared = headers.get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > self.limit:
            await self._refuse(send, f"{int(declared):,} declared")
            return
        seen = 0
        started = cut_off = refused = False
        body_read = b"transfer-encoding" not in headers and declared in (None, b"0")

        async def counted() -> Message:
            nonlocal seen, cut_off, refused, body_read
            if cut_off:
                return {"type": "http.disconnect"}
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                body_read = not message.get("more_body", False)
                if seen > self.limit:
                    cut_off = True
                    if not started:  # a response under way cannot become a 413; it is cut short instead
                        await self._refuse(send, f"{seen:,} arrived")
                        refused = True
                    return {"type": "http.disconnect"}
            return message

        async def tracked(message: Message) -> None:
            nonlocal started
            if refused:
                return
            if message["type"] == "http.response.start":
                started = True
                if not body_read:
                    kept = [(k, v) for k, v in message.get("headers", []) if k.lower() != b"connection"]
                    message = {**message, "headers": [*kept, (b"connection", b"close")]}
            await send(message)

        try:
            await self.app(scope, counted, tracked)
        except Exception:
            if not refused:
                raise
            log.debug("%s %s failed after its body was cut off", scope["method"], scope["path"])

    async def _refuse(self, send: Send, measured: str) -> None:
        import json

        body = json.dumps(
            {
                "type": "urn:cagenet:problem:too-large",
                "title": "Request too large",
                "status": 413,
                "detail": f"the request body has more than {self.limit:,} bytes ({measured})",
            }
        ).encode()
        headers = [
            (b"content-type", PROBLEM_MEDIA_TYPE.encode()),
            (b"content-length", str(len(body)).encode()),
            (b"connection", b"close"),
        ]
        await send({"type": "http.response.start", "status": 413, "headers": headers})
        await send({"type": "http.response.body", "body": body})


def _openapi(app: FastAPI) -> dict[str, Any]:
    if app.openapi_schema is None:
        doc = get_openapi(
            title=app.title, version=app.version, description=app.description, routes=app.routes
        )
        schemas = doc.setdefault("components", {}).setdefault("schemas", {})
        # bodies parsed by hand (multipart or JSON on one path) are referenced from openapi_extra
        for model in (CageJsonRequest, ObjectUpload, Problem):
            schema = model.model_json_schema(ref_template="#/components/schemas/{model}")
            schemas.update(schema.pop("$defs", {}))
            schemas[model.__name__] = schema
        for path in doc.get("paths", {}).values():
            for operation in path.values():
                for status, response in operation.get("responses", {}).items():
                    content = response.get("content", {})
                    if str(status).startswith(("4", "5")) and "application/json" in content:
                        content[PROBLEM_MEDIA_TYPE] = content.pop("application/json")
        _document_token(app, doc)
        app.openapi_schema = doc
    return app.openapi_schema


def _document_token(app: FastAPI, doc: dict[str, Any]) -> None:
    """With a token configured, the writes declare the bearer scheme they need, so clients and
    generated tests know which calls to authenticate. The writes are the operations that document a
    401: ``require_writer`` answers it, and nothing else does."""
    state = getattr(app.state, "cagenet", None)
    if state is None or state.settings.api_token is None:
        return
    doc["components"].setdefault("securitySchemes", {})["bearer"] = {
        "type": "http",
        "scheme": "bearer",
        "description": "the service's CAGENET_API_TOKEN",
    }
    for path in doc.get("paths", {}).values():
        for operation in path.values():
            if "401" in operation.get("responses", {}):
                operation["security"] = [{"bearer": []}]


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the application (``uvicorn --factory app.api:create_app`` reads settings from CAGENET_*)."""
    settings = Settings() if settings is None else settings
    state = ServiceState.from_settings(settings)

    @asynccontextmanager
    async def lifespan(_: FastAPI) -> AsyncIterator[None]:
        # What the worker holds from its start (modules, the model) lives as long as it does: frozen,
        # the collector never walks it again, so a full collection costs a few ms instead of ~100.
        gc.collect()
        gc.freeze()
        if state.heap.enabled:  # freed memory stays for the next request; idle trims give it back
            keep_freed_heap()
        if state.settings.warm_up:
            state.warm_up = WarmUp(partial(warm_up_kernels, state.predictors.get, state.settings.grid))
            state.warm_up.start()
        try:
            yield
        finally:
            gc.unfreeze()  # several apps in one process (tests): theirs are collectable again
            state.jobs.shutdown()

    app = FastAPI(
        title="cagenet",
        version=__version__,
        description="Caging sets for a four-pin gripper from one image (Su, Chen, Qiao & Liu 2019). "
        "Errors are RFC 9457 problem+json.",
        lifespan=lifespan,
        # "/v1/objects/" is an empty name, refused like any other bad name (404 problem), not
        # redirected to the collection with the method kept (a DELETE sent to /v1/objects)
        redirect_slashes=False,
    )
    app.state.cagenet = state
    install_problem_handlers(app)
    for router in (
        cages.router,
        models.router,
        objects.router,
        system.router,
        views.router,
        calibrations.router,
    ):
        app.include_router(router)
    install_body_timeout(app, settings.body_timeout_s)  # before the metrics: see its docstring
    app.middleware("http")(state.metrics.middleware)

    page = static_dir()
    if page is not None:
        app.mount("/static", StaticFiles(directory=page), name="static")

        @app.get("/", include_in_schema=False)
        def index() -> FileResponse:
            return FileResponse(page / "index.html", media_type="text/html")

    app.openapi = lambda: _openapi(app)  # type: ignore[method-assign]
    app.add_middleware(BodyLimit, limit=settings.max_request_bytes)
    return app
