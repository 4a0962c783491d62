"""A deadline on receiving a request's body: a client that sends its upload a few bytes at a time
(slowloris) is answered 408 and disconnected instead of holding its connection for as long as it likes.

uvicorn bounds only the idle time between requests (``timeout_keep_alive``); once a request's headers
are in, it waits for the body for ever. The deadline runs from the moment the application gets the
request and covers every read until the last byte of the body; reads after that (a handler waiting for
the client to disconnect) are not bounded.
"""

from __future__ import annotations

import anyio
from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app.api.problems import PROBLEM_MEDIA_TYPE, TYPE_PREFIX, Problem

__all__ = ["BodyTimeout", "BodyTimeoutError", "install_body_timeout"]


class BodyTimeoutError(HTTPException):
    """The body did not arrive in time. An HTTPException so that FastAPI, reading a declared body
    parameter, passes it on instead of turning it into a 400 "error parsing the body"."""

    def __init__(self, seconds: float, received: int) -> None:
        super().__init__(
            408, f"the request body did not arrive within {seconds:g} s ({received:,} bytes came)"
        )
        self.seconds, self.received = seconds, received


def _timeout_response(error: BodyTimeoutError, path: str) -> JSONResponse:
    body = Problem(
        type=TYPE_PREFIX + "request-timeout",
        title="Request timeout",
        status=408,
        detail=str(error.detail),
        instance=path,
    )
    # the rest of the body may still be on its way: it cannot be told from a next request, so the
    # connection ends with this answer (uvicorn closes it after a response that says so)
    return JSONResponse(
        body.model_dump(exclude_none=True),
        status_code=408,
        media_type=PROBLEM_MEDIA_TYPE,
        headers={"Connection": "close"},
    )


class BodyTimeout:
    """Raise :class:`BodyTimeoutError` in the application's read of the body once ``seconds`` have passed
    since the request reached this middleware; answer 408 here if the error comes back out unanswered."""

    def __init__(self, app: ASGIApp, seconds: float) -> None:
        self.app, self.seconds = app, seconds

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        deadline = anyio.current_time() + self.seconds
        body_complete = False
        received = 0
        started = False

        async def bounded() -> Message:
            nonlocal body_complete, received
            if body_complete:
                return await receive()
            with anyio.move_on_at(deadline) as waiting:
                message = await receive()
            if waiting.cancelled_caught:
                raise BodyTimeoutError(self.seconds, received)
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                body_complete = not message.get("more_body", False)
            return message

        async def tracked(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, bounded, tracked)
        except BodyTimeoutError as error:
            # only reached when no exception handler answered (a read outside FastAPI's routes)
            if started:
                raise
            await _timeout_response(error, scope.get("path", ""))(scope, receive, send)


async def _handle(request: Request, error: Exception) -> JSONResponse:
    assert isinstance(error, BodyTimeoutError)
    return _timeout_response(error, request.url.path)


def install_body_timeout(app: FastAPI, seconds: float) -> None:
    """Bound the time to receive a request's body to ``seconds``, answered by an exception handler so
    that the request metrics count the 408.

    Call it before adding any ``BaseHTTPMiddleware`` (the metrics' ``app.middleware("http")``), so that
    this middleware runs inside it: that one reads the body for the application in a task group, and an
    error raised under it would come out as an ExceptionGroup, which no handler matches. Raised here,
    above it, the error reaches the route as itself."""
    app.add_exception_handler(BodyTimeoutError, _handle)
    app.add_middleware(BodyTimeout, seconds=seconds)
