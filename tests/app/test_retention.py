"""Retention (app.retention.purge_expired) on both databases: raw clips go when their time is up, results
stay, nothing is purged while a job of the clip is queued or running, and a purge interrupted between
deleting the file and marking the row is completed by the next one."""

from __future__ import annotations

from datetime import timedelta
from pathlib import Path

from sqlalchemy.orm import Session, sessionmaker

from app import repositories as repo
from app.db import session_scope
from app.models import Video, utcnow
from app.retention import purge_expired
from app.storage import LocalStorage


def test_purge_after_the_last_job(db: sessionmaker[Session], tmp_path: Path) -> None:
    from tests.app.conftest import Factory

    storage = LocalStorage(tmp_path)
    now = utcnow()
    with session_scope(db) as s:
        f = Factory(s)
        org = f.org()
        old, fresh, busy, never = (f.video(org) for _ in range(4))
        named = {"old": old, "fresh": fresh, "busy": busy, "never": never}
        ids = {n: v.id for n, v in named.items()}
        keys_ = {n: v.storage_key for n, v in named.items()}
        for name in ("old", "fresh", "busy"):
            job, _ = repo.create_job(s, org.id, ids[name], {"bridge_points": []})
            assert repo.claim(s, job.id)
            if name != "busy":
                assert repo.finish(s, job.id, "succeeded")
        for name, v in (("old", old), ("fresh", fresh), ("never", never)):
            when = {"old": now - timedelta(days=31), "fresh": now - timedelta(days=29)}.get(name)
            if when is not None:
                v.last_job_finished_at = when
            else:
                v.created_at = now - timedelta(days=40)  # uploaded 40 days ago, never analysed
        busy.created_at = now - timedelta(days=40)
        busy.last_job_finished_at = now - timedelta(days=40)  # an earlier job; one is running now
    for key in keys_.values():
        storage.put_bytes(key, b"raw clip bytes")

    purged = purge_expired(db, storage, 30, now=now)

    assert sorted(p.video_id for p in purged) == sorted([ids["old"], ids["never"]])
    assert all(p.size_bytes == 1234 and p.deleted_at == now for p in purged)
    for name, gone in (("old", True), ("never", True), ("fresh", False), ("busy", False)):
        assert storage.exists(keys_[name]) is not gone, name
        with db() as s:
            assert (s.get(Video, ids[name]).raw_deleted_at is not None) is gone, name
    assert purge_expired(db, storage, 30, now=now) == []  # nothing twice
    # retention 0 for one video: the fresh one goes, the busy one still waits for its job
    assert [p.video_id for p in purge_expired(db, storage, 0, video_id=ids["fresh"])] == [ids["fresh"]]
    assert purge_expired(db, storage, 0, video_id=ids["busy"]) == []
    assert storage.exists(keys_["busy"])


def test_an_interrupted_purge_is_completed(db: sessionmaker[Session], tmp_path: Path) -> None:
    """The file was deleted but the row not marked (a crash in between): the next purge marks it."""
    from tests.app.conftest import Factory

    storage = LocalStorage(tmp_path)
    with session_scope(db) as s:
        f = Factory(s)
        v = f.video(f.org())
        v.created_at = utcnow() - timedelta(days=2)
        vid = v.id
    assert not storage.exists(v.storage_key)  # the file is already gone
    (p,) = purge_expired(db, storage, 1)
    assert p.video_id == vid
    with db() as s:
        assert s.get(Video, vid).raw_deleted_at is not None
