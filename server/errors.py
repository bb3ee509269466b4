"""Errors a service raises, and the one shape every failure of the API takes: RFC 9457 problem
details (``application/problem+json``).

Every error body has ``type`` (a URN naming the kind of problem, or ``about:blank`` for a
plain HTTP status), ``title`` (short, the same for every problem of that type), ``status``,
``detail`` (what went wrong with this request, in words for the page) and ``instance`` (the
request path). A 422 also has ``errors``: one ``{"loc", "field", "msg", "type"}`` per invalid
field. The page recognises a sign-in that ended by ``type`` == :data:`SESSION_EXPIRED`.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from http import HTTPStatus
from typing import Any

from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field

from server.inputs import PATTERN_WORDS

PROBLEM_JSON = "application/problem+json"
_URN = "urn:rehab:problem:"

#: The problem types the API answers with (besides ``about:blank``).
VALIDATION = _URN + "validation-error"
NOT_SIGNED_IN = _URN + "not-signed-in"
SESSION_EXPIRED = _URN + "session-expired"
BAD_CREDENTIALS = _URN + "bad-credentials"
THROTTLED = _URN + "login-throttled"
CSRF = _URN + "csrf"
FORBIDDEN = _URN + "forbidden"
NOT_FOUND = _URN + "not-found"
CONFLICT = _URN + "conflict"
TOO_LARGE = _URN + "body-too-large"
UNAVAILABLE = _URN + "unavailable"
INTERNAL = _URN + "internal-error"


def problem_type(code: str) -> str:
    """The problem type of a cause named by ``code`` (an exercise's, for one:
    ``controller.protocol.messages.EXERCISE_PROBLEMS``)."""
    return _URN + code


_BY_STATUS = {
    401: NOT_SIGNED_IN,
    403: FORBIDDEN,
    404: NOT_FOUND,
    409: CONFLICT,
    413: TOO_LARGE,
    422: VALIDATION,
    503: UNAVAILABLE,
}


class FieldError(BaseModel):
    loc: list[str | int] = Field(description="where: body/query/path, then the field's path")
    field: str = Field(description="the field as a dotted path, without the leading body")
    msg: str
    type: str


class Problem(BaseModel):
    """RFC 9457 problem details: the body of every error response."""

    model_config = ConfigDict(extra="allow")
    type: str = Field(description="a URN naming the kind of problem, or about:blank")
    title: str
    status: int
    detail: str = Field(description="what went wrong, in words for the page")
    instance: str | None = Field(default=None, description="the request path")
    errors: list[FieldError] | None = Field(default=None, description="422: each bad field")


#: The error responses every operation documents (``FastAPI(responses=...)``).
def _problem_response(description: str) -> dict[str, Any]:
    schema = {"$ref": "#/components/schemas/Problem"}
    return {"model": Problem, "content": {PROBLEM_JSON: {"schema": schema}},
            "description": description}  # fmt: skip


PROBLEM_RESPONSES: dict[int | str, dict[str, Any]] = {
    "4XX": _problem_response("the request was refused (problem details)"),
    "5XX": _problem_response("the server failed (problem details)"),
}


class DomainError(Exception):
    """A request the domain refuses: ``status`` is the HTTP code, ``message`` the reason.

    ``type`` names the problem (default: by status), ``headers`` go on the response (e.g.
    ``Retry-After``), ``extra`` adds members to the problem body."""

    def __init__(
        self,
        status: int,
        message: str,
        *,
        type: str | None = None,
        headers: Mapping[str, str] | None = None,
        extra: Mapping[str, Any] | None = None,
    ) -> None:
        super().__init__(message)
        self.status = status
        self.message = message
        self.type = type or _BY_STATUS.get(status, "about:blank")
        self.headers = dict(headers or {})
        self.extra = dict(extra or {})


def not_found(what: str) -> DomainError:
    return DomainError(404, f"{what} not found")


def conflict(message: str) -> DomainError:
    return DomainError(409, message)


def invalid(message: str, field: str | None = None) -> DomainError:
    """A 422; with ``field``, the problem also lists it in ``errors``."""
    extra = {"errors": [field_error([field], message)]} if field else None
    return DomainError(422, message, extra=extra)


def title(status: int) -> str:
    try:
        return HTTPStatus(status).phrase
    except ValueError:
        return "Error"


def field_error(loc: Sequence[str | int], msg: str, kind: str = "value_error") -> dict[str, Any]:
    """One entry of a 422's ``errors``: where (``loc``, and ``field`` as a dotted path without
    the leading ``body``), what (``msg``) and the validator's ``type``."""
    parts = [str(p) for p in loc]
    shown = parts[1:] if len(parts) > 1 and parts[0] == "body" else parts
    return {"loc": list(loc), "field": ".".join(shown), "msg": msg, "type": kind}


