"""The API's JSON bodies (CONTRACT §4), as pydantic models read straight from the ORM rows."""

from __future__ import annotations

from datetime import datetime, timedelta
from typing import Any

from pydantic import BaseModel, ConfigDict, Field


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
    kind: str = "analyze"
    """``analyze`` (a spec run on the clip) or ``calibrate`` (a camera profile from a checkerboard clip)."""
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


class CameraCreate(BaseModel):
    """``POST /api/v1/cameras``: calibrate a camera from an uploaded checkerboard clip."""

    model_config = ConfigDict(extra="forbid")
    video_id: str
    board: str = Field(description="Inner corners COLSxROWS, as OpenCV counts them (10×7 squares: 9x6).")
    square_mm: float = Field(gt=0, allow_inf_nan=False, description="The side of one square, mm.")
    fisheye: bool = Field(False, description="OpenCV's fisheye model instead of the pinhole one.")
    name: str = Field(min_length=1, max_length=200, description="Shown in the profile list.")


class CameraOut(BaseModel):
    """A camera profile: ``camera`` is the spec's ``camera`` object (CONTRACT §2); ``report`` (in
    ``GET /api/v1/cameras/{id}`` only) is the calibration's report: views used, coverage, rejections."""

    model_config = ConfigDict(from_attributes=True)

    id: str
    name: str
    model: str
    camera: dict[str, Any]
    rms_px: float | None
    views_used: int
    warnings: list[str]
    source_job_id: str | None
    source_video_id: str | None
    created_at: datetime
    report: dict[str, Any] | None = None

    @classmethod
    def of(cls, profile: Any, with_report: bool = False) -> CameraOut:
        """The body of ``profile`` (an ORM row)."""
        report = dict(profile.report or {})
        return cls(
            id=profile.id,
            name=profile.name,
            model=str(profile.camera.get("model", "")),
            camera=profile.camera,
            rms_px=report.get("rms_px"),
            views_used=len(report.get("views") or []),
            warnings=list(report.get("warnings") or []),
            source_job_id=profile.source_job_id,
            source_video_id=profile.source_video_id,
            created_at=profile.created_at,
            report=report if with_report else None,
        )


class ComparisonOut(BaseModel):
    """A job's result compared with a sensor record: ``summary`` is ``comparison.json`` (lag, and per
    pair RMSE, peak error and correlation, or the two ridges of an accelerometer); ``aligned_csv`` the
    route of the aligned series, null when there is none."""

    model_config = ConfigDict(from_attributes=True)

    id: str
    job_id: str
    created_at: datetime
    request: dict[str, Any]
    summary: dict[str, Any]
    aligned_csv: str | None = None
