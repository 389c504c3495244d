"""The service's settings: one pydantic-settings class, read from the environment (prefix ``VBI_``).

``get_settings()`` is the process-wide instance (cached). Tests build their own with
``Settings(**overrides)`` (keyword arguments win over the environment) or
``Settings.isolated(**overrides)`` (the environment ignored), and call ``get_settings.cache_clear()``
after changing ``VBI_*`` variables.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Any, Self

from pydantic import Field, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, PydanticBaseSettingsSource, SettingsConfigDict

__all__ = ["Settings", "get_settings"]

GiB = 1 << 30


class Settings(BaseSettings):
    """Every knob of ``vbi serve``, ``vbi api`` and ``vbi worker`` (CONTRACT §1)."""

    model_config = SettingsConfigDict(env_prefix="VBI_", extra="ignore", validate_default=True)

    data_dir: Path = Field(Path("./vbi-data"), description="Database (SQLite default), files, broker data.")
    database_url: str = Field(
        "", description="SQLAlchemy URL; default: SQLite file ``vbi.sqlite3`` in ``data_dir``."
    )
    broker_url: str | None = Field(None, description="Redis/Valkey URL; None: `vbi serve`'s embedded Valkey.")
    bootstrap_api_key: SecretStr | None = Field(
        None, description="If set, `vbi serve`/`vbi api` ensure an organisation `default` with this key."
    )
    max_upload_bytes: int = Field(4 * GiB, gt=0, description="Largest accepted upload, bytes.")
    max_sensor_csv_bytes: int = Field(
        256 << 20, gt=0, description="Largest sensor record accepted for a comparison, bytes."
    )
    privacy_model: Path | None = Field(None, description="A COCO YOLO ONNX model for people detection.")
    job_soft_time_limit_s: int = Field(3600, gt=0, description="Celery soft time limit of one analysis.")
    job_hard_time_limit_s: int = Field(3900, gt=0, description="Celery hard time limit (worker killed).")
    broker_visibility_timeout_s: int = Field(
        7200, gt=0, description="Redis redelivery timeout of an unacknowledged message; > the hard limit."
    )
    job_heartbeat_timeout_s: int = Field(
        600, gt=0, description="A running job whose row was not updated for this long lost its worker."
    )
    job_requeue_after_s: int = Field(
        900, gt=0, description="A queued job untouched for this long may have lost its broker message."
    )
    requeue_sweep_s: float = Field(
        60.0, gt=0, description="Interval of the worker's periodic sweep for lost jobs, s."
    )
    worker_max_memory_mb: int = Field(4096, gt=0, description="Celery worker_max_memory_per_child, MiB.")
    max_job_attempts: int = Field(3, ge=1, description="Claims of one job before it is failed for good.")
    retention_days: int = Field(
        30, ge=0, description="Days a raw upload is kept after its last job finished (0: right after it)."
    )
    retention_sweep_s: float = Field(
        3600.0, gt=0, description="Interval of the worker's periodic purge of expired raw uploads, s."
    )
    annotate_video: bool = Field(True, description="Make the annotated MP4 of each successful job.")
    annotated_max_width_px: int = Field(1280, ge=64, description="Width limit of the annotated MP4, px.")
    privacy_every_s: float = Field(
        0.2, gt=0, description="Video time between two people/face detections in the annotated MP4, s."
    )
    progress_every_s: float = Field(
        1.0, gt=0, le=60, description="Least time between two progress writes of a running job, s."
    )
    auth_cache_s: float = Field(
        5.0, ge=0, description="Seconds an API process remembers a key that authenticated (0: off)."
    )
    api_workers: int = Field(1, ge=1, le=64, description="API processes of `vbi api` (uvicorn workers).")
    api_host: str = "127.0.0.1"
    api_port: int = Field(8000, ge=0, le=65535)

    @classmethod
    def isolated(cls, **overrides: Any) -> Self:
        """A ``Settings`` from defaults and ``overrides`` only: no environment, no dotenv file."""
        return _IsolatedSettings(**overrides)  # type: ignore[return-value]

    @field_validator("data_dir")
    @classmethod
    def _absolute(cls, v: Path) -> Path:
        return v.expanduser().resolve()

    @model_validator(mode="after")
    def _derived_and_consistent(self) -> Self:
        if not self.database_url:
            self.database_url = sqlite_url(self.data_dir / "vbi.sqlite3")
        if self.job_hard_time_limit_s <= self.job_soft_time_limit_s:
            raise ValueError("job_hard_time_limit_s must be greater than job_soft_time_limit_s")
        if self.broker_visibility_timeout_s <= self.job_hard_time_limit_s:
            raise ValueError(
                "broker_visibility_timeout_s must be greater than job_hard_time_limit_s "
                f"({self.broker_visibility_timeout_s} <= {self.job_hard_time_limit_s}): a message would be "
                "redelivered while its job still runs"
            )
        return self

    @property
    def storage_dir(self) -> Path:
        """Root of :class:`app.storage.LocalStorage`: ``data_dir/files``."""
        return self.data_dir / "files"

    @property
    def broker_dir(self) -> Path:
        """Data and append-only file of the embedded Valkey: ``data_dir/valkey``."""
        return self.data_dir / "valkey"


class _IsolatedSettings(Settings):
    """Settings that read nothing but their keyword arguments (for tests)."""

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        return (init_settings,)


def sqlite_url(path: Path) -> str:
    """The SQLAlchemy URL of an SQLite file (absolute path)."""
    return f"sqlite:///{Path(path).expanduser().resolve().as_posix()}"


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """The process's settings, read once from the environment (``get_settings.cache_clear()`` to reread)."""
    return Settings()
