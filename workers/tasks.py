"""The workers' tasks: run one analysis job; find jobs whose message or worker was lost; purge expired
raw uploads.

``vbi.analyze(job_id)``: claim the row (one conditional UPDATE: only a queued job becomes running, so a
redelivered or duplicate message does nothing), run ``pipeline.analyze`` with progress written to the
row (throttled) and cancellation read from it (throttled), make the annotated MP4 (stage ``annotate``,
``VBI_ANNOTATE_VIDEO``) into the job's storage, store the result files in the database and finish the
row: succeeded, failed (with a problem object) or cancelled. With ``VBI_RETENTION_DAYS=0`` the clip is
purged as soon as its last job finished. A job of kind ``calibrate`` runs ``pipeline.calibration.calibrate``
on the clip instead (stage ``calibrate``; a helper thread keeps the row's heartbeat and finishes the job
``cancelled`` when asked, as the calibration takes no callbacks) and stores its camera profile in the
transaction that finishes the row; no annotated video, no purge. ``vbi.purge_raw`` (every
``retention_sweep_s``, from the beat): :func:`app.retention.purge_expired`.
"""

from __future__ import annotations

import logging
import tempfile
import time
from datetime import timedelta
from functools import lru_cache
from pathlib import Path
from typing import Any

from celery.exceptions import SoftTimeLimitExceeded

from app import repositories as repo
from app.db import make_engine, make_sessionmaker, session_scope
from app.frames import redactor
from app.models import utcnow
from app.queue import enqueue_analysis
from app.retention import purge_expired
from app.settings import get_settings
from app.storage import ANNOTATED_VIDEO, LocalStorage, job_key, video_key
from pipeline.analysis import analyze
from pipeline.annotate import overlay_from_result, write_annotated
from pipeline.calibration import calibrate
from pipeline.errors import Cancelled, InputError
from pipeline.results import Result, write_result
from workers.celery_app import ANALYZE_TASK, PURGE_TASK, REQUEUE_TASK, celery_app

log = logging.getLogger("vbi.worker")

CANCEL_POLL_EVERY_S = 0.5  # at most two cancellation reads a second


@lru_cache(maxsize=1)
def _db():
    s = get_settings()
    return make_sessionmaker(make_engine(s.database_url))


def _problem(type_: str, title: str, detail: str, status: int) -> dict[str, Any]:
    return repo.problem(type_, title, detail, status)


class _JobChannel:
    """Progress to the row (at most every ``VBI_PROGRESS_EVERY_S``, default 1 s) and cancellation from it
    (at most twice a second)."""

    def __init__(self, job_id: str, attempt: int):
        self.job_id, self.attempt = job_id, attempt
        self.every_s = get_settings().progress_every_s
        self._last_write = self._last_poll = 0.0
        self._lost = False

    def progress(self, stage: str, fraction: float) -> None:
        now = time.monotonic()
        if now - self._last_write < self.every_s and fraction < 1.0:
            return
        self._last_write = now
        with session_scope(_db()) as session:
            if not repo.update_progress(session, self.job_id, stage, fraction, attempt=self.attempt):
                self._lost = True  # requeued or finished elsewhere: stop at the next poll

    def should_cancel(self) -> bool:
        now = time.monotonic()
        if self._lost:
            return True
        if now - self._last_poll < CANCEL_POLL_EVERY_S:
            return False
        self._last_poll = now
        with session_scope(_db()) as session:
            return repo.is_cancel_requested(session, self.job_id)


@celery_app.task(name=ANALYZE_TASK, bind=True)
def analyze_job(self: Any, job_id: str) -> str:
    """Run one job; returns its final status (or ``"skipped"`` when another worker has it)."""
    settings = get_settings()
    with session_scope(_db()) as session:
        if not repo.claim(session, job_id, max_attempts=settings.max_job_attempts):
            log.info("job %s: not queued (claimed elsewhere, finished or gone): skipped", job_id)
            return "skipped"
    with session_scope(_db()) as session:
        found = repo.job_for_worker(session, job_id)
        if found is None:
            return "skipped"
        job, video = found
        spec, attempt, kind = dict(job.spec), job.attempts, job.kind
        org_id, video_id, raw_deleted = video.org_id, video.id, video.raw_deleted_at is not None
        filename = video.filename or "the clip"
    storage = LocalStorage(settings.storage_dir)
    clip = storage.local_path(video_key(org_id, video_id))

    channel = _JobChannel(job_id, attempt)
    status, error = "failed", None
    try:
        if raw_deleted or not clip.is_file():
            error = _problem(
                "clip-deleted", "Clip deleted", "the raw clip was deleted by the retention policy", 410
            )
        elif kind == "calibrate":
            return _calibration_job(job_id, attempt, org_id, video_id, clip, filename, spec, channel)
        else:
            result = analyze(clip, spec, on_progress=channel.progress, should_cancel=channel.should_cancel)
            annotated = None
            if settings.annotate_video:
                annotated = _annotate(clip, result, storage, org_id, job_id, channel)
            with tempfile.TemporaryDirectory(prefix=f"vbi-job-{job_id}-") as tmp:
                write_result(result, tmp)
                with session_scope(_db()) as session:
                    repo.store_result_dir(session, job_id, tmp)
                    if repo.finish(session, job_id, "succeeded", attempt=attempt):
                        status = "succeeded"
                    else:
                        session.rollback()  # the job was requeued or cancelled meanwhile: keep nothing
                        status = "superseded"
            if status == "superseded" and annotated is not None:
                storage.delete(annotated)
            if status == "succeeded":
                _purge_if_due(storage, video_id)
            return status
    except Cancelled:
        status = "cancelled"
    except InputError as err:
        error = _problem("invalid-input", "The clip or the spec cannot be analysed", str(err), 422)
    except SoftTimeLimitExceeded:
        error = _problem(
            "time-limit",
            "The analysis took too long",
            f"stopped after {settings.job_soft_time_limit_s} s",
            500,
        )
    except Exception as err:
        log.exception("job %s failed", job_id)
        error = _problem("internal-error", "The analysis failed", f"{type(err).__name__}: {err}", 500)
    with session_scope(_db()) as session:
        finished = repo.finish(session, job_id, status, error, attempt=attempt)
    if finished and kind == "analyze":
        _purge_if_due(storage, video_id)
    return status


