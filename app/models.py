"""The database tables (SQLAlchemy 2 typed declarative models).

Ids are uuid4 hex strings (32 characters), made by the application. Timestamps are timezone-aware UTC
datetimes on every backend (:class:`UTCDateTime`). JSON columns are SQLAlchemy's portable ``JSON``.
Every object belongs to one organisation, and the repositories look everything up through it.
Constraints carry explicit names (:data:`NAMING_CONVENTION`) so that SQLite batch migrations can
address them.
"""

from __future__ import annotations

import uuid
import zlib
from datetime import UTC, datetime
from typing import Any, ClassVar

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    CheckConstraint,
    DateTime,
    Dialect,
    Double,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    String,
    UniqueConstraint,
    text,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column
from sqlalchemy.types import TypeDecorator

__all__ = [
    "JOB_KINDS",
    "JOB_STATUSES",
    "TERMINAL_STATUSES",
    "ApiKey",
    "Base",
    "CameraProfile",
    "Comparison",
    "Job",
    "JobResult",
    "Organisation",
    "UTCDateTime",
    "Video",
    "WebSession",
    "new_id",
    "utcnow",
]

NAMING_CONVENTION = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}

JOB_STATUSES = ("queued", "running", "succeeded", "failed", "cancelled")
TERMINAL_STATUSES = frozenset({"succeeded", "failed", "cancelled"})
JOB_KINDS = ("analyze", "calibrate")
"""``analyze``: a spec run on a clip (CONTRACT §2); ``calibrate``: a camera profile from a board clip."""


def new_id() -> str:
    """A new object id: uuid4 as 32 lowercase hex digits."""
    return uuid.uuid4().hex


def utcnow() -> datetime:
    """Now, timezone-aware UTC."""
    return datetime.now(UTC)


