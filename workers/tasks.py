"""The workers' tasks: run one analysis job; find jobs whose message or worker was lost.

``vbi.analyze(job_id)``: claim the row (one conditional UPDATE: only a queued job becomes running, so a
redelivered or duplicate message does nothing), run ``pipeline.analyze`` with progress written to the
row (throttled) and cancellation read from it (throttled), store the result files in the database and
finish the row: succeeded, failed (with a problem object) or cancelled.
"""

from __future__ import annotations

import logging
import tempfile
import time
from datetime import timedelta
from functools import lru_cache
from typing import Any

from celery.exceptions import SoftTimeLimitExceeded

from app import repositories as repo
from app.db import make_engine, make_sessionmaker, session_scope
from app.models import utcnow
from app.queue import enqueue_analysis
from app.settings import get_settings
from app.storage import LocalStorage, video_key
from pipeline.analysis import analyze
from pipeline.errors import Cancelled, InputError
from pipeline.results import write_result
from workers.celery_app import ANALYZE_TASK, REQUEUE_TASK, celery_app

log = logging.getLogger("vbi.worker")

PROGRESS_EVERY_S = 1.0  # at most one progress write a second
CANCEL_POLL_EVERY_S = 0.5  # at most two cancellation reads a second


@lru_cache(maxsize=1)
def _db():
    s = get_settings()
    return make_sessionmaker(make_engine(s.database_url))


def _problem(type_: str, title: str, detail: str, status: int) -> dict[str, Any]:
    return repo.problem(type_, title, detail, status)


class _JobChannel:
    """Progress to the row and cancellation from it, each at most once a second."""

    def __init__(self, job_id: str, attempt: int):
        self.job_id, self.attempt = job_id, attempt
        self._last_write = self._last_poll = 0.0
        self._lost = False

    def progress(self, stage: str, fraction: float) -> None:
        now = time.monotonic()
        if now - self._last_write < PROGRESS_EVERY_S and fraction < 1.0:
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
        spec, attempt = dict(job.spec), job.attempts
        clip = LocalStorage(settings.storage_dir).local_path(video_key(video.org_id, video.id))

    channel = _JobChannel(job_id, attempt)
    status, error = "failed", None
    try:
        result = analyze(clip, spec, on_progress=channel.progress, should_cancel=channel.should_cancel)
        with tempfile.TemporaryDirectory(prefix=f"vbi-job-{job_id}-") as tmp:
            write_result(result, tmp)
            with session_scope(_db()) as session:
                repo.store_result_dir(session, job_id, tmp)
                if repo.finish(session, job_id, "succeeded", attempt=attempt):
                    return "succeeded"
                session.rollback()  # the job was requeued or cancelled meanwhile: keep nothing
                return "superseded"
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
        repo.finish(session, job_id, status, error, attempt=attempt)
    return status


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