def _calibration_job(
    job_id: str,
    attempt: int,
    org_id: str,
    video_id: str,
    clip: Path,
    filename: str,
    spec: dict[str, Any],
    channel: _JobChannel,
) -> str:
    """Calibrate from the clip and store the profile with the finished row; its final status. Raises what
    the calibration raises (InputError with the clip's own name in its message, Cancelled)."""
    model = spec.get("model", "pinhole")
    try:
        cal = calibrate(clip, tuple(spec["board"]), float(spec["square_mm"]), model=model,
                        on_progress=channel.progress, should_cancel=channel.should_cancel)
    except InputError as err:  # the stored clip is named by its id: say the client's file name
        raise InputError(str(err).replace(str(clip), filename).replace(clip.name, filename)) from None
    report = {k: v for k, v in cal.report().items() if k != "camera"}
    with session_scope(_db()) as session:
        repo.create_camera_profile(
            session,
            org_id,
            name=str(spec.get("name", "")),
            camera=cal.camera,
            report=report,
            source_job_id=job_id,
            source_video_id=video_id,
        )
        if repo.finish(session, job_id, "succeeded", attempt=attempt):
            return "succeeded"
        session.rollback()  # cancelled, requeued or deleted meanwhile: keep nothing
    return "superseded"


def _annotate(
    clip: Path, result: Result, storage: LocalStorage, org_id: str, job_id: str, channel: _JobChannel
) -> str | None:
    """Write the annotated MP4 into the job's storage; its key, or None when it could not be made (the
    job still succeeds: its measurements do not depend on it; the reason is logged)."""
    settings = get_settings()
    key = job_key(org_id, job_id, ANNOTATED_VIDEO)
    path = storage.local_path(key)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        write_annotated(
            clip,
            overlay_from_result(result),
            path,
            redactor(str(settings.privacy_model) if settings.privacy_model else None),
            privacy_every_s=settings.privacy_every_s,
            max_width_px=settings.annotated_max_width_px,
            on_progress=lambda f: channel.progress("annotate", f),
            should_cancel=channel.should_cancel,
        )
    except Cancelled:
        raise
    except Exception:
        log.exception("job %s: the annotated video could not be made", job_id)
        storage.delete(key)
        return None
    return key


def _purge_if_due(storage: LocalStorage, video_id: str) -> None:
    """With ``VBI_RETENTION_DAYS=0``: delete the clip now if no other job of it is queued or running."""
    days = get_settings().retention_days
    if days == 0:
        purge_expired(_db(), storage, days, video_id=video_id)


@celery_app.task(name=PURGE_TASK)
def purge_raw() -> int:
    """Delete the raw uploads whose retention ran out (:func:`app.retention.purge_expired`)."""
    s = get_settings()
    return len(purge_expired(_db(), LocalStorage(s.storage_dir), s.retention_days))


@celery_app.task(name=REQUEUE_TASK)
def requeue_lost() -> int:
    """Jobs whose broker message was lost (queued, untouched for ``job_requeue_after_s``) or whose
    worker died (running, no heartbeat for ``job_heartbeat_timeout_s``): enqueue them again."""
    s = get_settings()
    now = utcnow()
    with session_scope(_db()) as session:
        ids = repo.requeue_candidates(
            session,
            now - timedelta(seconds=s.job_requeue_after_s),
            max_attempts=s.max_job_attempts,
            running_older_than=now - timedelta(seconds=s.job_heartbeat_timeout_s),
            now=now,
        )
    for job_id in ids:
        enqueue_analysis(s.broker_url or "", job_id)
    if ids:
        log.warning("requeued %d job(s) whose message or worker was lost: %s", len(ids), ", ".join(ids))
    return len(ids)
