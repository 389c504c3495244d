"""FastAPI dependencies: settings, a database session per request, the caller's organisation."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, Request
from sqlalchemy.orm import Session

from app import keys
from app.models import Organisation
from app.problems import Problem
from app.settings import Settings
from app.storage import LocalStorage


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


def current_org(request: Request, session: Annotated[Session, Depends(get_session)]) -> Organisation:
    """The organisation of the ``Authorization: Bearer <key>`` header; 401 otherwise."""
    header = request.headers.get("authorization", "")
    scheme, _, token = header.partition(" ")
    challenge = {"WWW-Authenticate": 'Bearer realm="vbi"'}
    if scheme.lower() != "bearer" or not token.strip():
        raise Problem(
            401,
            "unauthorized",
            "API key required",
            "send 'Authorization: Bearer <api key>'",
            headers=challenge,
        )
    org = keys.authenticate(session, token.strip())
    if org is None:
        raise Problem(
            401, "unauthorized", "Invalid API key", "the API key is unknown or revoked", headers=challenge
        )
    session.commit()  # authenticate may record last_used_at
    return org


SessionDep = Annotated[Session, Depends(get_session)]
OrgDep = Annotated[Organisation, Depends(current_org)]
SettingsDep = Annotated[Settings, Depends(get_settings_dep)]
StorageDep = Annotated[LocalStorage, Depends(get_storage)]
