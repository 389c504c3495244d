"""``app.settings``: defaults, the ``VBI_`` environment, derived values and their checks."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest
from pydantic import ValidationError

from app.settings import Settings, get_settings


@pytest.fixture(autouse=True)
def _no_vbi_env(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """No ``VBI_*`` variable of the caller's environment leaks into these tests."""

    for name in list(os.environ):
        if name.upper().startswith("VBI_"):
            monkeypatch.delenv(name)
    get_settings.cache_clear()
    yield
    get_settings.cache_clear()


def test_defaults(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    s = Settings()
    assert s.data_dir == tmp_path.resolve() / "vbi-data"
    assert s.database_url == f"sqlite:///{(tmp_path.resolve() / 'vbi-data' / 'vbi.sqlite3').as_posix()}"
    assert s.broker_url is None
    assert s.bootstrap_api_key is None
    assert s.max_upload_bytes == 4 * 2**30
    assert s.privacy_model is None
    assert (s.job_soft_time_limit_s, s.job_hard_time_limit_s) == (3600, 3900)
    assert s.broker_visibility_timeout_s == 7200
    assert s.worker_max_memory_mb == 4096
    assert s.max_job_attempts == 3
    assert s.retention_days == 30
    assert (s.api_host, s.api_port) == ("127.0.0.1", 8000)
    assert s.storage_dir == s.data_dir / "files"
    assert s.broker_dir == s.data_dir / "valkey"


def test_environment_with_prefix(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("VBI_DATA_DIR", str(tmp_path / "d"))
    monkeypatch.setenv("VBI_BROKER_URL", "redis://127.0.0.1:6379/3")
    monkeypatch.setenv("VBI_BOOTSTRAP_API_KEY", "vbi_secret-bootstrap-key-123")
    monkeypatch.setenv("VBI_MAX_UPLOAD_BYTES", "1000")
    monkeypatch.setenv("VBI_API_PORT", "9001")
    s = Settings()
    assert s.data_dir == (tmp_path / "d").resolve()
    assert s.database_url.endswith("/d/vbi.sqlite3")  # derived from the data dir
    assert s.broker_url == "redis://127.0.0.1:6379/3"
    assert s.bootstrap_api_key is not None
    assert s.bootstrap_api_key.get_secret_value() == "vbi_secret-bootstrap-key-123"
    assert "secret-bootstrap" not in repr(s)  # never printed
    assert (s.max_upload_bytes, s.api_port) == (1000, 9001)


def test_explicit_database_url_wins(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("VBI_DATABASE_URL", "postgresql://u@db/vbi")
    assert Settings().database_url == "postgresql://u@db/vbi"


def test_overrides_and_isolated(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("VBI_MAX_JOB_ATTEMPTS", "7")
    monkeypatch.setenv("VBI_RETENTION_DAYS", "2")
    s = Settings(data_dir=tmp_path, retention_days=5)
    assert (s.data_dir, s.retention_days, s.max_job_attempts) == (tmp_path.resolve(), 5, 7)
    iso = Settings.isolated(data_dir=tmp_path)
    assert isinstance(iso, Settings)
    assert (iso.max_job_attempts, iso.retention_days) == (3, 30)  # the environment is ignored


@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        ({"broker_visibility_timeout_s": 3900}, "broker_visibility_timeout_s"),
        ({"job_hard_time_limit_s": 8000}, "broker_visibility_timeout_s"),
        ({"job_hard_time_limit_s": 3000}, "job_hard_time_limit_s"),
        ({"retention_days": -1}, "retention_days"),
        ({"max_upload_bytes": 0}, "max_upload_bytes"),
        ({"max_job_attempts": 0}, "max_job_attempts"),
        ({"api_port": 70000}, "api_port"),
    ],
)
def test_invalid_values_are_refused(overrides: dict, field: str) -> None:
    with pytest.raises(ValidationError, match=field):
        Settings.isolated(**overrides)


def test_visibility_timeout_from_environment_checked(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("VBI_BROKER_VISIBILITY_TIMEOUT_S", "60")
    with pytest.raises(ValidationError, match="broker_visibility_timeout_s must be greater"):
        Settings()


def test_get_settings_is_cached(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("VBI_DATA_DIR", str(tmp_path / "a"))
    first = get_settings()
    monkeypatch.setenv("VBI_DATA_DIR", str(tmp_path / "b"))
    assert get_settings() is first
    get_settings.cache_clear()
    assert get_settings().data_dir == (tmp_path / "b").resolve()
