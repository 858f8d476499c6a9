"""The one error shape of the HTTP API, the handlers that give every 4xx/5xx that shape, and the
``responses`` table each route documents its error codes with.

Every error body is an ``ApiError``: ``detail`` is one line a person can act on (the bad value
and what to do); a request that fails validation also lists its ``problems``, one per field, as
FastAPI found them. Bodies are written as ASCII JSON, so a string with an unpaired surrogate
(valid JSON, not valid UTF-8) echoed back can never turn a 4xx into a 500.
"""

from __future__ import annotations

import json
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match

MAX_SHOWN_CHARS = 80  # a bad value longer than this is cut in the error message

DESCRIPTIONS = {
    400: "A body that is not JSON (in UTF-8)",
    404: "No such session, recording or job",
    409: "Not possible in the current state (kinematic viewer, several sessions, clip of another checkpoint)",
    413: "An upload larger than the sandbox takes",
    422: "A value outside what the spec allows",
    500: "A recording file on disk that cannot be read (truncated or corrupt)",
    501: "Not available on this machine (MP4 rendering needs offscreen OpenGL)",
    503: "The sandbox is full (--max-sessions)",
    504: "The session did not answer in time",
}


class Problem(BaseModel):
    """One field that failed validation."""

    loc: list[str | int] = Field(description="where: 'body', 'query' or 'path', then the field")
    msg: str
    type: str


class ApiError(BaseModel):
    """The body of every error response."""

    detail: str = Field(description="what was wrong, which value, and what to do")
    problems: list[Problem] = Field(default_factory=list, description="for 422: one entry per field that failed")


class AsciiJSONResponse(JSONResponse):
    """JSON with non-ASCII characters escaped: always encodable, whatever a client sent."""

    def render(self, content: Any) -> bytes:
        return json.dumps(content, ensure_ascii=True, allow_nan=False, separators=(",", ":")).encode("ascii")


class ApiProblem(Exception):
    """An error a handler raises: answered as ``ApiError`` with this status."""

    def __init__(self, status: int, detail: str, headers: dict[str, str] | None = None) -> None:
        super().__init__(detail)
        self.status, self.detail, self.headers = status, detail, headers


def responses(*codes: int) -> dict[int | str, dict]:
    """The ``responses=`` of a route answering these error codes (422 overrides FastAPI's own)."""
    return {code: {"model": ApiError, "description": DESCRIPTIONS[code]} for code in codes}


def _shown(value: Any) -> str:
    text = ascii(value)
    return text if len(text) <= MAX_SHOWN_CHARS else text[: MAX_SHOWN_CHARS - 3] + "..."


def validation_detail(errors: list[dict]) -> str:
    """One line naming each bad field, what it must be and the value sent."""
    parts = []
    for e in errors:
        loc = [str(p) for p in e.get("loc", ())]
        where = ".".join(loc[1:]) or (loc[0] if loc else "request")
        got = f" (got {_shown(e['input'])})" if "input" in e and e.get("type") != "missing" else ""
        parts.append(f"{where}: {e.get('msg', 'invalid')}{got}")
    return "; ".join(parts) + "; see /docs for what each route accepts"


def _error(status: int, detail: str, problems: list[dict] | None = None,
           headers: dict[str, str] | None = None) -> AsciiJSONResponse:
    body = ApiError(detail=detail, problems=[Problem(**p) for p in problems or []])
    return AsciiJSONResponse(body.model_dump(), status_code=status, headers=headers)


def _allowed_methods(app: FastAPI, request: Request) -> str:
    """Every method some route serves at this path (Starlette's own 405 names only the first route's)."""
    methods: set[str] = set()
    for route in app.router.routes:
        match, _ = route.matches({**request.scope, "method": "__none__"})
        if match != Match.NONE:
            methods |= set(getattr(route, "methods", None) or ())
    return ", ".join(sorted(methods))


def install(app: FastAPI) -> None:
    """Give every error of ``app`` the ``ApiError`` shape."""

    @app.exception_handler(RequestValidationError)
    async def invalid(_request: Request, exc: RequestValidationError) -> AsciiJSONResponse:
        errors = list(exc.errors())
        problems = [{"loc": [p if isinstance(p, int) else str(p) for p in e.get("loc", ())],
                     "msg": str(e.get("msg", "")), "type": str(e.get("type", ""))} for e in errors]
        return _error(422, validation_detail(errors), problems)

    @app.exception_handler(ApiProblem)
    async def problem(_request: Request, exc: ApiProblem) -> AsciiJSONResponse:
        return _error(exc.status, exc.detail, headers=exc.headers)

    @app.exception_handler(StarletteHTTPException)
    async def http(request: Request, exc: StarletteHTTPException) -> AsciiJSONResponse:
        headers = dict(exc.headers or {})
        detail = str(exc.detail)
        if exc.status_code == 405:
            headers["Allow"] = _allowed_methods(app, request)
            detail = f"{request.method} is not served at {request.url.path}; allowed: {headers['Allow']}"
        elif exc.status_code == 404:
            detail = f"no route {request.url.path}; see /docs"
        elif exc.status_code == 400 and "parsing the body" in detail:
            detail = "the request body is not JSON in UTF-8: send a JSON object (see /docs) as application/json"
        return _error(exc.status_code, detail, headers=headers)
