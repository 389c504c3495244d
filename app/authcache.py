"""A short-lived, per-process memory of keys that authenticated: the hot path of polling clients.

A REST client polls ``GET /api/v1/jobs/{id}`` many times a second across many connections; looking its
key up in the database every time is most of the request's cost (bench/api.py). A key that
authenticated is remembered for ``ttl_s`` seconds (``VBI_AUTH_CACHE_S``, default 5; 0 turns this off).
What that costs: a key revoked by another process (``vbi keys revoke`` or another API process) still
works in this one for at most ``ttl_s``; a revocation made through this process forgets the key at once.
``last_used_at`` keeps its one-minute resolution (the cache lives shorter than that).
Only the SHA-256 digest of a key is held, never the key.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from sqlalchemy.orm import Session


@dataclass(frozen=True, slots=True)
class Caller:
    """Who sent the request: the organisation of the key (``id`` as in ``organisations.id``)."""

    id: str
    key_id: str


def caller_of_key(sessionmaker: Callable[[], Session], token: str) -> Caller | None:
    """The caller of the API key ``token`` from the database (recording its use), or None for an unknown,
    malformed or revoked key. Blocking: run it in the thread pool."""
    from app import keys

    with sessionmaker() as session:
        ids = keys.authenticate_ids(session, token)
        session.commit()  # authenticate_ids may record last_used_at
    return None if ids is None else Caller(*ids)


class AuthCache:
    """Key digest → :class:`Caller`, each entry for ``ttl_s`` seconds (monotonic clock), at most
    ``max_entries`` (the oldest dropped first)."""

    def __init__(self, ttl_s: float, max_entries: int = 10_000) -> None:
        self.ttl_s = float(ttl_s)
        self.max_entries = max_entries
        self._entries: dict[str, tuple[float, Caller]] = {}
        self._lock = threading.Lock()

    def get(self, digest: str) -> Caller | None:
        """The remembered caller of ``digest``, or None (unknown or expired)."""
        entry = self._entries.get(digest)
        if entry is None:
            return None
        if entry[0] < time.monotonic():
            with self._lock:
                self._entries.pop(digest, None)
            return None
        return entry[1]

    def put(self, digest: str, caller: Caller) -> None:
        if self.ttl_s <= 0:
            return
        with self._lock:
            if len(self._entries) >= self.max_entries:
                self._entries.pop(next(iter(self._entries)))
            self._entries[digest] = (time.monotonic() + self.ttl_s, caller)

    def clear(self) -> None:
        with self._lock:
            self._entries.clear()

    def forget_key(self, key_id: str) -> None:
        """Drop every entry of the key ``key_id`` (after it was revoked)."""
        with self._lock:
            for digest in [d for d, (_, c) in self._entries.items() if c.key_id == key_id]:
                del self._entries[digest]
