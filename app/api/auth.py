"""Bearer-token check for writes: open when no token is configured, 401 without one, 403 for a wrong one."""

from __future__ import annotations

import hmac
from collections.abc import Callable, Coroutine
from typing import Any

from fastapi import Request, Response
from fastapi.routing import APIRoute

from app.api.problems import ProblemError
from app.api.state import service_state

__all__ = ["TokenFirstRoute", "require_writer"]


def require_writer(request: Request) -> None:
    token = service_state(request).settings.api_token
    if token is None:
        return
    header = request.headers.get("authorization", "")
    scheme, _, given = header.partition(" ")
    if scheme.lower() != "bearer" or not given.strip():
        error = ProblemError(
            401, "unauthorized", "Authentication required", "this write needs 'Authorization: Bearer <token>'"
        )
        error.headers["WWW-Authenticate"] = 'Bearer realm="cagenet"'
        raise error
    # constant-time: the comparison's duration tells nothing about the token
    if not hmac.compare_digest(given.strip().encode(), token.get_secret_value().encode()):
        raise ProblemError(403, "forbidden", "Forbidden", "the bearer token is not valid")


class TokenFirstRoute(APIRoute):
    """A route whose ``require_writer`` runs before FastAPI reads its declared body.

    FastAPI reads and decodes a declared body before it solves any dependency, so without this a
    client with no token is told its JSON is malformed (422) instead of that it needs the token (401),
    and the service parses the upload of a client that may not write at all.
    """

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()
        if not any(d.dependency is require_writer for d in self.dependencies):
            return handler

        async def token_first(request: Request) -> Response:
            require_writer(request)
            return await handler(request)

        return token_first
