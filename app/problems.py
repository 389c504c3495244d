"""Errors as ``application/problem+json`` (RFC 9457): ``type``, ``title``, ``status``, ``detail`` and,
for validation, ``errors`` [{field, message}] with CONTRACT-style field paths."""

from __future__ import annotations

import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from app.repositories import PROBLEM_TYPE_BASE as TYPE_BASE

PROBLEM_JSON = "application/problem+json"
log = logging.getLogger("vbi.api")


class Problem(Exception):
    """An error the API answers with a problem document."""

    def __init__(
        self,
        status: int,
        type_: str,
        title: str,
        detail: str = "",
        errors: list[dict[str, str]] | None = None,
        headers: dict[str, str] | None = None,
    ):
        super().__init__(detail or title)
        self.status, self.type, self.title, self.detail = status, type_, title, detail
        self.errors, self.headers = errors, headers

    def document(self) -> dict[str, Any]:
        doc: dict[str, Any] = {
            "type": TYPE_BASE + self.type,
            "title": self.title,
            "status": self.status,
            "detail": self.detail,
        }
        if self.errors is not None:
            doc["errors"] = self.errors
        return doc


def not_found(what: str, ident: str) -> Problem:
    """The same answer for a missing object and for one of another organisation."""
    return Problem(404, "not-found", f"{what} not found", f"no {what.lower()} '{ident}'")


def validation_problem(errors: list[tuple[str, str]], title: str = "Invalid request") -> Problem:
    detail = "; ".join(f"{f}: {m}" if f else m for f, m in errors)
    return Problem(422, "validation-error", title, detail, [{"field": f, "message": m} for f, m in errors])


def _path(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def problem_response(p: Problem) -> JSONResponse:
    return JSONResponse(p.document(), status_code=p.status, media_type=PROBLEM_JSON, headers=p.headers)


def install(app: FastAPI) -> None:
    """Register the handlers that turn every error into a problem document."""

    @app.exception_handler(Problem)
    async def _problem(_: Request, exc: Problem) -> JSONResponse:
        return problem_response(exc)

    @app.exception_handler(RequestValidationError)
    async def _validation(_: Request, exc: RequestValidationError) -> JSONResponse:
        errors = []
        for e in exc.errors():
            if e.get("type") == "json_invalid":  # its loc is ("body", character offset): no field path
                reason = (e.get("ctx") or {}).get("error", "")
                errors.append(("", f"the body is not valid JSON{f': {reason}' if reason else ''}"))
                continue
            loc = tuple(x for x in e.get("loc", ()) if x not in ("body", "query", "path", "header"))
            errors.append((_path(loc), str(e.get("msg", "invalid"))))
        return problem_response(validation_problem(errors))

    @app.exception_handler(Exception)
    async def _unexpected(_: Request, exc: Exception) -> JSONResponse:
        log.error("unhandled error", exc_info=exc)
        return problem_response(
            Problem(500, "internal-error", "Internal error", "the server failed; the error was logged")
        )

    @app.exception_handler(StarletteHTTPException)
    async def _http(_: Request, exc: StarletteHTTPException) -> JSONResponse:
        kind = {401: "unauthorized", 404: "not-found", 405: "method-not-allowed"}.get(
            exc.status_code, "http-error"
        )
        return problem_response(
            Problem(
                exc.status_code, kind, str(exc.detail), str(exc.detail), headers=getattr(exc, "headers", None)
            )
        )
