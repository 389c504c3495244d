"""Creating a job for the routes that start one (analyses, calibrations): the video looked up, the row
created idempotently and committed, then (only then) the message enqueued."""

from __future__ import annotations

import logging
from typing import Any

from fastapi import Response
from sqlalchemy.orm import Session

from app import repositories as repo
from app.models import Job, Video
from app.polling import etag_of
from app.problems import Problem
from app.queue import enqueue_analysis
from app.schemas import JobOut
from app.settings import Settings

log = logging.getLogger("vbi.api")


def video_or_422(session: Session, org_id: str, video_id: str) -> Video:
    """The organisation's video ``video_id``; a 422 naming ``video_id`` otherwise (also for another
    organisation's: the same answer as for a missing one)."""
    video = repo.get_video(session, org_id, video_id)
    if video is None:
        raise Problem(
            422,
            "validation-error",
            "Unknown video",
            f"no video '{video_id}'",
            [{"field": "video_id", "message": "no such video"}],
        )
    return video


def create_and_enqueue(
    session: Session,
    settings: Settings,
    org_id: str,
    video_id: str,
    spec: dict[str, Any],
    *,
    idempotency_key: str | None,
    body_hash: str,
    kind: str = "analyze",
) -> Job:
    """Create the job (or find the one an ``Idempotency-Key`` replay names), commit, enqueue a new one.

    A key reused with another body → 422 ``idempotency-key-reused``; a video whose raw clip was purged
    → 410 ``clip-deleted``. An enqueue that fails leaves the job queued: the periodic sweep enqueues it."""
    try:
        job, created = repo.create_job(
            session, org_id, video_id, spec, idempotency_key=idempotency_key, body_hash=body_hash, kind=kind
        )
    except repo.IdempotencyConflict as err:
        session.rollback()
        raise Problem(422, "idempotency-key-reused", "Idempotency-Key reused", str(err)) from err
    except repo.VideoUnavailable as err:
        session.rollback()
        raise Problem(
            410, "clip-deleted", "Clip deleted", "the raw clip was deleted by the retention policy"
        ) from err
    session.commit()
    if created:
        try:
            enqueue_analysis(settings.broker_url or "", job.id)
        except Exception:
            log.exception("job %s: enqueue failed; it will be requeued", job.id)
    return job


def accepted(job: Job) -> Response:
    """202 with the job, its ``ETag`` and ``Location``."""
    return Response(
        JobOut.model_validate(job).model_dump_json(),
        status_code=202,
        media_type="application/json",
        headers={"ETag": etag_of(job.id, job.revision), "Location": f"/api/v1/jobs/{job.id}"},
    )
