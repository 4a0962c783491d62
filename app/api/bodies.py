"""Request bodies the routes parse by hand (one path takes multipart or JSON): media type, JSON,
pydantic validation, all failing as the 422 problems FastAPI's own validation gives."""

from __future__ import annotations

import json
from typing import Any, TypeVar

from fastapi import Request
from fastapi.exceptions import RequestValidationError
from pydantic import BaseModel, ValidationError

__all__ = ["invalid", "json_body", "media_type", "parse_json", "validated"]

Model = TypeVar("Model", bound=BaseModel)


def media_type(request: Request) -> str:
    """The request's content type without parameters, lower case ("" when absent)."""
    return request.headers.get("content-type", "").split(";")[0].strip().lower()


def invalid(field: str | None, msg: str, kind: str) -> RequestValidationError:
    """A validation error for the body (``field`` None) or one of its fields."""
    loc = ("body",) if field is None else ("body", field)
    return RequestValidationError([{"loc": loc, "msg": msg, "type": kind}])


def parse_json(text: str | bytes, field: str | None = None) -> Any:
    try:
        return json.loads(text)
    except ValueError as error:
        raise invalid(field, f"not JSON: {error}", "json_invalid") from None


async def json_body(request: Request) -> Any:
    return parse_json(await request.body())


def validated(model: type[Model], data: Any, where: str = "body") -> Model:
    try:
        return model.model_validate(data)
    except ValidationError as error:
        errors = [
            {"loc": (where, *e["loc"]), "msg": e["msg"], "type": e["type"], "input": e.get("input")}
            for e in error.errors(include_url=False, include_context=False)
        ]
        raise RequestValidationError(errors) from None
