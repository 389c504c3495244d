"""``/api/v1/session``: the dashboard's sign-in with an API key, who is signed in, sign-out.

An extension of CONTRACT §4 (README.md, "Dashboard sessions"); cookies and CSRF: :mod:`app.sessions`.
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Literal

from fastapi import APIRouter, Header, Request, Response
from pydantic import BaseModel, ConfigDict, Field
from sqlalchemy import select

from app import keys, sessions
from app.deps import OrgDep, SessionDep
from app.models import Organisation
from app.problems import Problem

router = APIRouter(prefix="/api/v1/session", tags=["session"])


class SignIn(BaseModel):
    """``POST /api/v1/session``: the API key to sign in with."""

    model_config = ConfigDict(extra="forbid")
    api_key: str = Field(min_length=1, max_length=keys.MAX_KEY_LENGTH)


class SessionOut(BaseModel):
    """Who is calling: the organisation, how (``cookie``: a dashboard session, ``bearer``: an API key)
    and, for a session, when it expires."""

    org_id: str
    org_name: str
    via: Literal["cookie", "bearer"]
    expires_at: datetime | None


def _org_name(session, org_id: str) -> str:
    return session.scalar(select(Organisation.name).where(Organisation.id == org_id)) or ""


def _json(out: SessionOut, status_code: int = 200) -> Response:
    return Response(
        out.model_dump_json(),
        status_code=status_code,
        media_type="application/json",
        headers={"Cache-Control": "no-store"},
    )


def _clear_cookies(response: Response, secure: bool) -> None:
    for name, http_only in ((sessions.SESSION_COOKIE, True), (sessions.CSRF_COOKIE, False)):
        response.delete_cookie(name, path="/", secure=secure, httponly=http_only, samesite="strict")


@router.post("", status_code=201, response_model=SessionOut)
def sign_in(
    body: SignIn,
    request: Request,
    session: SessionDep,
    x_vbi_csrf: Annotated[str | None, Header(max_length=256)] = None,
) -> Response:
    """Exchange an API key for a session cookie (HttpOnly, SameSite=Strict) and a CSRF cookie.

    Needs the header ``X-VBI-CSRF`` (any value: only a same-origin script can send it) so that no other
    site can sign a browser in; 401 for an unknown or revoked key."""
    if not x_vbi_csrf:
        raise Problem(403, "csrf-failed", "CSRF check failed", f"send the header {sessions.CSRF_HEADER}")
    ids = keys.authenticate_ids(session, body.api_key.strip())
    if ids is None:
        session.commit()
        raise Problem(401, "unauthorized", "Invalid API key", "the API key is unknown or revoked")
    org_id, key_id = ids
    old = request.cookies.get(sessions.SESSION_COOKIE)
    previous = sessions.find_session(session, old) if old else None
    if previous is not None:
        sessions.end_session(session, previous.session_id)
    new = sessions.open_session(session, org_id, key_id)
    out = SessionOut(
        org_id=org_id, org_name=_org_name(session, org_id), via="cookie", expires_at=new.expires_at
    )
    session.commit()
    response = _json(out, 201)
    secure = request.url.scheme == "https"
    max_age = int((new.expires_at - datetime.now(new.expires_at.tzinfo)).total_seconds())
    response.set_cookie(
        sessions.SESSION_COOKIE,
        new.token,
        max_age=max_age,
        path="/",
        secure=secure,
        httponly=True,
        samesite="strict",
    )
    response.set_cookie(
        sessions.CSRF_COOKIE,
        new.csrf_token,
        max_age=max_age,
        path="/",
        secure=secure,
        httponly=False,
        samesite="strict",
    )
    return response


@router.get("", response_model=SessionOut)
def who(request: Request, org: OrgDep, session: SessionDep) -> Response:
    """The caller's organisation, and its session when it signed in with the dashboard."""
    web: sessions.SessionCaller | None = getattr(request.state, "web_session", None)
    return _json(
        SessionOut(
            org_id=org.id,
            org_name=_org_name(session, org.id),
            via="cookie" if web is not None else "bearer",
            expires_at=None if web is None else web.expires_at,
        )
    )


@router.delete("", status_code=204)
def sign_out(request: Request, org: OrgDep, session: SessionDep) -> Response:
    """End the cookie's session (with its CSRF token) and clear both cookies; with a Bearer key there
    is no session and nothing changes."""
    web: sessions.SessionCaller | None = getattr(request.state, "web_session", None)
    if web is not None:
        sessions.end_session(session, web.session_id)
        session.commit()
    response = Response(status_code=204, headers={"Cache-Control": "no-store"})
    _clear_cookies(response, request.url.scheme == "https")
    return response
