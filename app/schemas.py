"""The API's JSON bodies (CONTRACT §4), as pydantic models."""

from __future__ import annotations

from datetime import datetime
from typing import Any

from pydantic import BaseModel, ConfigDict

from app.models import Job, Video


class VideoOut(BaseModel):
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

    @classmethod
    def of(cls, v: Video) -> VideoOut:
        return cls(
            id=v.id,
            filename=v.filename,
            size_bytes=v.size_bytes,
            sha256=v.sha256,
            width=v.width,
            height=v.height,
            fps=v.fps,
            frames=v.frames,
            duration_s=v.duration_s,
            codec=v.codec,
            rotation=v.rotation,
            created_at=v.created_at,
            raw_deleted_at=v.raw_deleted_at,
        )


class JobOut(BaseModel):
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

    @classmethod
    def of(cls, j: Job) -> JobOut:
        return cls(
            id=j.id,
            video_id=j.video_id,
            status=j.status,
            stage=j.stage,
            progress=j.progress,
            error=j.error,
            created_at=j.created_at,
            started_at=j.started_at,
            finished_at=j.finished_at,
            attempts=j.attempts,
            spec=j.spec,
        )


class JobCreate(BaseModel):
    """``POST /api/v1/jobs``: the video and the job spec of CONTRACT §2."""

    model_config = ConfigDict(extra="forbid")
    video_id: str
    spec: dict[str, Any]


class PageOut(BaseModel):
    items: list[Any]
    total: int
    limit: int
    offset: int
    next_offset: int | None