def problem(
    status: int,
    detail: str,
    *,
    type: str | None = None,
    instance: str | None = None,
    headers: Mapping[str, str] | None = None,
    **extra: Any,
) -> JSONResponse:
    """An ``application/problem+json`` response."""
    body: dict[str, Any] = {
        "type": type or _BY_STATUS.get(status, "about:blank"),
        "title": title(status),
        "status": status,
        "detail": detail,
    }
    if instance is not None:
        body["instance"] = instance
    body.update(extra)
    return JSONResponse(
        status_code=status, content=body, headers=dict(headers or {}), media_type=PROBLEM_JSON
    )


def problem_of(error: DomainError, instance: str | None = None) -> JSONResponse:
    return problem(
        error.status,
        error.message,
        type=error.type,
        instance=instance,
        headers=error.headers,
        **error.extra,
    )


#: pydantic's error types whose message is a fixed sentence here (``{…}`` from its ``ctx``).
_WORDS = {
    "missing": "is required",
    "extra_forbidden": "is not a field of this request",
    "string_too_long": "must have at most {max_length} characters",
    "too_short": "must have at least {min_length} items",
    "too_long": "must have at most {max_length} items",
    "greater_than_equal": "must be at least {ge}",
    "greater_than": "must be more than {gt}",
    "less_than_equal": "must be at most {le}",
    "less_than": "must be less than {lt}",
    "int_type": "must be a whole number",
    "int_parsing": "must be a whole number",
    "int_from_float": "must be a whole number",
    "float_type": "must be a number",
    "float_parsing": "must be a number",
    "finite_number": "must be a finite number",
    "bool_type": "must be true or false",
    "bool_parsing": "must be true or false",
    "string_type": "must be text",
    "date_type": "must be a date (YYYY-MM-DD)",
    "date_parsing": "must be a date (YYYY-MM-DD)",
    "date_from_datetime_parsing": "must be a date (YYYY-MM-DD)",
    "datetime_parsing": "must be a date and time (ISO 8601)",
    "literal_error": "must be one of {expected}",
    "enum": "must be one of {expected}",
    "json_invalid": "is not valid JSON",
    "dict_type": "must be an object",
    "list_type": "must be a list",
}


def validation_message(error: Mapping[str, Any]) -> str:
    """One of pydantic's errors (``type``, ``msg``, ``ctx``) as words a page can show: no
    "Value error, " prefix, no regular expression, no "Input should be"."""
    kind = str(error.get("type", ""))
    ctx = error.get("ctx") or {}
    msg = str(error.get("msg", ""))
    if kind in ("value_error", "assertion_error"):
        cause = ctx.get("error")
        return (
            str(cause) if cause is not None else re.sub(r"^[A-Z][a-z]+ (error|failed), ", "", msg)
        )
    if kind == "string_pattern_mismatch":
        return PATTERN_WORDS.get(
            str(ctx.get("pattern", "")), "holds characters that are not allowed"
        )
    if kind == "string_too_short":
        n = int(ctx.get("min_length", 1))
        return "must not be empty" if n <= 1 else f"must have at least {n} characters"
    if kind in _WORDS:
        try:
            return _WORDS[kind].format(**ctx)
        except (KeyError, IndexError, ValueError):
            pass
    return re.sub(r"^(Input|Value|String|List) should ", "must ", msg)


def validation_detail(errors: Sequence[Mapping[str, Any]]) -> str:
    """One sentence naming every invalid field, for the page to show as is."""
    parts = [f"{e['field'] or 'request'}: {e['msg']}" for e in errors[:5]]
    more = f" (and {len(errors) - 5} more)" if len(errors) > 5 else ""
    return "invalid request: " + "; ".join(parts) + more
