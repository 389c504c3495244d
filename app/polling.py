"""The route clients poll, ``GET /api/v1/jobs/{id}``: its view of a job, and a fast path in front of FastAPI.

:func:`job_view` is the job's JSON and ``ETag`` as the database has them now (one Core query, built
once). :class:`PollingFastPath` is an ASGI layer that answers that one route itself when the answer is a
success (200, or 304 for a matching ``If-None-Match``) and the caller's key is already remembered
(:mod:`app.authcache`); every other request, and every error (no key, unknown key, unknown job), falls
through to the FastAPI route, which stays the reference and answers with problem+json. The layer skips
FastAPI's routing and dependency resolution, about half of a request's cost (bench/api.py).
"""

from __future__ import annotations

import re
from typing import Any

from sqlalchemy import Engine
from starlette.concurrency import run_in_threadpool
from starlette.types import ASGIApp, Receive, Scope, Send

from app import keys
from app import repositories as repo
from app.authcache import AuthCache
from app.schemas import JobOut

_JOB_PATH = re.compile(r"/api/v1/jobs/([0-9a-f]{32})")


def etag_of(job_id: str, revision: int) -> str:
    """The weak ``ETag`` of a job at ``revision`` (bumped by every change of the row)."""
    return f'W/"{job_id}.{revision}"'


def job_view(engine: Engine, org_id: str, job_id: str) -> tuple[str, bytes] | None:
    """``(ETag, JSON body)`` of the organisation's job as it is in the database now, or None."""
    with engine.connect() as conn:
        row = repo.job_row(conn, org_id, job_id)
    if row is None:
        return None
    return etag_of(row["id"], row["revision"]), JobOut.model_validate(dict(row)).model_dump_json().encode()


async def job_view_async(engine: Engine, inline: bool, org_id: str, job_id: str) -> tuple[str, bytes] | None:
    """:func:`job_view` on the event loop when ``inline`` (SQLite: a local primary-key read of ~0.1 ms,
    cheaper than a thread-pool hop and never blocked by a writer in WAL mode), else in the thread pool
    (a network database)."""
    if inline:
        return job_view(engine, org_id, job_id)
    return await run_in_threadpool(job_view, engine, org_id, job_id)


def not_modified(tag: str, if_none_match: str) -> bool:
    """Whether an ``If-None-Match`` header value matches ``tag`` (RFC 9110 weak comparison)."""
    inm = if_none_match.strip()
    if inm == "*":
        return True
    return any(t.strip().removeprefix("W/") == tag.removeprefix("W/") for t in inm.split(",") if t.strip())


class PollingFastPath:
    """ASGI middleware answering successful ``GET /api/v1/jobs/{id}`` for remembered keys (module doc)."""

    def __init__(self, app: ASGIApp, state: Any) -> None:
        self.app = app
        self.state = state

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and scope["method"] == "GET" and not scope.get("query_string"):
            match = _JOB_PATH.fullmatch(scope["path"])
            if match is not None and await self._answer(scope, match.group(1), send):
                return
        await self.app(scope, receive, send)

    async def _answer(self, scope: Scope, job_id: str, send: Send) -> bool:
        auth = inm = None
        for name, value in scope["headers"]:
            if name == b"authorization" and auth is None:
                auth = value
            elif name == b"if-none-match" and inm is None:
                inm = value
        if auth is None or len(auth) > keys.MAX_KEY_LENGTH + 16:
            return False
        scheme, _, token = auth.decode("latin-1").partition(" ")
        token = token.strip()
        if scheme.lower() != "bearer" or not token:
            return False
        cache: AuthCache = self.state.auth_cache
        caller = cache.get(keys.hash_api_key(token))
        if caller is None:
            return False
        view = await job_view_async(self.state.engine, self.state.inline_reads, caller.id, job_id)
        if view is None:
            return False
        tag, body = view
        headers = [(b"etag", tag.encode())]
        if inm is not None and not_modified(tag, inm.decode("latin-1")):
            await send({"type": "http.response.start", "status": 304, "headers": headers})
            await send({"type": "http.response.body", "body": b""})
            return True
        headers += [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]
        await send({"type": "http.response.start", "status": 200, "headers": headers})
        await send({"type": "http.response.body", "body": body})
        return True
