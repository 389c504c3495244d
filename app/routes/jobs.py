"""``/api/v1/jobs``: create (validated, idempotent, enqueued after commit), list, one (ETag), cancel,
result files."""

from __future__ import annotations

import io
import logging
from typing import Annotated

import numpy as np
from fastapi import APIRouter, Header, Query, Request, Response
from fastapi.responses import FileResponse

from app import repositories as repo
from app.deps import OrgDep, SessionDep, SettingsDep, StorageDep
from app.job_creation import create_and_enqueue, video_or_422
from app.models import Job
from app.polling import etag_of, job_view_async, not_modified
from app.problems import Problem, not_found, validation_problem
from app.routes.cameras import resolve_profile
from app.schemas import JobCreate, JobOut, PageOut
from app.storage import ANNOTATED_VIDEO, job_key
from pipeline.errors import SpecError
from pipeline.spec import check_against_video, parse_spec
from pipeline.video import VideoInfo

log = logging.getLogger("vbi.api")
router = APIRouter(prefix="/api/v1/jobs", tags=["jobs"])

FILES = {
    "displacement.csv": "text/csv",
    "tracks_px.csv": "text/csv",
    "vehicle.csv": "text/csv",
    "spectrogram.npz": "application/octet-stream",
}


def _etag(job: Job) -> str:
    return etag_of(job.id, job.revision)


def _job_response(job: Job, status_code: int = 200, headers: dict[str, str] | None = None) -> Response:
    body = JobOut.model_validate(job).model_dump_json()
    return Response(
        body,
        status_code=status_code,
        media_type="application/json",
        headers={"ETag": _etag(job), **(headers or {})},
    )


@router.post("", status_code=202, response_model=JobOut)
def create_job(
    body: JobCreate,
    org: OrgDep,
    session: SessionDep,
    settings: SettingsDep,
    idempotency_key: Annotated[str | None, Header(max_length=255)] = None,
) -> Response:
    """Validate the spec against the video, create a queued job, enqueue it once committed.

    With ``Idempotency-Key``: the same key and body give the same job; the same key with another body
    is refused (422)."""
    video = video_or_422(session, org.id, body.video_id)
    try:
        spec = resolve_profile(session, org.id, parse_spec(body.spec))  # {"profile": id} → its lens
        check_against_video(spec, VideoInfo(**video.info()))
    except SpecError as err:
        raise validation_problem(
            [(f"spec.{f}" if f else "spec", m) for f, m in err.errors], "Invalid job spec"
        ) from err
    job = create_and_enqueue(
        session,
        settings,
        org.id,
        video.id,
        spec.to_dict(),
        idempotency_key=idempotency_key,
        body_hash=repo.request_hash(video.id, body.spec),
    )
    return _job_response(job, 202, {"Location": f"/api/v1/jobs/{job.id}"})


@router.get("", response_model=PageOut)
def list_jobs(
    org: OrgDep,
    session: SessionDep,
    status: str | None = None,
    video_id: str | None = None,
    kind: str | None = None,
    limit: Annotated[int, Query(ge=1, le=200)] = 50,
    offset: Annotated[int, Query(ge=0)] = 0,
) -> PageOut:
    """The organisation's jobs, newest first; ``status``, ``video_id``, ``kind`` (``analyze`` or
    ``calibrate``) filter them."""
    try:
        page = repo.list_jobs(
            session, org.id, status=status, video_id=video_id, kind=kind, limit=limit, offset=offset
        )
    except ValueError as err:
        raise validation_problem([("kind" if "kind" in str(err) else "status", str(err))]) from err
    return PageOut(
        items=[JobOut.model_validate(j) for j in page.items],
        total=page.total,
        limit=page.limit,
        offset=page.offset,
        next_offset=page.next_offset,
    )


def _job(session, org_id: str, job_id: str) -> Job:
    job = repo.get_job(session, org_id, job_id)
    if job is None:
        raise not_found("Job", job_id)
    return job


