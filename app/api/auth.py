"""Bearer-token check for writes: open when no token is configured, 401 without one, 403 for a wrong one."""

from __future__ import annotations

import hmac

from fastapi import Request

from app.api.problems import ProblemError
from app.api.state import service_state

__all__ = ["require_writer"]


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