class UTCDateTime(TypeDecorator[datetime]):
    """A timestamp stored in UTC and always read back timezone-aware (SQLite keeps no offset).

    Naive datetimes are refused on the way in: they would be ambiguous.
    """

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError(f"naive datetime {value!r}: timestamps must be timezone-aware")
        value = value.astimezone(UTC)
        return value.replace(tzinfo=None) if dialect.name == "sqlite" else value

    def process_result_value(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        return value.replace(tzinfo=UTC) if value.tzinfo is None else value.astimezone(UTC)


class Base(DeclarativeBase):
    """The declarative base: one ``MetaData`` with the naming convention."""

    metadata = MetaData(naming_convention=NAMING_CONVENTION)
    type_annotation_map: ClassVar[dict[Any, Any]] = {datetime: UTCDateTime(), dict[str, Any]: JSON()}


class Organisation(Base):
    """A tenant: owns API keys, videos and jobs."""

    __tablename__ = "organisations"

    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    name: Mapped[str] = mapped_column(String(200), unique=True)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class ApiKey(Base):
    """An API key, stored only as its SHA-256.

    A key is ``"vbi_"`` + 32 random bytes (256 bits), so a fast hash is the right one: a slow password
    hash (bcrypt, argon2) protects low-entropy secrets that can be guessed, and nothing can guess 2^256.
    ``prefix`` (the key's first 12 characters, 48 random bits) finds the row without scanning; the full
    hash is then compared in constant time.
    """

    __tablename__ = "api_keys"

    PREFIX_LENGTH: ClassVar[int] = 12

    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    org_id: Mapped[str] = mapped_column(ForeignKey("organisations.id", ondelete="CASCADE"), index=True)
    prefix: Mapped[str] = mapped_column(String(PREFIX_LENGTH), index=True)
    key_hash: Mapped[str] = mapped_column(String(64), unique=True)
    name: Mapped[str] = mapped_column(String(200), default="")
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    last_used_at: Mapped[datetime | None]
    revoked_at: Mapped[datetime | None]


class WebSession(Base):
    """A dashboard sign-in (:mod:`app.sessions`): the SHA-256 of the random session token held in the
    browser's HttpOnly cookie, and of its CSRF token; the organisation and the API key it was opened with
    (a revoked key ends its sessions), and when it expires."""

    __tablename__ = "web_sessions"

    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    org_id: Mapped[str] = mapped_column(ForeignKey("organisations.id", ondelete="CASCADE"), index=True)
    key_id: Mapped[str] = mapped_column(ForeignKey("api_keys.id", ondelete="CASCADE"), index=True)
    token_hash: Mapped[str] = mapped_column(String(64), unique=True)
    csrf_hash: Mapped[str] = mapped_column(String(64))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    expires_at: Mapped[datetime] = mapped_column(index=True)


class Video(Base):
    """An uploaded clip: where its bytes are stored, and what the probe found.

    ``filename`` is the client's, for display only; the stored file's key is made by the server.
    ``raw_deleted_at`` is set when retention removed the stored clip (the jobs' results stay).
    """

    __tablename__ = "videos"
    __table_args__ = (Index("ix_videos_org_id_created_at", "org_id", "created_at"),)

    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    org_id: Mapped[str] = mapped_column(ForeignKey("organisations.id", ondelete="CASCADE"))
    filename: Mapped[str] = mapped_column(String(255), default="")
    storage_key: Mapped[str] = mapped_column(String(512))
    size_bytes: Mapped[int] = mapped_column(BigInteger)
    sha256: Mapped[str] = mapped_column(String(64))
    width: Mapped[int]
    height: Mapped[int]
    fps: Mapped[float]
    frames: Mapped[int]
    duration_s: Mapped[float]
    codec: Mapped[str] = mapped_column(String(32))
    rotation: Mapped[int] = mapped_column(default=0)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    raw_deleted_at: Mapped[datetime | None]
    last_job_finished_at: Mapped[datetime | None]

    def info(self) -> dict[str, Any]:
        """The probe's ``{width, height, fps, frames, duration_s, codec, rotation}`` (CONTRACT §3)."""
        return {
            "width": self.width,
            "height": self.height,
            "fps": self.fps,
            "frames": self.frames,
            "duration_s": self.duration_s,
            "codec": self.codec,
            "rotation": self.rotation,
        }


class Job(Base):
    """One analysis of one video with one spec; the row is the job's source of truth.

    ``revision`` grows by one with every change of the row (the API's ``ETag``); the repositories change
    jobs only through UPDATE statements that increment it. ``attempts`` counts claims by workers.
    ``error`` is an RFC 9457 problem object. ``request_hash`` is the SHA-256 of the creating request, for
    ``Idempotency-Key`` replays. ``kind`` (:data:`JOB_KINDS`) says what the worker runs: ``analyze`` (the
    spec is CONTRACT §2's) or ``calibrate`` (the spec is ``{board, square_mm, model, name}``, the result a
    :class:`CameraProfile`).
    """

    __tablename__ = "jobs"
    __table_args__ = (
        CheckConstraint(
            "status IN ({})".format(", ".join(f"'{s}'" for s in JOB_STATUSES)),
            name="status",
        ),
        CheckConstraint("progress >= 0 AND progress <= 1", name="progress"),
        UniqueConstraint("org_id", "idempotency_key"),
        Index("ix_jobs_org_id_created_at", "org_id", "created_at"),
        Index("ix_jobs_status_updated_at", "status", "updated_at"),
    )

    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    org_id: Mapped[str] = mapped_column(ForeignKey("organisations.id", ondelete="CASCADE"))
    video_id: Mapped[str] = mapped_column(ForeignKey("videos.id", ondelete="CASCADE"), index=True)
    spec: Mapped[dict[str, Any]]
    kind: Mapped[str] = mapped_column(String(16), default="analyze", server_default=text("'analyze'"))
    status: Mapped[str] = mapped_column(String(16), default="queued", server_default=text("'queued'"))
    stage: Mapped[str | None] = mapped_column(String(32))
    progress: Mapped[float] = mapped_column(Double, default=0.0, server_default=text("0"))
    error: Mapped[dict[str, Any] | None]
    attempts: Mapped[int] = mapped_column(Integer, default=0, server_default=text("0"))
    cancel_requested: Mapped[bool] = mapped_column(Boolean, default=False, server_default=text("false"))
    idempotency_key: Mapped[str | None] = mapped_column(String(255))
    request_hash: Mapped[str | None] = mapped_column(String(64))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    started_at: Mapped[datetime | None]
    finished_at: Mapped[datetime | None]
    updated_at: Mapped[datetime] = mapped_column(default=utcnow)
    revision: Mapped[int] = mapped_column(Integer, default=1, server_default=text("1"))


class JobResult(Base):
    """The result of a succeeded job: ``result.json`` as JSON, the series as zlib-compressed blobs.

    The blob columns are deferred (loaded only when read). :meth:`set_file` and :meth:`get_file` take
    the file names of CONTRACT §3 (``displacement.csv``, ...) and do the compression.
    """

    __tablename__ = "job_results"

    FILES: ClassVar[dict[str, str]] = {
        "displacement.csv": "displacement_csv",
        "tracks_px.csv": "tracks_csv",
        "vehicle.csv": "vehicle_csv",
        "spectrogram.npz": "spectrogram_npz",
    }
    REQUIRED_FILES: ClassVar[tuple[str, ...]] = ("displacement.csv", "tracks_px.csv")

    job_id: Mapped[str] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"), primary_key=True)
    summary: Mapped[dict[str, Any]]
    displacement_csv: Mapped[bytes] = mapped_column(LargeBinary, deferred=True)
    tracks_csv: Mapped[bytes] = mapped_column(LargeBinary, deferred=True)
    vehicle_csv: Mapped[bytes | None] = mapped_column(LargeBinary, deferred=True)
    spectrogram_npz: Mapped[bytes | None] = mapped_column(LargeBinary, deferred=True)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)

    @staticmethod
    def compress(data: bytes) -> bytes:
        """zlib, level 6."""
        return zlib.compress(data, 6)

    @staticmethod
    def decompress(blob: bytes) -> bytes:
        """The inverse of :meth:`compress`."""
        return zlib.decompress(blob)

    @classmethod
    def column_for(cls, filename: str) -> str:
        """The column holding ``filename``; KeyError for a name that is not a result file."""
        try:
            return cls.FILES[filename]
        except KeyError:
            raise KeyError(f"not a result file: {filename!r} (one of {', '.join(cls.FILES)})") from None

    def set_file(self, filename: str, data: bytes | None) -> None:
        """Store ``data`` (None: absent) as the file ``filename``, compressed."""
        setattr(self, self.column_for(filename), None if data is None else self.compress(data))

    def get_file(self, filename: str) -> bytes | None:
        """The file ``filename``'s bytes, None when the job produced no such file."""
        blob = getattr(self, self.column_for(filename))
        return None if blob is None else self.decompress(blob)


