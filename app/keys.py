"""API keys: made here, stored only as SHA-256 hashes, checked in constant time.

A key is ``"vbi_"`` + 32 random bytes (``secrets.token_urlsafe(32)``, 43 characters). Its first 12
characters (:attr:`ApiKey.PREFIX_LENGTH`) are stored in clear to find the row; the hash of the whole key
is compared with :func:`hmac.compare_digest`. Why SHA-256 and not a password hash: see
:class:`app.models.ApiKey`.

The functions take a Session and never commit: the caller's transaction does.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
from datetime import datetime, timedelta

from sqlalchemy import or_, select, update
from sqlalchemy.orm import Session

from app.db import insert_ignoring_conflict
from app.models import ApiKey, Organisation, new_id, utcnow

__all__ = [
    "BOOTSTRAP_ORG",
    "MIN_KEY_LENGTH",
    "authenticate",
    "authenticate_ids",
    "create_key",
    "ensure_bootstrap_key",
    "ensure_organisation",
    "generate_api_key",
    "hash_api_key",
    "list_keys",
    "org_has_key",
    "revoke_key",
]

KEY_PREFIX = "vbi_"
BOOTSTRAP_ORG = "default"
MIN_KEY_LENGTH = 16  # a key set by hand (VBI_BOOTSTRAP_API_KEY) must be at least this long
MAX_KEY_LENGTH = 512  # longer bearer tokens are refused unhashed
LAST_USED_RESOLUTION = timedelta(minutes=1)


def generate_api_key() -> str:
    """A new key: ``"vbi_"`` + 32 random bytes, URL-safe base64 (47 characters in all)."""
    return KEY_PREFIX + secrets.token_urlsafe(32)


def hash_api_key(key: str) -> str:
    """SHA-256 of the key's UTF-8 bytes, as 64 hex digits."""
    return hashlib.sha256(key.encode("utf-8")).hexdigest()


def key_prefix(key: str) -> str:
    """The stored lookup prefix: the key's first 12 characters."""
    return key[: ApiKey.PREFIX_LENGTH]


def ensure_organisation(session: Session, name: str) -> Organisation:
    """The organisation called ``name``, created if there is none."""
    stmt = select(Organisation).where(Organisation.name == name)
    org = session.scalar(stmt)
    if org is None:  # concurrent callers: one inserts, all read the same row
        insert_ignoring_conflict(session, Organisation, {"id": new_id(), "name": name}, ["name"])
        org = session.scalar(stmt)
    assert org is not None
    return org


def _add_key(session: Session, org: Organisation, key: str, name: str) -> ApiKey:
    row = ApiKey(org_id=org.id, prefix=key_prefix(key), key_hash=hash_api_key(key), name=name)
    session.add(row)
    session.flush()
    return row


def create_key(session: Session, org_name: str, *, name: str = "") -> tuple[Organisation, str]:
    """A new key for the organisation ``org_name`` (created if needed): ``(organisation, plaintext)``.

    The plaintext is shown once; only its hash is stored.
    """
    org = ensure_organisation(session, org_name)
    key = generate_api_key()
    _add_key(session, org, key, name)
    return org, key


def ensure_bootstrap_key(session: Session, key: str) -> Organisation:
    """Make ``key`` a key of the organisation ``default`` (both created if needed); idempotent.

    A key that is already stored is left as it is (a revoked one stays revoked). Raises ValueError for a
    key shorter than :data:`MIN_KEY_LENGTH` characters, or one stored for another organisation.
    """
    key = key.strip()
    if len(key) < MIN_KEY_LENGTH:
        raise ValueError(f"the bootstrap API key must be at least {MIN_KEY_LENGTH} characters long")
    org = ensure_organisation(session, BOOTSTRAP_ORG)
    digest = hash_api_key(key)
    values = {"id": new_id(), "org_id": org.id, "prefix": key_prefix(key), "key_hash": digest}
    insert_ignoring_conflict(session, ApiKey, {**values, "name": "bootstrap"}, ["key_hash"])
    existing = session.scalar(select(ApiKey).where(ApiKey.key_hash == digest))
    if existing is None or existing.org_id != org.id:
        raise ValueError("the bootstrap API key is already a key of another organisation")
    return org


def authenticate(session: Session, key: str, *, now: datetime | None = None) -> Organisation | None:
    """The organisation of ``key``, or None for an unknown, malformed or revoked key (see
    :func:`authenticate_ids`)."""
    ids = authenticate_ids(session, key, now=now)
    return None if ids is None else session.get(Organisation, ids[0])


def authenticate_ids(session: Session, key: str, *, now: datetime | None = None) -> tuple[str, str] | None:
    """``(org_id, key_id)`` of ``key``, or None for an unknown, malformed or revoked key.

    Rows are found by prefix, then the full hashes compared in constant time. ``last_used_at`` is
    written at most once a minute per key (a conditional UPDATE, so concurrent requests do not all write).
    """
    if not isinstance(key, str) or len(key) < ApiKey.PREFIX_LENGTH or len(key) > MAX_KEY_LENGTH:
        return None
    digest = hash_api_key(key)
    stmt = select(ApiKey.id, ApiKey.org_id, ApiKey.key_hash, ApiKey.revoked_at, ApiKey.last_used_at).where(
        ApiKey.prefix == key_prefix(key)
    )
    match = None
    for row in session.execute(stmt).all():  # compare every candidate: the time tells not which matched
        if hmac.compare_digest(row.key_hash, digest) and row.revoked_at is None:
            match = row
    if match is None:
        return None
    now = now or utcnow()
    stale = now - LAST_USED_RESOLUTION
    if match.last_used_at is not None and match.last_used_at >= stale:
        # written less than a minute ago: no UPDATE at all. On SQLite even an UPDATE that changes no row
        # takes the database's write lock, and concurrent requests queue for it (bench/api.py: p99 halved).
        return match.org_id, match.id
    session.execute(
        update(ApiKey)
        .where(ApiKey.id == match.id, or_(ApiKey.last_used_at.is_(None), ApiKey.last_used_at < stale))
        .values(last_used_at=now)
        .execution_options(synchronize_session=False)
    )
    return match.org_id, match.id


def revoke_key(session: Session, org_id: str, key_id: str, *, now: datetime | None = None) -> bool:
    """Revoke the key ``key_id`` of the organisation ``org_id``; False if it has no such active key."""
    result = session.execute(
        update(ApiKey)
        .where(ApiKey.id == key_id, ApiKey.org_id == org_id, ApiKey.revoked_at.is_(None))
        .values(revoked_at=now or utcnow())
        .execution_options(synchronize_session=False)
    )
    return result.rowcount == 1


def list_keys(session: Session, org_id: str) -> list[ApiKey]:
    """The organisation's keys (active and revoked), oldest first."""
    return list(session.scalars(select(ApiKey).where(ApiKey.org_id == org_id).order_by(ApiKey.created_at)))


def org_has_key(session: Session, org_name: str) -> bool:
    """Whether the organisation ``org_name`` exists and has at least one key that is not revoked."""
    stmt = (
        select(ApiKey.id)
        .join(Organisation, Organisation.id == ApiKey.org_id)
        .where(Organisation.name == org_name, ApiKey.revoked_at.is_(None))
        .limit(1)
    )
    return session.scalar(stmt) is not None
