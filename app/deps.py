"""FastAPI dependencies: settings, a database session per request, the caller's organisation."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, Request
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool

from app import keys, sessions
from app.authcache import Caller, caller_of_key
from app.problems import Problem
from app.settings import Settings
from app.storage import LocalStorage

_CHALLENGE = {"WWW-Authenticate": 'Bearer realm="vbi"'}


def get_settings_dep(request: Request) -> Settings:
    return request.app.state.settings


def get_storage(request: Request) -> LocalStorage:
    return request.app.state.storage


def get_session(request: Request) -> Iterator[Session]:
    """One session per request: committed by the route (explicitly), rolled back on any error."""
    session = request.app.state.sessionmaker()
    try:
        yield session
    except Exception:
        session.rollback()
        raise
    finally:
        session.close()


def _unauthorized(title: str, detail: str) -> Problem:
    return Problem(401, "unauthorized", title, detail, headers=_CHALLENGE)


_UNSAFE_METHODS = frozenset({"POST", "PUT", "PATCH", "DELETE"})


def _session_in_db(request: Request, token: str) -> sessions.SessionCaller | None:
    with request.app.state.sessionmaker() as session:
        return sessions.find_session(session, token)


async def _session_caller(request: Request, token: str) -> Caller:
    """The organisation of the dashboard's session cookie (:mod:`app.sessions`); 401 for a session that
    is unknown or over, 403 for a state-changing request without the session's CSRF token."""
    found = await run_in_threadpool(_session_in_db, request, token)
    if found is None:
        raise _unauthorized("Session expired", "the session is over: sign in again")
    if request.method in _UNSAFE_METHODS and not found.csrf_ok(request.headers.get(sessions.CSRF_HEADER)):
        detail = f"send the session's CSRF token in {sessions.CSRF_HEADER}"
        raise Problem(403, "csrf-failed", "CSRF check failed", detail)
    request.state.web_session = found
    return Caller(found.org_id, found.key_id)


async def current_org(request: Request) -> Caller:
    """The organisation of the ``Authorization: Bearer <key>`` header, else of the dashboard's session
    cookie (state-changing requests with the cookie need its CSRF token, :mod:`app.sessions`); 401
    otherwise.

    Async, with its own short session, so that a remembered key (:mod:`app.authcache`) costs no
    thread-pool hop and no query."""
    header = request.headers.get("authorization", "")
    cookie = request.cookies.get(sessions.SESSION_COOKIE)
    if not header and cookie:
        return await _session_caller(request, cookie)
    scheme, _, token = header.partition(" ")
    token = token.strip()
    if scheme.lower() != "bearer" or not token:
        raise _unauthorized("API key required", "send 'Authorization: Bearer <api key>'")
    if len(token) > keys.MAX_KEY_LENGTH:
        raise _unauthorized("Invalid API key", "the API key is unknown or revoked")
    cache = request.app.state.auth_cache
    digest = keys.hash_api_key(token)
    caller = cache.get(digest)
    if caller is None:
        caller = await run_in_threadpool(caller_of_key, request.app.state.sessionmaker, token)
        if caller is None:
            raise _unauthorized("Invalid API key", "the API key is unknown or revoked")
        cache.put(digest, caller)
    return caller


SessionDep = Annotated[Session, Depends(get_session)]
OrgDep = Annotated[Caller, Depends(current_org)]
SettingsDep = Annotated[Settings, Depends(get_settings_dep)]
StorageDep = Annotated[LocalStorage, Depends(get_storage)]
