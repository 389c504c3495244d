"""Dashboard sign-in sessions: an API key exchanged once for an HttpOnly cookie.

``POST /api/v1/session`` checks an API key and opens a session: a random token (256 bits) goes to the
browser in the cookie :data:`SESSION_COOKIE` (``HttpOnly; SameSite=Strict; Path=/``, ``Secure`` over
HTTPS), and only its SHA-256 is stored (:class:`app.models.WebSession`) with the organisation, the key it
was opened with and the expiry (:data:`SESSION_TTL`). The key itself is never stored by the browser: not
in a cookie, a URL or local storage.

CSRF defence (double submit, bound to the session): each session also has a random CSRF token, sent in
the cookie :data:`CSRF_COOKIE` that the page's own script can read (not HttpOnly), and whose SHA-256 is
stored with the session. A cookie-authenticated request that changes state (POST, PUT, PATCH, DELETE) must
repeat it in the header :data:`CSRF_HEADER`; another site can neither read the cookie nor set a custom
header on a cross-origin request without a CORS preflight (which this API never grants), and
``SameSite=Strict`` keeps the session cookie off cross-site requests in the first place. Signing in
(no session yet) needs the header too, with any value, so that no other site can sign a browser into
its own organisation. Requests with ``Authorization: Bearer`` carry no cookie credentials and need no
CSRF token.

A session ends at its expiry, on sign-out, or when the API key it was opened with is revoked. The
functions take a Session and never commit: the caller's transaction does.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
from dataclasses import dataclass
from datetime import datetime, timedelta

from sqlalchemy import delete, select
from sqlalchemy.orm import Session

from app.models import ApiKey, WebSession, utcnow

__all__ = [
    "CSRF_COOKIE",
    "CSRF_HEADER",
    "SESSION_COOKIE",
    "SESSION_TTL",
    "NewSession",
    "SessionCaller",
    "end_session",
    "find_session",
    "open_session",
]

SESSION_COOKIE = "vbi_session"
CSRF_COOKIE = "vbi_csrf"
CSRF_HEADER = "X-VBI-CSRF"
SESSION_TTL = timedelta(hours=12)
MAX_TOKEN_LENGTH = 128  # longer cookie values are refused unhashed


def _sha256(token: str) -> str:
    return hashlib.sha256(token.encode("utf-8")).hexdigest()


@dataclass(frozen=True, slots=True)
class NewSession:
    """A session just opened: the two tokens to hand to the browser (shown once), and its expiry."""

    token: str
    csrf_token: str
    expires_at: datetime


@dataclass(frozen=True, slots=True)
class SessionCaller:
    """The session a cookie names: its organisation, key, CSRF token hash and expiry."""

    session_id: str
    org_id: str
    key_id: str
    csrf_hash: str
    expires_at: datetime

    def csrf_ok(self, header_value: str | None) -> bool:
        """Whether ``header_value`` is this session's CSRF token (constant-time)."""
        if not header_value or len(header_value) > MAX_TOKEN_LENGTH:
            return False
        return hmac.compare_digest(_sha256(header_value), self.csrf_hash)


def open_session(
    session: Session, org_id: str, key_id: str, *, now: datetime | None = None, ttl: timedelta = SESSION_TTL
) -> NewSession:
    """A new session of the organisation ``org_id`` opened with the key ``key_id``; expired sessions of
    every organisation are removed on the way."""
    now = now or utcnow()
    session.execute(delete(WebSession).where(WebSession.expires_at < now))
    token, csrf = secrets.token_urlsafe(32), secrets.token_urlsafe(24)
    row = WebSession(
        org_id=org_id,
        key_id=key_id,
        token_hash=_sha256(token),
        csrf_hash=_sha256(csrf),
        created_at=now,
        expires_at=now + ttl,
    )
    session.add(row)
    session.flush()
    return NewSession(token, csrf, row.expires_at)


def find_session(session: Session, token: str, *, now: datetime | None = None) -> SessionCaller | None:
    """The live session of the cookie value ``token``: None when unknown, expired, or opened with a key
    that was revoked since."""
    if not token or len(token) > MAX_TOKEN_LENGTH:
        return None
    now = now or utcnow()
    stmt = (
        select(
            WebSession.id, WebSession.org_id, WebSession.key_id, WebSession.csrf_hash, WebSession.expires_at
        )
        .join(ApiKey, ApiKey.id == WebSession.key_id)
        .where(
            WebSession.token_hash == _sha256(token),
            WebSession.expires_at > now,
            ApiKey.revoked_at.is_(None),
        )
    )
    row = session.execute(stmt).first()
    return None if row is None else SessionCaller(*row)


def end_session(session: Session, session_id: str) -> bool:
    """Delete the session ``session_id`` (sign-out); False if there was none."""
    return session.execute(delete(WebSession).where(WebSession.id == session_id)).rowcount == 1
