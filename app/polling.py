"""The route clients poll, ``GET /api/v1/jobs/{id}``: its view of a job, and a fast path in front of FastAPI.

:func:`job_view` is the job's JSON and ``ETag`` as the database has them now (one Core query, built
once). :class:`PollingFastPath` is an ASGI layer that answers that one route itself when the answer is a
success (200, or 304 for a matching ``If-None-Match``) and the caller's key authenticates; every other
request, and every error (no key, unknown key, unknown job), falls through to the FastAPI route, which
stays the reference and answers with problem+json. The layer skips FastAPI's routing and dependency
resolution. What it does per request (bench/api.py, ``GET`` at 100 clients):

- **The key**: remembered for ``VBI_AUTH_CACHE_S`` (:mod:`app.authcache`). When the entry expires, the
  concurrent requests of that key wait for *one* database look-up (single flight) instead of each
  falling through to FastAPI's route: the herd of ~100 route calls every 5 s was the p99 (153–183 ms
  against 32–38 ms without expiry).
- **The job** (SQLite): the row's ``revision`` (bumped by every change of the row) is read through a
  dedicated read-only ``sqlite3`` connection of this process, a ~10 µs primary-key read; the JSON body
  and ``ETag`` are rebuilt (:func:`job_view`) only when the revision differs from the one this process
  last served, so an answer is never staler than the database. Other databases: :func:`job_view` in the
  thread pool.
"""

from __future__ import annotations

import asyncio
import re
import sqlite3
import threading
from collections import OrderedDict
from pathlib import Path
from typing import Any

from sqlalchemy import Engine
from starlette.concurrency import run_in_threadpool
from starlette.types import ASGIApp, Receive, Scope, Send

from app import keys
from app import repositories as repo
from app.authcache import AuthCache, Caller, caller_of_key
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


class SqliteRevisions:
    """``revision`` of a job row through one read-only ``sqlite3`` connection of this process (autocommit:
    every read sees the last committed row; WAL mode, so a writer never blocks it). Event-loop use only."""

    _SQL = "SELECT revision FROM jobs WHERE id = ? AND org_id = ?"

    def __init__(self, engine: Engine) -> None:
        path = engine.url.database
        if not path or path == ":memory:":
            raise ValueError("a file-backed SQLite database is needed")
        uri = Path(path).resolve().as_uri() + "?mode=ro"  # percent-encoded: any character in the path
        self._conn = sqlite3.connect(uri, uri=True, isolation_level=None, check_same_thread=False)
        self._conn.execute("PRAGMA query_only = 1")

    def revision(self, org_id: str, job_id: str) -> int | None:
        row = self._conn.execute(self._SQL, (job_id, org_id)).fetchone()
        return None if row is None else int(row[0])

    def close(self) -> None:
        self._conn.close()


class JobViews:
    """The job views this process served last: job id → (org id, revision, ETag, body), at most
    ``max_entries`` (least recently used dropped first). A view is reused only for the same organisation
    and the row's current revision."""

    def __init__(self, max_entries: int = 10_000) -> None:
        self.max_entries = max_entries
        self._views: OrderedDict[str, tuple[str, int, str, bytes]] = OrderedDict()

    def get(self, org_id: str, job_id: str, revision: int) -> tuple[str, bytes] | None:
        v = self._views.get(job_id)
        if v is None or v[0] != org_id or v[1] != revision:
            return None
        self._views.move_to_end(job_id)
        return v[2], v[3]

    def put(self, org_id: str, job_id: str, tag: str, body: bytes) -> None:
        revision = int(tag.rsplit(".", 1)[1].rstrip('"'))
        self._views[job_id] = (org_id, revision, tag, body)
        self._views.move_to_end(job_id)
        while len(self._views) > self.max_entries:
            self._views.popitem(last=False)


def not_modified(tag: str, if_none_match: str) -> bool:
    """Whether an ``If-None-Match`` header value matches ``tag`` (RFC 9110 weak comparison)."""
    inm = if_none_match.strip()
    if inm == "*":
        return True
    return any(t.strip().removeprefix("W/") == tag.removeprefix("W/") for t in inm.split(",") if t.strip())


class PollingFastPath:
    """ASGI middleware answering successful ``GET /api/v1/jobs/{id}`` (module docstring)."""

    def __init__(self, app: ASGIApp, state: Any) -> None:
        self.app = app
        self.state = state
        self._views = JobViews()
        self._revisions: SqliteRevisions | None = None
        self._revisions_failed = False
        self._revisions_lock = threading.Lock()
        self._auth_in_flight: dict[str, asyncio.Future[Caller | None]] = {}
        """Key digest → its look-up in progress."""

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and scope["method"] == "GET" and not scope.get("query_string"):
            match = _JOB_PATH.fullmatch(scope["path"])
            if match is not None and await self._answer(scope, match.group(1), send):
                return
        await self.app(scope, receive, send)

    async def _caller(self, token: str) -> Caller | None:
        """The key's caller: remembered, else looked up once for all concurrent requests of the key (the
        look-up is a task of its own, so a request that goes away does not take it from the others)."""
        cache: AuthCache = self.state.auth_cache
        digest = keys.hash_api_key(token)
        caller = cache.get(digest)
        if caller is not None or cache.ttl_s <= 0:
            return caller
        task = self._auth_in_flight.get(digest)
        if task is None:
            task = asyncio.ensure_future(self._look_up(digest, token))
            self._auth_in_flight[digest] = task
            task.add_done_callback(lambda t, d=digest: self._look_up_done(d, t))
        return await asyncio.shield(task)

    async def _look_up(self, digest: str, token: str) -> Caller | None:
        caller = await run_in_threadpool(caller_of_key, self.state.sessionmaker, token)
        if caller is not None:
            self.state.auth_cache.put(digest, caller)
        return caller

    def _look_up_done(self, digest: str, task: asyncio.Future[Caller | None]) -> None:
        self._auth_in_flight.pop(digest, None)
        if not task.cancelled():
            task.exception()  # retrieved here: every waiter falls through to the route, which reports it

    def _sqlite_revisions(self) -> SqliteRevisions | None:
        """This process's revision reader; None where it cannot be opened (an in-memory database)."""
        if self._revisions is None and not self._revisions_failed:
            with self._revisions_lock:
                if self._revisions is None and not self._revisions_failed:
                    try:
                        self._revisions = SqliteRevisions(self.state.engine)
                        self.state.job_revisions = self._revisions  # closed by the app's lifespan
                    except (ValueError, sqlite3.Error):
                        self._revisions_failed = True
        return self._revisions

    async def _view(self, org_id: str, job_id: str) -> tuple[str, bytes] | None:
        engine = self.state.engine
        if not self.state.inline_reads:
            return await run_in_threadpool(job_view, engine, org_id, job_id)
        reader = self._sqlite_revisions()
        if reader is None:
            return job_view(engine, org_id, job_id)
        revision = reader.revision(org_id, job_id)
        if revision is None:
            return None
        view = self._views.get(org_id, job_id, revision)
        if view is None:
            view = job_view(engine, org_id, job_id)
            if view is not None:
                self._views.put(org_id, job_id, *view)
        return view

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
        try:
            caller = await self._caller(token)
        except Exception:
            return False  # the route authenticates again and reports what failed
        if caller is None:
            return False
        view = await self._view(caller.id, job_id)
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