class CameraProfile(Base):
    """A lens calibrated by a ``calibrate`` job: ``camera`` is the spec's ``camera`` object (CONTRACT §2),
    ``report`` what the calibration reported (RMS reprojection error, views used, coverage, warnings).
    The source job and video are plain ids, not foreign keys: a profile outlives its clip."""

    __tablename__ = "camera_profiles"
    __table_args__ = (Index("ix_camera_profiles_org_id_created_at", "org_id", "created_at"),)

    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    org_id: Mapped[str] = mapped_column(ForeignKey("organisations.id", ondelete="CASCADE"))
    name: Mapped[str] = mapped_column(String(200), default="")
    camera: Mapped[dict[str, Any]]
    report: Mapped[dict[str, Any]]
    source_job_id: Mapped[str | None] = mapped_column(String(32))
    source_video_id: Mapped[str | None] = mapped_column(String(32))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class Comparison(Base):
    """A succeeded job's result compared with a contact-sensor record (``pipeline.compare``): the
    request (file name, size, digest, pairings, kinds, units, time base), ``comparison.json`` as
    ``summary``, and ``aligned.csv`` zlib-compressed (deferred; None when there is no displacement pair)."""

    __tablename__ = "comparisons"
    __table_args__ = (Index("ix_comparisons_job_id_created_at", "job_id", "created_at"),)

    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    org_id: Mapped[str] = mapped_column(ForeignKey("organisations.id", ondelete="CASCADE"), index=True)
    job_id: Mapped[str] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"))
    request: Mapped[dict[str, Any]]
    summary: Mapped[dict[str, Any]]
    aligned_csv: Mapped[bytes | None] = mapped_column(LargeBinary, deferred=True)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
