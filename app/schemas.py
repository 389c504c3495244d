"""The API's JSON bodies (CONTRACT §4), as pydantic models read straight from the ORM rows."""

from __future__ import annotations

from datetime import datetime, timedelta
from typing import Any

from pydantic import BaseModel, ConfigDict


class VideoOut(BaseModel):
    """A stored clip and what the probe found (``fps`` median, ``rotation`` applied to width/height)."""

    model_config = ConfigDict(from_attributes=True)

    id: str
    filename: str
    size_bytes: int
    sha256: str
    width: int
    height: int
    fps: float
    frames: int
    duration_s: float
    codec: str
    rotation: int
    created_at: datetime
    raw_deleted_at: datetime | None = None
    """When the retention policy deleted the raw clip (results are kept), or null."""
    last_job_finished_at: datetime | None = None
    raw_delete_after: datetime | None = None
    """When the raw clip becomes due for deletion (``VBI_RETENTION_DAYS`` after its last job finished,
    or after the upload with no job; later if a job is still queued or running), or null once deleted."""

    @classmethod
    def of(cls, video: Any, retention_days: int) -> VideoOut:
        """The body of ``video`` (an ORM row) with its retention deadline."""
        out = cls.model_validate(video)
        if out.raw_deleted_at is None:
            start = out.last_job_finished_at or out.created_at
            out.raw_delete_after = start + timedelta(days=retention_days)
        return out


class JobOut(BaseModel):
    """A job's state; ``error`` is a problem object when it failed; ``spec`` has its defaults filled."""

    model_config = ConfigDict(from_attributes=True)

    id: str
    video_id: str
    status: str
    stage: str | None
    progress: float
    error: dict[str, Any] | None
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    attempts: int
    spec: dict[str, Any]


class JobCreate(BaseModel):
    """``POST /api/v1/jobs``: the video and the job spec of CONTRACT §2."""

    model_config = ConfigDict(extra="forbid")
    video_id: str
    spec: dict[str, Any]


class PageOut(BaseModel):
    """One page of a list: ``next_offset`` is null on the last page."""

    items: list[Any]
    total: int
    limit: int
    offset: int
    next_offset: int | None
