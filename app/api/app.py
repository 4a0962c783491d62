"""The FastAPI application: a thin HTTP layer over the core (app.pipeline), the stores and the trainer."""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app import __version__
from app.api.problems import PROBLEM_MEDIA_TYPE, Problem, install_problem_handlers
from app.api.routes import cages, calibrations, models, objects, system, views
from app.api.schemas import CageJsonRequest, ObjectUpload
from app.api.settings import Settings
from app.api.state import ServiceState

__all__ = ["create_app", "static_dir"]

log = logging.getLogger("cagenet.api")


def static_dir() -> Path | None:
    """The web page's folder: beside the package in a checkout or image, else under the working folder."""
    for candidate in (Path(__file__).resolve().parents[2] / "static", Path.cwd() / "static"):
        if (candidate / "index.html").is_file():
            return candidate
    return None


class BodyLimit:
    """Refuse request bodies over ``limit`` bytes with 413, counting what arrives (a client can lie in
    Content-Length or send chunks without one) so a huge upload is cut off, not buffered."""

    def __init__(self, app: ASGIApp, limit: int) -> None:
        self.app, self.limit = app, limit

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = dict(scope.get("headers", [])).get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > self.limit:
            await self._refuse(send, int(declared))
            return
        seen = 0
        started = False

        async def counted() -> Message:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.limit:
                    raise _TooLargeError(seen)
            return message

        async def tracked(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, counted, tracked)
        except _TooLargeError as error:
            if not started:
                await self._refuse(send, error.seen)

    async def _refuse(self, send: Send, size: int) -> None:
        import json

        body = json.dumps(
            {
                "type": "urn:cagenet:problem:too-large",
                "title": "Request too large",
                "status": 413,
                "detail": f"the request body has more than {self.limit:,} bytes ({size:,} seen)",
            }
        ).encode()
        headers = [
            (b"content-type", PROBLEM_MEDIA_TYPE.encode()),
            (b"content-length", str(len(body)).encode()),
        ]
        await send({"type": "http.response.start", "status": 413, "headers": headers})
        await send({"type": "http.response.body", "body": body})


class _TooLargeError(Exception):
    def __init__(self, seen: int) -> None:
        super().__init__(seen)
        self.seen = seen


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
        app.openapi_schema = doc
    return app.openapi_schema


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the application (``uvicorn --factory app.api:create_app`` reads settings from CAGENET_*)."""
    settings = Settings() if settings is None else settings
    state = ServiceState.from_settings(settings)

    @asynccontextmanager
    async def lifespan(_: FastAPI) -> AsyncIterator[None]:
        yield
        state.jobs.shutdown()

    app = FastAPI(
        title="cagenet",
        version=__version__,
        description="Caging sets for a four-pin gripper from one image (Su, Chen, Qiao & Liu 2019). "
        "Errors are RFC 9457 problem+json.",
        lifespan=lifespan,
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
