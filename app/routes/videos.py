"""``/api/v1/videos``: upload (streamed, probed), list, one, delete, redacted frames."""

from __future__ import annotations

import asyncio
from typing import Annotated

from fastapi import APIRouter, Query, Request, Response
from starlette.datastructures import UploadFile
from starlette.requests import ClientDisconnect

from app import repositories as repo
from app.deps import OrgDep, SessionDep, SettingsDep, StorageDep
from app.frames import preview_prefix, redacted_jpeg
from app.models import new_id
from app.problems import Problem, not_found
from app.schemas import PageOut, VideoOut
from app.storage import UploadTooLarge, job_prefix, video_key
from pipeline.errors import VideoError
from pipeline.video import probe

router = APIRouter(prefix="/api/v1/videos", tags=["videos"])

CHUNK = 1 << 20
MULTIPART_ENVELOPE = 64 << 10  # room for a multipart body's boundaries and part headers, bytes


def _too_large(limit: int) -> Problem:
    return Problem(413, "too-large", "Upload too large", f"the limit is {limit} bytes")


async def _file_chunks(upload: UploadFile):
    while chunk := await upload.read(CHUNK):
        yield chunk


def _client_message(err: Exception, stored_path: str, filename: str) -> str:
    """A probe error in the client's terms: never the server's storage path."""
    return str(err).replace(stored_path, filename or "the upload")


@router.post("", status_code=201, response_model=VideoOut)
async def upload_video(
    request: Request, org: OrgDep, session: SessionDep, settings: SettingsDep, storage: StorageDep
) -> VideoOut:
    """Upload a clip: a raw body (``Content-Type: video/*``, optional ``X-Filename``) or a multipart
    field ``file``. Streamed to storage (never held in memory), then probed; a body that is not a
    decodable video is refused (415, ``not-a-video``) and nothing is kept."""
    ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
    declared = request.headers.get("content-length", "")
    # a declared size over the limit is refused before a byte is read (multipart: plus its envelope)
    envelope = MULTIPART_ENVELOPE if ctype == "multipart/form-data" else 0
    if declared.isdigit() and int(declared) > settings.max_upload_bytes + envelope:
        raise _too_large(settings.max_upload_bytes)
    form = None
    if ctype == "multipart/form-data":
        # Starlette spools the part to a temporary file beyond 1 MB, so memory stays flat here too
        form = await request.form(max_files=1, max_fields=4)
        upload = form.get("file")
        if not isinstance(upload, UploadFile):
            raise Problem(
                422,
                "validation-error",
                "No file",
                "the multipart body needs a field 'file'",
                [{"field": "file", "message": "required"}],
            )
        filename, chunks = upload.filename or "", _file_chunks(upload)
    elif ctype.startswith("video/") or ctype == "application/octet-stream":
        filename, chunks = request.headers.get("x-filename", ""), request.stream()
    else:
        raise Problem(
            415,
            "unsupported-media-type",
            "Unsupported media type",
            f"send the clip as video/* or multipart/form-data, not '{ctype or 'nothing'}'",
        )
    try:
        video_id = new_id()
        key = video_key(org.id, video_id)
        try:
            size, digest = await storage.put_stream_async(key, chunks, settings.max_upload_bytes)
        except UploadTooLarge as err:
            raise _too_large(settings.max_upload_bytes) from err
        except ClientDisconnect as err:  # nothing was kept; nobody is listening for an answer
            raise Problem(400, "upload-aborted", "Upload interrupted", "the client disconnected") from err
        path = storage.local_path(key)
        try:
            info = await asyncio.to_thread(probe, path)
        except VideoError as err:
            storage.delete(key)
            raise Problem(
                415, "not-a-video", "Not a video", _client_message(err, str(path), filename)
            ) from err
        except BaseException:
            storage.delete(key)
            raise
        try:
            video = repo.create_video(
                session,
                org.id,
                storage_key=key,
                size_bytes=size,
                sha256=digest,
                info=info,
                filename=filename,
                video_id=video_id,
            )
            session.commit()
        except BaseException:
            session.rollback()
            storage.delete(key)
            raise
        return VideoOut.of(video, settings.retention_days)
    finally:
        if form is not None:
            await form.close()


@router.get("", response_model=PageOut)
def list_videos(
    org: OrgDep,
    session: SessionDep,
    settings: SettingsDep,
    limit: Annotated[int, Query(ge=1, le=200)] = 50,
    offset: Annotated[int, Query(ge=0)] = 0,
) -> PageOut:
    page = repo.list_videos(session, org.id, limit=limit, offset=offset)
    return PageOut(
        items=[VideoOut.of(v, settings.retention_days) for v in page.items],
        total=page.total,
        limit=page.limit,
        offset=page.offset,
        next_offset=page.next_offset,
    )


@router.get("/{video_id}", response_model=VideoOut)
def get_video(video_id: str, org: OrgDep, session: SessionDep, settings: SettingsDep) -> VideoOut:
    video = repo.get_video(session, org.id, video_id)
    if video is None:
        raise not_found("Video", video_id)
    return VideoOut.of(video, settings.retention_days)


@router.delete("/{video_id}", status_code=204)
def delete_video(video_id: str, org: OrgDep, session: SessionDep, storage: StorageDep) -> Response:
    """Delete the video, its jobs and results, and every stored file of it."""
    gone = repo.delete_video(session, org.id, video_id)
    if gone is None:
        raise not_found("Video", video_id)
    session.commit()
    storage.delete(gone.storage_key)
    storage.delete_prefix(preview_prefix(org.id, video_id))
    for job_id in gone.job_ids:
        storage.delete_prefix(job_prefix(org.id, job_id))
    return Response(status_code=204)


@router.get(
    "/{video_id}/frames/{k}.jpg", response_class=Response, responses={200: {"content": {"image/jpeg": {}}}}
)
async def frame(
    video_id: str, k: int, org: OrgDep, session: SessionDep, settings: SettingsDep, storage: StorageDep
) -> Response:
    """Frame ``k`` (0 = first, rotation applied) with people and faces blurred."""
    video = repo.get_video(session, org.id, video_id)
    if video is None:
        raise not_found("Video", video_id)
    if not 0 <= k < video.frames:
        raise Problem(404, "not-found", "Frame not found", f"the video has frames 0 to {video.frames - 1}")
    if video.raw_deleted_at is not None:
        raise Problem(410, "clip-deleted", "Clip deleted", "the raw clip was deleted by the retention policy")
    model = str(settings.privacy_model) if settings.privacy_model else None
    data = await asyncio.to_thread(
        redacted_jpeg, storage, storage.local_path(video.storage_key), org.id, video_id, k, model
    )
    return Response(data, media_type="image/jpeg", headers={"Cache-Control": "private, max-age=3600"})