@router.get("/{job_id}", response_model=JobOut)
async def get_job(job_id: str, request: Request, org: OrgDep) -> Response:
    """The job; ``304 Not Modified`` when ``If-None-Match`` carries its current ``ETag``.

    Successful polls by a remembered key are answered by :class:`app.polling.PollingFastPath` before
    they get here, with the same view; this route answers the rest (and every error)."""
    state = request.app.state
    view = await job_view_async(state.engine, state.inline_reads, org.id, job_id)
    if view is None:
        raise not_found("Job", job_id)
    tag, body = view
    if not_modified(tag, request.headers.get("if-none-match", "")):
        return Response(status_code=304, headers={"ETag": tag})
    return Response(body, media_type="application/json", headers={"ETag": tag})


@router.post("/{job_id}/cancel", status_code=202, response_model=JobOut)
def cancel_job(job_id: str, org: OrgDep, session: SessionDep) -> Response:
    """Cooperative cancel: a queued job is cancelled at once, a running one at its next check."""
    job = repo.request_cancel(session, org.id, job_id)
    if job is None:
        raise not_found("Job", job_id)
    session.commit()
    return _job_response(job, 202)


def _finished_result(session, org_id: str, job_id: str):
    job = _job(session, org_id, job_id)
    result = repo.get_result(session, org_id, job_id)
    if result is None and job.kind == "calibrate":
        raise Problem(
            409,
            "not-ready",
            "No result",
            f"a calibration job makes a camera profile, no result files: GET /api/v1/cameras?job_id={job_id}",
        )
    if result is None:
        raise Problem(
            409, "not-ready", "No result", f"the job is {job.status}; results exist once it succeeded"
        )
    return result


@router.get("/{job_id}/result")
def get_result(job_id: str, org: OrgDep, session: SessionDep) -> dict:
    """``result.json`` of CONTRACT §3."""
    return _finished_result(session, org.id, job_id).summary


@router.get("/{job_id}/spectrogram")
def get_spectrogram(job_id: str, org: OrgDep, session: SessionDep) -> dict:
    """``spectrogram.npz`` as JSON (arrays as lists)."""
    _finished_result(session, org.id, job_id)
    data = repo.get_result_file(session, org.id, job_id, "spectrogram.npz")
    if data is None:
        raise Problem(404, "not-found", "No spectrogram", "this job ran without time-frequency analysis")
    with np.load(io.BytesIO(data)) as npz:
        return {k: _json_array(npz[k]) for k in npz.files}


def _json_array(a: np.ndarray) -> list:
    """A numeric array as nested lists, non-finite values as null (JSON has no NaN)."""
    out = a.astype(object)
    if np.issubdtype(a.dtype, np.floating):
        out[~np.isfinite(a)] = None
    return out.tolist()


@router.get(
    "/{job_id}/annotated.mp4", response_class=FileResponse, responses={200: {"content": {"video/mp4": {}}}}
)
def get_annotated(job_id: str, org: OrgDep, session: SessionDep, storage: StorageDep) -> FileResponse:
    """The annotated H.264 MP4 of a succeeded job (an extension of CONTRACT §4): the clip with its tracked
    points, resets, wheel boxes and vehicle position drawn, people and faces blurred. Byte ranges are
    served (browsers seek with them)."""
    _finished_result(session, org.id, job_id)
    key = job_key(org.id, job_id, ANNOTATED_VIDEO)
    if not storage.exists(key):
        raise Problem(
            404,
            "not-found",
            "No annotated video",
            "this job has no annotated video (VBI_ANNOTATE_VIDEO was off, or making it failed)",
        )
    return FileResponse(
        storage.local_path(key),  # a local backend; an object store would redirect to a signed URL
        media_type="video/mp4",
        filename=f"{job_id}-{ANNOTATED_VIDEO}",
        content_disposition_type="inline",
    )


@router.get("/{job_id}/{filename}", response_class=Response)
def get_file(job_id: str, filename: str, org: OrgDep, session: SessionDep) -> Response:
    """One result file of CONTRACT §3."""
    if filename not in FILES:
        raise not_found("File", filename)
    _finished_result(session, org.id, job_id)
    data = repo.get_result_file(session, org.id, job_id, filename)
    if data is None:
        raise Problem(404, "not-found", "No such file", f"this job produced no {filename}")
    return Response(
        data,
        media_type=FILES[filename],
        headers={"Content-Disposition": f'attachment; filename="{job_id}-{filename}"'},
    )
