"""Every query of the service, in one place.

Functions take a Session and never commit: the caller's transaction (``app.db.session_scope``) does,
and the caller enqueues work only after that commit. Reads and writes for a client go through its
organisation: an id of another organisation behaves exactly like a missing one (None, or
:class:`NotFound`). The functions for the workers (:func:`claim`, :func:`update_progress`, ...) take
a bare job id.

Jobs change only through UPDATE statements that increment ``revision`` and set ``updated_at``; the
worker-side ones are conditional, so that concurrent workers, sweepers and cancels cannot undo each
other: :func:`claim` is one ``UPDATE ... WHERE status = 'queued'``, and only the caller whose UPDATE
changed the row wins. ``attempt`` (the job's ``attempts`` right after the caller's claim) fences a
worker's later writes: once the job was requeued and claimed again, the old worker's writes change
nothing and tell it to stop.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any, Generic, TypeVar

from sqlalchemy import (
    ColumnElement,
    Connection,
    RowMapping,
    Select,
    bindparam,
    delete,
    func,
    select,
    update,
)
from sqlalchemy.orm import Session

from app.db import insert_ignoring_conflict
from app.models import (
    JOB_KINDS,
    JOB_STATUSES,
    TERMINAL_STATUSES,
    CameraProfile,
    Comparison,
    Job,
    JobResult,
    Video,
    new_id,
    utcnow,
)

__all__ = [
    "DeletedVideo",
    "IdempotencyConflict",
    "NotFound",
    "Page",
    "VideoUnavailable",
    "claim",
    "create_camera_profile",
    "create_comparison",
    "create_job",
    "create_video",
    "delete_camera_profile",
    "delete_video",
    "finish",
    "get_camera_profile",
    "get_comparison",
    "get_comparison_aligned",
    "get_job",
    "get_result",
    "get_result_file",
    "get_video",
    "is_cancel_requested",
    "job_for_worker",
    "list_camera_profiles",
    "list_comparisons",
    "list_jobs",
    "list_videos",
    "mark_raw_deleted",
    "problem",
    "request_cancel",
    "request_hash",
    "requeue_candidates",
    "retention_candidates",
    "store_result",
    "store_result_dir",
    "update_progress",
]

T = TypeVar("T")
MAX_PAGE = 1000
WORKER_LOST = "worker-lost"


class NotFound(LookupError):
    """No such object for this organisation (missing, or another organisation's)."""

    def __init__(self, kind: str, object_id: str):
        self.kind, self.object_id = kind, object_id
        super().__init__(f"no {kind} {object_id!r}")


class VideoUnavailable(Exception):
    """The video exists but its raw clip was removed by retention: no new job can run on it."""

    def __init__(self, video_id: str):
        self.video_id = video_id
        super().__init__(f"the clip of video {video_id!r} was deleted by retention; upload it again")


class IdempotencyConflict(Exception):
    """An ``Idempotency-Key`` reused with a different request body."""

    def __init__(self, key: str, job_id: str):
        self.key, self.job_id = key, job_id
        super().__init__(f"the Idempotency-Key {key!r} was already used with a different request")


@dataclass
class Page(Generic[T]):
    """One page of a list, with the total number of items over all pages."""

    items: list[T]
    total: int
    limit: int
    offset: int

    @property
    def next_offset(self) -> int | None:
        """The offset of the next page, None on the last one."""
        end = self.offset + len(self.items)
        return end if end < self.total else None


@dataclass
class DeletedVideo:
    """What :func:`delete_video` removed from the database; its stored files are the caller's to
    delete after the commit (``storage.delete(storage_key)``, ``storage.delete_prefix(job_prefix(...))``)."""

    id: str
    org_id: str
    storage_key: str
    job_ids: list[str] = field(default_factory=list)


PROBLEM_TYPE_BASE = "https://vbi.vision/problems/"
"""Problem ``type``s are URIs under this base, for the API's errors and the jobs' alike."""


def problem(type_: str, title: str, detail: str, status: int = 500, **extra: Any) -> dict[str, Any]:
    """An RFC 9457 problem object (a job's ``error``); ``type_`` is the name under the base URI."""
    return {"type": PROBLEM_TYPE_BASE + type_, "title": title, "status": status, "detail": detail, **extra}


def _page(session: Session, stmt: Select[Any], limit: int, offset: int) -> Page[Any]:
    limit = max(1, min(int(limit), MAX_PAGE))
    offset = max(0, int(offset))
    total = session.scalar(select(func.count()).select_from(stmt.order_by(None).subquery())) or 0
    items = list(session.scalars(stmt.limit(limit).offset(offset)))
    return Page(items=items, total=int(total), limit=limit, offset=offset)


# --- videos -------------------------------------------------------------------------------------------


def create_video(
    session: Session,
    org_id: str,
    *,
    storage_key: str,
    size_bytes: int,
    sha256: str,
    info: Any,
    filename: str = "",
    video_id: str | None = None,
) -> Video:
    """A new video row. ``info``: the probe's :class:`pipeline.video.VideoInfo` (or anything with its
    attributes). ``filename`` is the client's, kept for display only (cut to 255 characters)."""
    video = Video(
        id=video_id or new_id(),
        org_id=org_id,
        filename=(filename or "")[:255],
        storage_key=storage_key,
        size_bytes=int(size_bytes),
        sha256=sha256,
        width=int(info.width),
        height=int(info.height),
        fps=float(info.fps),
        frames=int(info.frames),
        duration_s=float(info.duration_s),
        codec=str(info.codec)[:32],
        rotation=int(info.rotation),
    )
    session.add(video)
    session.flush()
    return video


def get_video(session: Session, org_id: str, video_id: str) -> Video | None:
    """The organisation's video ``video_id``, or None."""
    return session.scalar(select(Video).where(Video.id == video_id, Video.org_id == org_id))


def list_videos(session: Session, org_id: str, *, limit: int = 50, offset: int = 0) -> Page[Video]:
    """The organisation's videos, newest first."""
    stmt = select(Video).where(Video.org_id == org_id).order_by(Video.created_at.desc(), Video.id.desc())
    return _page(session, stmt, limit, offset)


def delete_video(session: Session, org_id: str, video_id: str) -> DeletedVideo | None:
    """Delete the organisation's video and (by cascade) its jobs and results; None if there is none.

    A running job's worker notices: its next :func:`update_progress` returns False.
    """
    video = get_video(session, org_id, video_id)
    if video is None:
        return None
    job_ids = list(session.scalars(select(Job.id).where(Job.video_id == video_id)))
    session.execute(
        delete(Comparison).where(Comparison.job_id.in_(select(Job.id).where(Job.video_id == video_id)))
    )
    session.execute(
        delete(JobResult).where(JobResult.job_id.in_(select(Job.id).where(Job.video_id == video_id)))
    )
    session.execute(delete(Job).where(Job.video_id == video_id))
    session.execute(delete(Video).where(Video.id == video_id, Video.org_id == org_id))
    session.expunge(video)
    return DeletedVideo(id=video.id, org_id=video.org_id, storage_key=video.storage_key, job_ids=job_ids)


def retention_candidates(
    session: Session, older_than: datetime, *, limit: int = 100, video_id: str | None = None
) -> list[Video]:
    """Videos whose raw clip is still stored, whose last job (or upload, with no job) finished before
    ``older_than``, and that have no queued or running job: their clip may be deleted. ``video_id``:
    that video only."""
    active = select(Job.id).where(Job.video_id == Video.id, Job.status.in_(("queued", "running")))
    last = func.coalesce(Video.last_job_finished_at, Video.created_at)
    stmt = select(Video).where(Video.raw_deleted_at.is_(None), last <= older_than, ~active.exists())
    if video_id is not None:
        stmt = stmt.where(Video.id == video_id)
    return list(session.scalars(stmt.order_by(last).limit(limit)))


def mark_raw_deleted(session: Session, video_id: str, *, now: datetime | None = None) -> bool:
    """Record that the video's raw clip was deleted; False if it is gone or was marked already."""
    result = session.execute(
        update(Video)
        .where(Video.id == video_id, Video.raw_deleted_at.is_(None))
        .values(raw_deleted_at=now or utcnow())
        .execution_options(synchronize_session=False)
    )
    return result.rowcount == 1


# --- jobs: the client's side ---------------------------------------------------------------------------


def request_hash(video_id: str, spec: Mapping[str, Any]) -> str:
    """SHA-256 of the job request ``{"video_id", "spec"}`` as canonical JSON (sorted keys, no spaces)."""
    doc = json.dumps({"video_id": video_id, "spec": spec}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(doc.encode("utf-8")).hexdigest()


def _by_idempotency_key(session: Session, org_id: str, key: str) -> Job | None:
    stmt = select(Job).where(Job.org_id == org_id, Job.idempotency_key == key)
    return session.scalar(stmt.execution_options(populate_existing=True))


def _replay(existing: Job, key: str, digest: str) -> tuple[Job, bool]:
    if existing.request_hash != digest:
        raise IdempotencyConflict(key, existing.id)
    return existing, False


def create_job(
    session: Session,
    org_id: str,
    video_id: str,
    spec: Mapping[str, Any],
    *,
    idempotency_key: str | None = None,
    body_hash: str | None = None,
    kind: str = "analyze",
) -> tuple[Job, bool]:
    """A new queued job of ``kind`` (:data:`app.models.JOB_KINDS`), or the job an earlier request with the
    same ``idempotency_key`` made: ``(job, created)``.

    Same key and same request (``body_hash``, default :func:`request_hash` of ``video_id`` and
    ``spec``) → the existing job, ``created`` False. Same key, other request →
    :class:`IdempotencyConflict`. Raises :class:`NotFound` for a video that is not the organisation's,
    :class:`VideoUnavailable` for one whose clip retention deleted. Concurrent requests with one key
    make one job.
    """
    if kind not in JOB_KINDS:
        raise ValueError(f"unknown job kind {kind!r} (one of {', '.join(JOB_KINDS)})")
    digest = body_hash or request_hash(video_id, spec)
    if idempotency_key is not None:
        existing = _by_idempotency_key(session, org_id, idempotency_key)
        if existing is not None:
            return _replay(existing, idempotency_key, digest)
    video = get_video(session, org_id, video_id)
    if video is None:
        raise NotFound("video", video_id)
    if video.raw_deleted_at is not None:
        raise VideoUnavailable(video_id)
    values: dict[str, Any] = {
        "id": new_id(),
        "org_id": org_id,
        "video_id": video_id,
        "spec": dict(spec),
        "kind": kind,
        "status": "queued",
        "idempotency_key": idempotency_key,
        "request_hash": digest,
    }
    if idempotency_key is None:
        job = Job(**values)
        session.add(job)
        session.flush()
        return job, True
    if not insert_ignoring_conflict(session, Job, values, ["org_id", "idempotency_key"]):
        existing = _by_idempotency_key(session, org_id, idempotency_key)
        assert existing is not None  # the row that won the conflict
        return _replay(existing, idempotency_key, digest)
    job = session.get(Job, values["id"])
    assert job is not None
    return job, True


def get_job(session: Session, org_id: str, job_id: str) -> Job | None:
    """The organisation's job ``job_id`` as it is in the database now, or None."""
    stmt = select(Job).where(Job.id == job_id, Job.org_id == org_id)
    return session.scalar(stmt.execution_options(populate_existing=True))


def job_row(conn: Connection, org_id: str, job_id: str) -> RowMapping | None:
    """The organisation's job ``job_id`` as a plain row (Core: no ORM identity map), or None.

    The polling route's query, built once: a fraction of the ORM lookup's cost (bench/api.py)."""
    return conn.execute(_JOB_ROW, {"job_id": job_id, "org_id": org_id}).mappings().one_or_none()


_JOB_ROW = select(*Job.__table__.c).where(Job.id == bindparam("job_id"), Job.org_id == bindparam("org_id"))


def list_jobs(
    session: Session,
    org_id: str,
    *,
    status: str | Sequence[str] | None = None,
    video_id: str | None = None,
    kind: str | None = None,
    limit: int = 50,
    offset: int = 0,
) -> Page[Job]:
    """The organisation's jobs, newest first, optionally only those of some statuses, one video or one
    kind."""
    stmt = select(Job).where(Job.org_id == org_id)
    if kind is not None:
        if kind not in JOB_KINDS:
            raise ValueError(f"unknown job kind {kind!r} (one of {', '.join(JOB_KINDS)})")
        stmt = stmt.where(Job.kind == kind)
    if status is not None:
        statuses = [status] if isinstance(status, str) else list(status)
        unknown = [s for s in statuses if s not in JOB_STATUSES]
        if unknown:
            raise ValueError(f"unknown job status {unknown[0]!r} (one of {', '.join(JOB_STATUSES)})")
        stmt = stmt.where(Job.status.in_(statuses))
    if video_id is not None:
        stmt = stmt.where(Job.video_id == video_id)
    stmt = stmt.order_by(Job.created_at.desc(), Job.id.desc()).execution_options(populate_existing=True)
    return _page(session, stmt, limit, offset)


def request_cancel(session: Session, org_id: str, job_id: str, *, now: datetime | None = None) -> Job | None:
    """Ask for the job to stop: a queued job is cancelled at once, a running one gets
    ``cancel_requested`` (its worker stops at its next check and finishes it ``cancelled``); a finished
    job is left as it is. Returns the job as it is now, or None if the organisation has no such job."""
    now = now or utcnow()
    bump = {"revision": Job.revision + 1, "updated_at": now}
    mine = (Job.id == job_id, Job.org_id == org_id)
    session.execute(
        update(Job)
        .where(*mine, Job.status == "queued")
        .values(status="cancelled", cancel_requested=True, finished_at=now, **bump)
        .execution_options(synchronize_session=False)
    )
    session.execute(
        update(Job)
        .where(*mine, Job.status == "running", Job.cancel_requested.is_(False))
        .values(cancel_requested=True, **bump)
        .execution_options(synchronize_session=False)
    )
    return get_job(session, org_id, job_id)


# --- jobs: the workers' side ---------------------------------------------------------------------------


def _worker_update(job_id: str, attempt: int | None, *conditions: ColumnElement[bool]) -> Any:
    stmt = update(Job).where(Job.id == job_id, *conditions)
    if attempt is not None:
        stmt = stmt.where(Job.attempts == attempt)
    return stmt.execution_options(synchronize_session=False)


def job_for_worker(session: Session, job_id: str) -> tuple[Job, Video] | None:
    """The job and its video (for the clip's storage key and the spec), or None if it was deleted."""
    stmt = (
        select(Job, Video)
        .join(Video, Video.id == Job.video_id)
        .where(Job.id == job_id)
        .execution_options(populate_existing=True)
    )
    row = session.execute(stmt).first()
    return None if row is None else (row[0], row[1])


def claim(
    session: Session, job_id: str, *, max_attempts: int | None = None, now: datetime | None = None
) -> bool:
    """Take the job for this worker: one conditional UPDATE ``queued → running`` that sets
    ``started_at``, increments ``attempts`` and ``revision``. True only for the caller whose UPDATE
    changed the row (one winner however many race); False for a job that is not queued (running
    elsewhere, finished, cancelled, deleted) or, with ``max_attempts``, was claimed that often already.

    Commit right after: the claim takes effect, for the others, at the commit.
    """
    now = now or utcnow()
    conditions = [Job.status == "queued"]
    if max_attempts is not None:
        conditions.append(Job.attempts < max_attempts)
    result = session.execute(
        _worker_update(job_id, None, *conditions).values(
            status="running",
            started_at=now,
            updated_at=now,
            stage=None,
            progress=0.0,
            error=None,
            attempts=Job.attempts + 1,
            revision=Job.revision + 1,
        )
    )
    return result.rowcount == 1


def update_progress(
    session: Session,
    job_id: str,
    stage: str | None,
    progress: float,
    *,
    attempt: int | None = None,
    now: datetime | None = None,
) -> bool:
    """Record a running job's stage and progress (0..1, clipped); also its heartbeat (``updated_at``).

    Returns False when the job is no longer this worker's to run (deleted, finished, requeued, or
    claimed again under another ``attempt``): the worker should stop. Throttle the calls (a few a second
    at most): each one is a write.
    """
    p = min(1.0, max(0.0, float(progress)))
    result = session.execute(
        _worker_update(job_id, attempt, Job.status == "running").values(
            stage=None if stage is None else str(stage)[:32],
            progress=p,
            updated_at=now or utcnow(),
            revision=Job.revision + 1,
        )
    )
    return result.rowcount == 1


def is_cancel_requested(session: Session, job_id: str) -> bool:
    """Whether the job should stop: cancel requested, or the job is gone or no longer running."""
    row = session.execute(select(Job.status, Job.cancel_requested).where(Job.id == job_id)).first()
    return row is None or row.cancel_requested or row.status != "running"


def finish(
    session: Session,
    job_id: str,
    status: str,
    error: Mapping[str, Any] | None = None,
    *,
    attempt: int | None = None,
    now: datetime | None = None,
) -> bool:
    """End a queued or running job as ``succeeded``, ``failed`` (with ``error``, a problem object) or
    ``cancelled``; the video's ``last_job_finished_at`` is set too. False (and no change) for a job that
    is gone, already finished, or (with ``attempt``) claimed again since."""
    if status not in TERMINAL_STATUSES:
        raise ValueError(
            f"finish() needs a final status ({', '.join(sorted(TERMINAL_STATUSES))}), not {status!r}"
        )
    now = now or utcnow()
    values: dict[str, Any] = {
        "status": status,
        "finished_at": now,
        "updated_at": now,
        "error": None if error is None else dict(error),
        "revision": Job.revision + 1,
    }
    if status == "succeeded":
        values.update(progress=1.0, stage="done")
    result = session.execute(
        _worker_update(job_id, attempt, Job.status.in_(("queued", "running"))).values(**values)
    )
    if result.rowcount != 1:
        return False
    session.execute(
        update(Video)
        .where(Video.id == select(Job.video_id).where(Job.id == job_id).scalar_subquery())
        .values(last_job_finished_at=now)
        .execution_options(synchronize_session=False)
    )
    return True


def requeue_candidates(
    session: Session,
    older_than: datetime,
    *,
    max_attempts: int,
    running_older_than: datetime | None = None,
    now: datetime | None = None,
) -> list[str]:
    """Find jobs whose message or worker was lost; return the ids to enqueue again.

    - ``queued`` jobs untouched since ``older_than`` (their broker message may be lost): returned, and
      their ``updated_at`` set to now, so that the next sweep waits another period.
    - ``running`` jobs whose heartbeat (``updated_at``) is older than ``running_older_than`` (default
      ``older_than``): their worker died. Fewer than ``max_attempts`` claims → back to ``queued`` and
      returned; ``max_attempts`` or more → ``failed`` with the problem ``worker-lost`` ("the clip stopped
      its worker N times"); a cancel was requested → ``cancelled``.

    A duplicate message is harmless: only one :func:`claim` wins.
    """
    now = now or utcnow()
    stale = running_older_than or older_than
    bump = {"revision": Job.revision + 1, "updated_at": now}
    ids: list[str] = []

    touched = session.execute(
        update(Job)
        .where(Job.status == "queued", Job.updated_at < older_than)
        .values(**bump)
        .returning(Job.id)
        .execution_options(synchronize_session=False)
    )
    ids += list(touched.scalars())

    dead = (Job.status == "running", Job.updated_at < stale)
    session.execute(
        update(Job)
        .where(*dead, Job.cancel_requested.is_(True))
        .values(status="cancelled", finished_at=now, **bump)
        .execution_options(synchronize_session=False)
    )
    requeued = session.execute(
        update(Job)
        .where(*dead, Job.attempts < max_attempts)
        .values(status="queued", stage=None, progress=0.0, started_at=None, **bump)
        .returning(Job.id)
        .execution_options(synchronize_session=False)
    )
    ids += list(requeued.scalars())

    for job_id, attempts in session.execute(select(Job.id, Job.attempts).where(*dead)).all():
        finish(
            session,
            job_id,
            "failed",
            problem(
                WORKER_LOST,
                "The analysis kept stopping its worker",
                f"the clip stopped its worker {attempts} times; it is not retried again",
                attempts=attempts,
            ),
            attempt=attempts,
            now=now,
        )
    return ids


# --- results -------------------------------------------------------------------------------------------


def store_result(
    session: Session, job_id: str, summary: Mapping[str, Any], files: Mapping[str, bytes | None]
) -> JobResult:
    """Store (or replace) the job's result: ``summary`` is ``result.json``, ``files`` maps the file
    names of CONTRACT §3 (``displacement.csv``, ``tracks_px.csv``, optional ``vehicle.csv`` and
    ``spectrogram.npz``) to their bytes. Store it in the transaction that finishes the job."""
    unknown = set(files) - set(JobResult.FILES)
    if unknown:
        raise KeyError(f"not result files: {', '.join(sorted(unknown))}")
    missing = [f for f in JobResult.REQUIRED_FILES if files.get(f) is None]
    if missing:
        raise ValueError(f"a result needs {', '.join(missing)}")
    row = session.get(JobResult, job_id)
    if row is None:
        row = JobResult(job_id=job_id)
        session.add(row)
    row.summary = dict(summary)
    for name in JobResult.FILES:
        row.set_file(name, files.get(name))
    session.flush()
    return row


def store_result_dir(session: Session, job_id: str, directory: str | Path) -> JobResult:
    """:func:`store_result` from the files ``pipeline.results.write_result`` wrote into ``directory``."""
    d = Path(directory)
    summary = json.loads((d / "result.json").read_text(encoding="utf-8"))
    files = {name: (d / name).read_bytes() for name in JobResult.FILES if (d / name).is_file()}
    return store_result(session, job_id, summary, files)


def get_result(session: Session, org_id: str, job_id: str) -> JobResult | None:
    """The result of the organisation's job (the summary loaded, the blobs only on access), or None."""
    stmt = (
        select(JobResult).join(Job, Job.id == JobResult.job_id).where(Job.id == job_id, Job.org_id == org_id)
    )
    return session.scalar(stmt)


def get_result_file(session: Session, org_id: str, job_id: str, filename: str) -> bytes | None:
    """One result file's bytes (decompressed), None if the job, its result or that file is absent.

    KeyError for a name that is not a result file."""
    column = getattr(JobResult, JobResult.column_for(filename))
    stmt = select(column).join(Job, Job.id == JobResult.job_id).where(Job.id == job_id, Job.org_id == org_id)
    blob = session.scalar(stmt)
    return None if blob is None else JobResult.decompress(blob)


# --- camera profiles -----------------------------------------------------------------------------------


def create_camera_profile(
    session: Session,
    org_id: str,
    *,
    name: str,
    camera: Mapping[str, Any],
    report: Mapping[str, Any],
    source_job_id: str | None = None,
    source_video_id: str | None = None,
) -> CameraProfile:
    """A new camera profile: ``camera`` is the spec's ``camera`` object, ``report`` the calibration's.
    Store it in the transaction that finishes its calibration job."""
    profile = CameraProfile(
        id=new_id(),
        org_id=org_id,
        name=(name or "")[:200],
        camera=dict(camera),
        report=dict(report),
        source_job_id=source_job_id,
        source_video_id=source_video_id,
    )
    session.add(profile)
    session.flush()
    return profile


def get_camera_profile(session: Session, org_id: str, profile_id: str) -> CameraProfile | None:
    """The organisation's camera profile ``profile_id``, or None."""
    stmt = select(CameraProfile).where(CameraProfile.id == profile_id, CameraProfile.org_id == org_id)
    return session.scalar(stmt)


def list_camera_profiles(
    session: Session, org_id: str, *, job_id: str | None = None, limit: int = 50, offset: int = 0
) -> Page[CameraProfile]:
    """The organisation's camera profiles, newest first; ``job_id``: only the one that job made."""
    stmt = select(CameraProfile).where(CameraProfile.org_id == org_id)
    if job_id is not None:
        stmt = stmt.where(CameraProfile.source_job_id == job_id)
    stmt = stmt.order_by(CameraProfile.created_at.desc(), CameraProfile.id.desc())
    return _page(session, stmt, limit, offset)


def delete_camera_profile(session: Session, org_id: str, profile_id: str) -> bool:
    """Delete the organisation's camera profile; False if there is none. Jobs that used it keep their
    copy of its ``camera`` object in their spec."""
    result = session.execute(
        delete(CameraProfile)
        .where(CameraProfile.id == profile_id, CameraProfile.org_id == org_id)
        .execution_options(synchronize_session=False)
    )
    return result.rowcount == 1


# --- comparisons ---------------------------------------------------------------------------------------


def create_comparison(
    session: Session,
    org_id: str,
    job_id: str,
    *,
    request: Mapping[str, Any],
    summary: Mapping[str, Any],
    aligned_csv: bytes | None = None,
) -> Comparison:
    """Store a comparison of the organisation's job with a sensor record; :class:`NotFound` when the job
    is not the organisation's (or is gone)."""
    if get_job(session, org_id, job_id) is None:
        raise NotFound("job", job_id)
    row = Comparison(
        id=new_id(),
        org_id=org_id,
        job_id=job_id,
        request=dict(request),
        summary=dict(summary),
        aligned_csv=None if aligned_csv is None else JobResult.compress(aligned_csv),
    )
    session.add(row)
    session.flush()
    return row


def list_comparisons(
    session: Session, org_id: str, job_id: str, *, limit: int = 50, offset: int = 0
) -> Page[Comparison]:
    """The comparisons of the organisation's job, newest first."""
    stmt = select(Comparison).where(Comparison.org_id == org_id, Comparison.job_id == job_id)
    return _page(session, stmt.order_by(Comparison.created_at.desc(), Comparison.id.desc()), limit, offset)


def get_comparison(session: Session, org_id: str, job_id: str, comparison_id: str) -> Comparison | None:
    """One comparison of the organisation's job, or None."""
    stmt = select(Comparison).where(
        Comparison.id == comparison_id, Comparison.job_id == job_id, Comparison.org_id == org_id
    )
    return session.scalar(stmt)


def get_comparison_aligned(session: Session, org_id: str, job_id: str, comparison_id: str) -> bytes | None:
    """The comparison's ``aligned.csv`` (decompressed), None when it has none or does not exist."""
    stmt = select(Comparison.aligned_csv).where(
        Comparison.id == comparison_id, Comparison.job_id == job_id, Comparison.org_id == org_id
    )
    blob = session.scalar(stmt)
    return None if blob is None else JobResult.decompress(blob)
