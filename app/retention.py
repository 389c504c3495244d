"""Privacy retention: raw uploads are deleted ``VBI_RETENTION_DAYS`` after their last job finished
(0: right after it); results, redacted previews and annotated videos are kept.

The clip's file is deleted first, then the row marked (``videos.raw_deleted_at``): a crash in between
leaves an unmarked row whose file is gone, which the next purge marks (deleting a missing file is a
no-op), never a marked row whose file is still there. A job created on the video in that instant fails
with a clear ``clip-deleted`` problem (the API refuses new jobs on marked videos). Every purge is
logged with the video, its organisation, the storage key, size and SHA-256 of what was deleted.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from datetime import datetime, timedelta

from sqlalchemy.orm import Session, sessionmaker

from app import repositories as repo
from app.db import session_scope
from app.models import utcnow
from app.storage import Storage

log = logging.getLogger("vbi.retention")


@dataclass(frozen=True)
class Purged:
    """One raw clip the retention policy deleted."""

    video_id: str
    org_id: str
    storage_key: str
    size_bytes: int
    sha256: str
    deleted_at: datetime


def purge_expired(
    sessions: sessionmaker[Session],
    storage: Storage,
    retention_days: int,
    *,
    video_id: str | None = None,
    now: datetime | None = None,
    batch: int = 100,
) -> list[Purged]:
    """Delete every raw clip whose retention ran out (``video_id``: that video's only, if it has); what
    was deleted."""
    now = now or utcnow()
    older_than = now - timedelta(days=retention_days)
    out: list[Purged] = []
    while True:
        with sessions() as s:
            due = repo.retention_candidates(s, older_than, limit=batch, video_id=video_id)
            rows = [(v.id, v.org_id, v.storage_key, v.size_bytes, v.sha256) for v in due]
        for vid, org, key, size, sha in rows:
            storage.delete(key)
            with session_scope(sessions) as s:
                if not repo.mark_raw_deleted(s, vid, now=now):
                    continue  # deleted (the whole video) or purged by another worker meanwhile
            item = Purged(vid, org, key, size, sha, now)
            out.append(item)
            log.info(
                "retention: deleted the raw clip of video %s (org %s): %s, %d bytes, sha256 %s",
                vid,
                org,
                key,
                size,
                sha,
            )
        if len(rows) < batch:
            return out
