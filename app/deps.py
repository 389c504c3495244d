"""FastAPI dependencies: settings, a database session per request, the caller's organisation."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, Request
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool

from app import keys
from app.authcache import Caller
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


def _authenticate_in_db(request: Request, token: str) -> Caller | None:
    with request.app.state.sessionmaker() as session:
        ids = keys.authenticate_ids(session, token)
        session.commit()  # authenticate_ids may record last_used_at
    return None if ids is None else Caller(*ids)


async def current_org(request: Request) -> Caller:
    """The organisation of the ``Authorization: Bearer <key>`` header; 401 otherwise.

    Async, with its own short session, so that a remembered key (:mod:`app.authcache`) costs no
    thread-pool hop and no query."""
    header = request.headers.get("authorization", "")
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
        caller = await run_in_threadpool(_authenticate_in_db, request, token)
        if caller is None:
            raise _unauthorized("Invalid API key", "the API key is unknown or revoked")
        cache.put(digest, caller)
    return caller


SessionDep = Annotated[Session, Depends(get_session)]
OrgDep = Annotated[Caller, Depends(current_org)]
SettingsDep = Annotated[Settings, Depends(get_settings_dep)]
StorageDep = Annotated[LocalStorage, Depends(get_storage)]
