"""The data layer on real databases (SQLite and PostgreSQL): migrations, API keys, organisation
isolation, idempotent job creation, exclusive claims, cancel, requeue with an attempt limit, results."""

from __future__ import annotations

import json
import subprocess
import sys
import zlib
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest
import sqlalchemy as sa
from sqlalchemy.orm import Session, sessionmaker

from app import db as dbmod
from app import keys
from app import repositories as repo
from app.models import ApiKey, Job, JobResult, Organisation, Video, utcnow

from .conftest import Factory

SPEC = {"version": 1, "bridge_points": [{"id": "p1", "pixel": [10, 20]}], "reference_points": []}


# --- engines and migrations -------------------------------------------------------------------------


def test_url_normalisation() -> None:
    assert dbmod.normalize_url("postgresql://u@h/d").drivername == "postgresql+psycopg"
    assert dbmod.normalize_url("postgres://u@h/d").drivername == "postgresql+psycopg"
    assert dbmod.normalize_url("postgresql+psycopg://u@h/d").drivername == "postgresql+psycopg"
    assert dbmod.normalize_url("sqlite:///x.db").drivername == "sqlite"


def test_sqlite_connection_settings(tmp_path: Path) -> None:
    engine = dbmod.make_engine(f"sqlite:///{tmp_path / 'sub' / 'x.sqlite3'}")
    try:
        with engine.connect() as conn:
            assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
            assert conn.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
            assert conn.exec_driver_sql("PRAGMA busy_timeout").scalar() >= 10_000
    finally:
        engine.dispose()
    assert (tmp_path / "sub" / "x.sqlite3").is_file()  # the directory was created


def test_postgresql_plain_url_uses_psycopg(pg_url: str) -> None:
    engine = dbmod.make_engine(pg_url.replace("postgresql+psycopg://", "postgresql://"))
    try:
        assert engine.dialect.driver == "psycopg"
        with engine.connect() as conn:
            assert conn.execute(sa.text("SELECT 1")).scalar() == 1
    finally:
        engine.dispose()


def test_migrations_directory_is_found() -> None:
    d = dbmod.migrations_dir()
    assert (d / "env.py").is_file() and (d / "script.py.mako").is_file()
    assert any(p.name.startswith("0001") for p in (d / "versions").glob("*.py"))
    assert dbmod.head_revision() == "0003"  # 0002: the dashboard's sessions; 0003: cameras, comparisons


def test_upgrade_builds_the_models_schema_and_is_idempotent(empty_db_url: str) -> None:
    assert dbmod.current_revision(empty_db_url) is None
    dbmod.upgrade(empty_db_url)
    assert dbmod.current_revision(empty_db_url) == dbmod.head_revision()
    assert dbmod.schema_differences(empty_db_url) == []

    engine = dbmod.make_engine(empty_db_url)
    try:
        inspector = sa.inspect(engine)
        assert set(inspector.get_table_names()) == {
            *(t.name for t in Video.metadata.sorted_tables),
            "alembic_version",
        }
        # compare_metadata does not look at CHECK constraints: the names must match the models'
        checks = {c["name"] for c in inspector.get_check_constraints("jobs")}
        assert checks == {"ck_jobs_status", "ck_jobs_progress"}
        with engine.begin() as conn:
            conn.execute(sa.insert(Organisation).values(id="a" * 32, name="kept", created_at=utcnow()))
    finally:
        engine.dispose()

    dbmod.upgrade(empty_db_url)  # a second upgrade changes nothing
    assert dbmod.current_revision(empty_db_url) == dbmod.head_revision()
    assert dbmod.schema_differences(empty_db_url) == []
    engine = dbmod.make_engine(empty_db_url)
    try:
        with engine.connect() as conn:
            assert conn.execute(sa.select(Organisation.name)).scalars().all() == ["kept"]
    finally:
        engine.dispose()


def test_downgrade_and_upgrade_again(empty_db_url: str) -> None:
    from alembic import command

    dbmod.upgrade(empty_db_url)
    command.downgrade(dbmod._alembic_config(empty_db_url), "base")
    assert dbmod.current_revision(empty_db_url) is None
    dbmod.upgrade(empty_db_url)
    assert dbmod.schema_differences(empty_db_url) == []


def test_concurrent_upgrades_leave_one_migrated_database(empty_db_url: str) -> None:
    code = "import sys; from app.db import upgrade; upgrade(sys.argv[1])"
    root = Path(__file__).resolve().parents[2]
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", code, empty_db_url], cwd=root, stderr=subprocess.PIPE, text=True
        )
        for _ in range(3)
    ]
    errors = [p.communicate(timeout=120)[1] for p in procs]
    assert [p.returncode for p in procs] == [0, 0, 0], errors
    assert dbmod.current_revision(empty_db_url) == dbmod.head_revision()
    assert dbmod.schema_differences(empty_db_url) == []


def test_session_scope_commits_and_rolls_back(db: sessionmaker[Session]) -> None:
    with dbmod.session_scope(db) as s:
        s.add(Organisation(name="committed"))
    with pytest.raises(RuntimeError), dbmod.session_scope(db) as s:
        s.add(Organisation(name="rolled-back"))
        s.flush()
        raise RuntimeError
    with db() as s:
        assert s.scalars(sa.select(Organisation.name)).all() == ["committed"]


def test_timestamps_are_aware_utc(db: sessionmaker[Session]) -> None:
    local = datetime(2024, 5, 6, 9, 30, tzinfo=UTC).astimezone(__import__("zoneinfo").ZoneInfo("Asia/Tokyo"))
    with dbmod.session_scope(db) as s:
        s.add(Organisation(id="b" * 32, name="tz", created_at=local))
    with db() as s:
        got = s.scalar(sa.select(Organisation.created_at))
        assert got.tzinfo is not None and got.utcoffset() == timedelta(0)
        assert got == datetime(2024, 5, 6, 9, 30, tzinfo=UTC)
    with pytest.raises(sa.exc.StatementError, match="naive datetime"), dbmod.session_scope(db) as s:
        s.add(Organisation(name="naive", created_at=datetime(2024, 1, 1)))


def test_foreign_keys_are_enforced(session: Session) -> None:
    session.add(ApiKey(org_id="f" * 32, prefix="vbi_x", key_hash="0" * 64))
    with pytest.raises(sa.exc.IntegrityError):
        session.flush()


def test_job_status_check_constraint(session: Session, make: Factory) -> None:
    video = make.video(make.org())
    job, _ = repo.create_job(session, video.org_id, video.id, SPEC)
    with pytest.raises(sa.exc.IntegrityError):
        session.execute(sa.update(Job).where(Job.id == job.id).values(status="lost"))


# --- API keys -------------------------------------------------------------------------------------------


def test_generated_keys() -> None:
    a, b = keys.generate_api_key(), keys.generate_api_key()
    assert a != b and a.startswith("vbi_") and len(a) == 47
    assert keys.hash_api_key(a) == keys.hash_api_key(a) != keys.hash_api_key(b)
    assert len(keys.hash_api_key(a)) == 64


def test_create_and_authenticate(session: Session) -> None:
    org, key = keys.create_key(session, "acme", name="ci")
    org2, key2 = keys.create_key(session, "acme")
    assert org2.id == org.id and key2 != key
    assert session.scalar(sa.select(sa.func.count()).select_from(Organisation)) == 1
    assert keys.authenticate(session, key).id == org.id
    assert keys.authenticate(session, key2).id == org.id
    row = session.scalar(sa.select(ApiKey).where(ApiKey.name == "ci"))
    assert row.prefix == key[:12] and row.key_hash == keys.hash_api_key(key)
    stored = json.dumps([str(v) for v in session.execute(sa.select(ApiKey.__table__)).all()])
    assert key not in stored and key2 not in stored  # only hashes are stored


@pytest.mark.parametrize("bad", ["", "vbi_", "x" * 600, "vbi_nope-nope-nope-nope-nope-nope-nope-nope-nop"])
def test_unknown_keys_fail(session: Session, bad: str) -> None:
    keys.create_key(session, "acme")
    assert keys.authenticate(session, bad) is None


def test_a_key_with_the_same_prefix_fails(session: Session) -> None:
    _, key = keys.create_key(session, "acme")
    forged = key[:12] + ("A" if key[12] != "A" else "B") + key[13:]
    assert keys.authenticate(session, forged) is None


def test_revoked_keys_fail(session: Session) -> None:
    org, key = keys.create_key(session, "acme")
    other, _ = keys.create_key(session, "other")
    row = keys.list_keys(session, org.id)[0]
    assert keys.revoke_key(session, other.id, row.id) is False  # not the other organisation's to revoke
    assert keys.authenticate(session, key) is not None
    assert keys.revoke_key(session, org.id, row.id) is True
    assert keys.revoke_key(session, org.id, row.id) is False
    assert keys.authenticate(session, key) is None
    assert keys.org_has_key(session, "acme") is False
    assert keys.org_has_key(session, "other") is True
    assert keys.org_has_key(session, "nobody") is False


def test_last_used_at_written_at_most_once_a_minute(session: Session) -> None:
    _, key = keys.create_key(session, "acme")
    t0 = datetime(2030, 1, 1, 12, 0, tzinfo=UTC)

    def last_used() -> datetime | None:
        return session.scalar(sa.select(ApiKey.last_used_at))

    assert last_used() is None
    keys.authenticate(session, key, now=t0)
    assert last_used() == t0
    keys.authenticate(session, key, now=t0 + timedelta(seconds=59))
    assert last_used() == t0
    keys.authenticate(session, key, now=t0 + timedelta(seconds=61))
    assert last_used() == t0 + timedelta(seconds=61)


def test_bootstrap_key_is_idempotent(db: sessionmaker[Session]) -> None:
    key = "vbi_bootstrap-" + "k" * 20
    for _ in range(3):
        with dbmod.session_scope(db) as s:
            org = keys.ensure_bootstrap_key(s, key)
            assert org.name == "default"
    with dbmod.session_scope(db) as s:
        assert s.scalar(sa.select(sa.func.count()).select_from(ApiKey)) == 1
        assert s.scalar(sa.select(sa.func.count()).select_from(Organisation)) == 1
        assert keys.authenticate(s, key).name == "default"
        assert keys.org_has_key(s, "default")
        # a second key for `default` (e.g. from `vbi keys create`) is fine alongside
        keys.create_key(s, "default")
        keys.ensure_bootstrap_key(s, key)
        assert len(keys.list_keys(s, org.id)) == 2


def test_bootstrap_key_checks(session: Session) -> None:
    with pytest.raises(ValueError, match="at least 16"):
        keys.ensure_bootstrap_key(session, "short")
    _, key = keys.create_key(session, "acme")
    with pytest.raises(ValueError, match="another organisation"):
        keys.ensure_bootstrap_key(session, key)


def test_concurrent_bootstrap_makes_one_organisation(db: sessionmaker[Session], run_threads) -> None:
    key = "vbi_bootstrap-" + "c" * 20

    def boot(_: int) -> str:
        with dbmod.session_scope(db) as s:
            return keys.ensure_bootstrap_key(s, key).id

    assert len(set(run_threads(boot, 6))) == 1
    with db() as s:
        assert s.scalar(sa.select(sa.func.count()).select_from(ApiKey)) == 1


# --- videos and organisation isolation ------------------------------------------------------------------


def test_videos_are_seen_only_by_their_organisation(session: Session, make: Factory) -> None:
    a, b = make.org("a"), make.org("b")
    videos = [make.video(a, filename=f"{i}.mp4") for i in range(5)]
    vb = make.video(b)
    assert repo.get_video(session, a.id, videos[0].id).filename == "0.mp4"
    assert repo.get_video(session, b.id, videos[0].id) is None  # like a missing one
    assert repo.get_video(session, a.id, "0" * 32) is None
    page = repo.list_videos(session, a.id, limit=2)
    assert (page.total, len(page.items), page.next_offset) == (5, 2, 2)
    last = repo.list_videos(session, a.id, limit=2, offset=4)
    assert (len(last.items), last.next_offset) == (1, None)
    all_a = repo.list_videos(session, a.id, limit=100).items
    assert {v.id for v in all_a} == {v.id for v in videos}
    assert [v.created_at for v in all_a] == sorted((v.created_at for v in all_a), reverse=True)
    assert [v.id for v in repo.list_videos(session, b.id).items] == [vb.id]
    assert repo.delete_video(session, b.id, videos[0].id) is None
    assert repo.get_video(session, a.id, videos[0].id) is not None


def test_video_row(session: Session, make: Factory) -> None:
    v = make.video(make.org(), filename="x" * 300)
    assert len(v.filename) == 255
    assert v.info() == {
        "width": 640,
        "height": 360,
        "fps": 30.0,
        "frames": 60,
        "duration_s": 2.0,
        "codec": "h264",
        "rotation": 0,
    }
    big = repo.create_video(
        session, v.org_id, storage_key="k", size_bytes=5 * 2**30, sha256="1" * 64, info=_Info()
    )
    session.commit()
    assert repo.get_video(session, v.org_id, big.id).size_bytes == 5 * 2**30  # BIGINT


class _Info:
    width, height, fps, frames, duration_s, codec, rotation = 1920, 1080, 59.94, 600, 10.01, "hevc", 90


def test_delete_video_cascades(session: Session, make: Factory) -> None:
    org = make.org()
    video, keep = make.video(org), make.video(org)
    j1, _ = repo.create_job(session, org.id, video.id, SPEC)
    j2, _ = repo.create_job(session, org.id, video.id, SPEC)
    j3, _ = repo.create_job(session, org.id, keep.id, SPEC)
    repo.store_result(session, j1.id, {"version": 1}, {"displacement.csv": b"a", "tracks_px.csv": b"b"})
    session.commit()
    gone = repo.delete_video(session, org.id, video.id)
    session.commit()
    assert gone is not None and gone.storage_key == video.storage_key
    assert sorted(gone.job_ids) == sorted([j1.id, j2.id])
    assert repo.get_video(session, org.id, video.id) is None
    assert repo.get_job(session, org.id, j1.id) is None
    assert repo.get_result(session, org.id, j1.id) is None
    assert repo.get_job(session, org.id, j3.id) is not None
    assert repo.delete_video(session, org.id, video.id) is None


def test_database_cascade_on_delete(session: Session, make: Factory) -> None:
    """Deleting a video row directly (no repository) also removes its jobs and results."""
    org = make.org()
    video = make.video(org)
    job, _ = repo.create_job(session, org.id, video.id, SPEC)
    repo.store_result(session, job.id, {}, {"displacement.csv": b"a", "tracks_px.csv": b"b"})
    session.commit()
    session.execute(sa.delete(Video).where(Video.id == video.id))
    session.commit()
    assert session.scalar(sa.select(sa.func.count()).select_from(Job)) == 0
    assert session.scalar(sa.select(sa.func.count()).select_from(JobResult)) == 0


# --- jobs: creation and idempotency -------------------------------------------------------------------


def test_create_and_get_job(session: Session, make: Factory) -> None:
    a, b = make.org(), make.org()
    video = make.video(a)
    job, created = repo.create_job(session, a.id, video.id, SPEC)
    assert created
    assert (job.status, job.progress, job.attempts, job.revision) == ("queued", 0, 0, 1)
    assert job.cancel_requested is False
    assert job.spec == SPEC and job.error is None and job.started_at is None
    session.commit()
    assert repo.get_job(session, a.id, job.id).spec == SPEC
    assert repo.get_job(session, b.id, job.id) is None
    with pytest.raises(repo.NotFound):
        repo.create_job(session, b.id, video.id, SPEC)  # another organisation's video
    with pytest.raises(repo.NotFound):
        repo.create_job(session, a.id, "0" * 32, SPEC)


def test_no_job_on_a_video_whose_clip_was_deleted(session: Session, make: Factory) -> None:
    video = make.video(make.org())
    assert repo.mark_raw_deleted(session, video.id) is True
    assert repo.mark_raw_deleted(session, video.id) is False
    with pytest.raises(repo.VideoUnavailable):
        repo.create_job(session, video.org_id, video.id, SPEC)


def test_idempotency_key_rules(session: Session, make: Factory) -> None:
    a, b = make.org(), make.org()
    va, vb = make.video(a), make.video(b)
    first, created = repo.create_job(session, a.id, va.id, SPEC, idempotency_key="k1")
    session.commit()
    assert created
    again, created = repo.create_job(session, a.id, va.id, json.loads(json.dumps(SPEC)), idempotency_key="k1")
    assert (again.id, created) == (first.id, False)
    with pytest.raises(repo.IdempotencyConflict) as err:
        repo.create_job(session, a.id, va.id, {**SPEC, "frame": 3}, idempotency_key="k1")
    assert err.value.job_id == first.id
    with pytest.raises(repo.IdempotencyConflict):
        repo.create_job(session, a.id, make.video(a).id, SPEC, idempotency_key="k1")  # other video
    other_org, created = repo.create_job(session, b.id, vb.id, SPEC, idempotency_key="k1")
    assert created and other_org.id != first.id  # keys are per organisation
    plain1, _ = repo.create_job(session, a.id, va.id, SPEC)
    plain2, _ = repo.create_job(session, a.id, va.id, SPEC)
    assert plain1.id != plain2.id  # no key: a new job each time
    assert repo.request_hash(va.id, {"b": 1, "a": 2}) == repo.request_hash(va.id, {"a": 2, "b": 1})


def test_concurrent_requests_with_one_key_make_one_job(
    db: sessionmaker[Session], make: Factory, run_threads
) -> None:
    video = make.video(make.org())
    make.session.commit()

    def create(_: int) -> str:
        with dbmod.session_scope(db) as s:
            return repo.create_job(s, video.org_id, video.id, SPEC, idempotency_key="same")[0].id

    assert len(set(run_threads(create, 8))) == 1
    with db() as s:
        assert s.scalar(sa.select(sa.func.count()).select_from(Job)) == 1


def test_list_jobs(session: Session, make: Factory) -> None:
    a, b = make.org(), make.org()
    v1, v2 = make.video(a), make.video(a)
    jobs = [repo.create_job(session, a.id, v, SPEC)[0] for v in (v1.id, v1.id, v2.id)]
    repo.create_job(session, b.id, make.video(b).id, SPEC)
    repo.claim(session, jobs[0].id)
    session.commit()
    assert repo.list_jobs(session, a.id).total == 3
    assert [j.id for j in repo.list_jobs(session, a.id, status="running").items] == [jobs[0].id]
    assert repo.list_jobs(session, a.id, status=["queued", "running"]).total == 3
    assert {j.id for j in repo.list_jobs(session, a.id, video_id=v1.id).items} == {jobs[0].id, jobs[1].id}
    assert repo.list_jobs(session, a.id, video_id=v2.id, status="running").total == 0
    assert repo.list_jobs(session, b.id, video_id=v1.id).total == 0
    page = repo.list_jobs(session, a.id, limit=2, offset=2)
    assert (page.total, len(page.items), page.next_offset) == (3, 1, None)
    with pytest.raises(ValueError, match="unknown job status"):
        repo.list_jobs(session, a.id, status="lost")


# --- jobs: the workers' side ------------------------------------------------------------------------


def _job(session: Session, make: Factory) -> Job:
    video = make.video(make.org())
    job, _ = repo.create_job(session, video.org_id, video.id, SPEC)
    session.commit()
    return job


def test_claim_once(session: Session, make: Factory) -> None:
    job = _job(session, make)
    assert repo.claim(session, job.id) is True
    session.commit()
    assert repo.claim(session, job.id) is False
    assert repo.claim(session, "0" * 32) is False
    got = repo.get_job(session, job.org_id, job.id)
    assert (got.status, got.attempts, got.revision) == ("running", 1, 2)
    assert got.started_at is not None and got.started_at.tzinfo is not None
    worker_view = repo.job_for_worker(session, job.id)
    assert worker_view is not None and worker_view[1].id == job.video_id and worker_view[0].spec == SPEC


@pytest.mark.parametrize("round_", range(3))
def test_claim_is_exclusive_under_a_race(
    db: sessionmaker[Session], make: Factory, run_threads, round_: int
) -> None:
    jobs = [_job(make.session, make) for _ in range(3)]
    for job in jobs:

        def claim(_: int, job_id: str = job.id) -> bool:
            with dbmod.session_scope(db) as s:
                return repo.claim(s, job_id)

        won = run_threads(claim, 8)
        assert won.count(True) == 1, won
        with db() as s:
            assert s.get(Job, job.id).attempts == 1


def test_claim_respects_max_attempts(session: Session, make: Factory) -> None:
    job = _job(session, make)
    session.execute(sa.update(Job).where(Job.id == job.id).values(attempts=3))
    assert repo.claim(session, job.id, max_attempts=3) is False
    assert repo.claim(session, job.id, max_attempts=4) is True


def test_progress_and_revision(session: Session, make: Factory) -> None:
    job = _job(session, make)
    assert repo.update_progress(session, job.id, "track", 0.5) is False  # not running yet
    repo.claim(session, job.id)
    assert repo.update_progress(session, job.id, "track", 0.25) is True
    assert repo.update_progress(session, job.id, "track", 7.0, attempt=1) is True
    got = repo.get_job(session, job.org_id, job.id)
    assert (got.stage, got.progress, got.revision) == ("track", 1.0, 4)  # clipped; one revision per change
    assert repo.update_progress(session, job.id, "track", 0.5, attempt=2) is False  # another attempt's
    assert repo.get_job(session, job.org_id, job.id).revision == 4


def test_finish(session: Session, make: Factory) -> None:
    job = _job(session, make)
    repo.claim(session, job.id)
    with pytest.raises(ValueError, match="final status"):
        repo.finish(session, job.id, "running")
    assert repo.finish(session, job.id, "succeeded", attempt=2) is False
    assert repo.finish(session, job.id, "succeeded", attempt=1) is True
    assert repo.finish(session, job.id, "failed") is False  # once finished, stays so
    assert repo.update_progress(session, job.id, "track", 0.1) is False
    session.commit()
    got = repo.get_job(session, job.org_id, job.id)
    assert (got.status, got.progress, got.error) == ("succeeded", 1.0, None)
    video = repo.get_video(session, job.org_id, job.video_id)
    assert video.last_job_finished_at == got.finished_at


def test_failure_keeps_the_problem(session: Session, make: Factory) -> None:
    job = _job(session, make)
    repo.claim(session, job.id)
    p = repo.problem("not-a-video", "Not a video", "clip.mp4: no video stream", 422)
    assert repo.finish(session, job.id, "failed", p)
    session.commit()
    assert repo.get_job(session, job.org_id, job.id).error == p


def test_cancel_a_queued_job(session: Session, make: Factory) -> None:
    job = _job(session, make)
    other = make.org()
    assert repo.request_cancel(session, other.id, job.id) is None
    got = repo.request_cancel(session, job.org_id, job.id)
    assert got.status == "cancelled" and got.finished_at is not None
    assert repo.claim(session, job.id) is False  # its message, when it comes, does nothing
    assert repo.is_cancel_requested(session, job.id)


def test_cancel_a_running_job(session: Session, make: Factory) -> None:
    job = _job(session, make)
    repo.claim(session, job.id)
    session.commit()
    assert repo.is_cancel_requested(session, job.id) is False
    got = repo.request_cancel(session, job.org_id, job.id)
    session.commit()
    assert (got.status, got.cancel_requested, got.revision) == ("running", True, 3)
    assert repo.is_cancel_requested(session, job.id) is True
    assert repo.request_cancel(session, job.org_id, job.id).revision == 3  # asked already: no change
    assert repo.finish(session, job.id, "cancelled", attempt=1)
    assert repo.get_job(session, job.org_id, job.id).status == "cancelled"
    assert repo.is_cancel_requested(session, "0" * 32) is True  # a deleted job: stop


def test_cancel_a_finished_job_changes_nothing(session: Session, make: Factory) -> None:
    job = _job(session, make)
    repo.claim(session, job.id)
    repo.finish(session, job.id, "succeeded")
    before = repo.get_job(session, job.org_id, job.id).revision
    got = repo.request_cancel(session, job.org_id, job.id)
    assert (got.status, got.cancel_requested, got.revision) == ("succeeded", False, before)


def _age(session: Session, job_id: str, seconds: float) -> None:
    session.execute(
        sa.update(Job).where(Job.id == job_id).values(updated_at=utcnow() - timedelta(seconds=seconds))
    )


def test_requeue_candidates(session: Session, make: Factory) -> None:
    lost_message, fresh, dead_worker, alive, finished = (_job(session, make) for _ in range(5))
    for j in (dead_worker, alive, finished):
        repo.claim(session, j.id)
    repo.finish(session, finished.id, "succeeded")
    for j in (lost_message, dead_worker, finished):
        _age(session, j.id, 3600)
    session.commit()

    cutoff = utcnow() - timedelta(minutes=10)
    ids = repo.requeue_candidates(session, cutoff, max_attempts=3)
    session.commit()
    assert sorted(ids) == sorted([lost_message.id, dead_worker.id])
    status = {j.id: repo.get_job(session, j.org_id, j.id) for j in (lost_message, fresh, dead_worker, alive)}
    assert status[lost_message.id].status == "queued"
    assert status[lost_message.id].updated_at > cutoff  # touched: the next sweep waits another period
    assert status[dead_worker.id].status == "queued" and status[dead_worker.id].started_at is None
    assert status[alive.id].status == "running"
    assert repo.requeue_candidates(session, cutoff, max_attempts=3) == []  # nothing twice
    assert repo.claim(session, dead_worker.id) is True
    assert repo.get_job(session, dead_worker.org_id, dead_worker.id).attempts == 2


def test_a_clip_that_kills_its_worker_fails_after_max_attempts(session: Session, make: Factory) -> None:
    job = _job(session, make)
    for attempt in (1, 2, 3):
        assert repo.claim(session, job.id, max_attempts=3) is True
        repo.update_progress(session, job.id, "track", 0.3, attempt=attempt)
        _age(session, job.id, 3600)  # ... and the worker dies
        session.commit()
        ids = repo.requeue_candidates(session, utcnow() - timedelta(minutes=10), max_attempts=3)
        session.commit()
        assert ids == ([job.id] if attempt < 3 else [])
    got = repo.get_job(session, job.org_id, job.id)
    assert got.status == "failed" and got.finished_at is not None
    assert got.error["type"].endswith("/worker-lost")
    assert got.error["detail"].startswith("the clip stopped its worker 3 times")
    assert repo.claim(session, job.id) is False


def test_a_dead_worker_with_a_cancel_request_ends_cancelled(session: Session, make: Factory) -> None:
    job = _job(session, make)
    repo.claim(session, job.id)
    repo.request_cancel(session, job.org_id, job.id)
    _age(session, job.id, 3600)
    assert repo.requeue_candidates(session, utcnow() - timedelta(minutes=1), max_attempts=3) == []
    assert repo.get_job(session, job.org_id, job.id).status == "cancelled"


def test_separate_heartbeat_timeout(session: Session, make: Factory) -> None:
    job = _job(session, make)
    repo.claim(session, job.id)
    _age(session, job.id, 120)
    now = utcnow()
    assert repo.requeue_candidates(session, now - timedelta(hours=1), max_attempts=3) == []
    ids = repo.requeue_candidates(
        session, now - timedelta(hours=1), running_older_than=now - timedelta(minutes=1), max_attempts=3
    )
    assert ids == [job.id]


# --- results ------------------------------------------------------------------------------------------


def test_result_round_trip(session: Session, make: Factory) -> None:
    job = _job(session, make)
    other = make.org()
    displacement = b"t_s,p1_dx_mm,p1_dy_mm,p1_valid\n" + b"0.033,0.1,0.2,1\n" * 5000
    tracks = b"t_s,p1_x_px\n" + b"0.1,2\n" * 100
    npz = bytes(range(256)) * 40
    summary = {"version": 1, "scale_mm_per_px": 0.5, "points": [{"id": "p1"}]}
    repo.store_result(
        session,
        job.id,
        summary,
        {"displacement.csv": displacement, "tracks_px.csv": tracks, "spectrogram.npz": npz},
    )
    session.commit()
    session.expunge_all()

    res = repo.get_result(session, job.org_id, job.id)
    assert res.summary == summary
    assert res.get_file("displacement.csv") == displacement and res.get_file("vehicle.csv") is None
    assert repo.get_result_file(session, job.org_id, job.id, "displacement.csv") == displacement
    assert repo.get_result_file(session, job.org_id, job.id, "tracks_px.csv") == tracks
    assert repo.get_result_file(session, job.org_id, job.id, "spectrogram.npz") == npz
    assert repo.get_result_file(session, job.org_id, job.id, "vehicle.csv") is None
    assert repo.get_result(session, other.id, job.id) is None  # another organisation's: missing
    assert repo.get_result_file(session, other.id, job.id, "displacement.csv") is None
    with pytest.raises(KeyError, match="not a result file"):
        repo.get_result_file(session, job.org_id, job.id, "secrets.txt")

    blob = session.scalar(sa.select(JobResult.displacement_csv))
    assert zlib.decompress(blob) == displacement and len(blob) < len(displacement) / 10  # compressed

    repo.store_result(session, job.id, {"version": 1}, {"displacement.csv": b"new", "tracks_px.csv": b"t"})
    session.commit()
    assert repo.get_result_file(session, job.org_id, job.id, "displacement.csv") == b"new"
    assert repo.get_result_file(session, job.org_id, job.id, "spectrogram.npz") is None
    assert session.scalar(sa.select(sa.func.count()).select_from(JobResult)) == 1


def test_result_needs_the_required_files(session: Session, make: Factory) -> None:
    job = _job(session, make)
    with pytest.raises(ValueError, match=r"tracks_px\.csv"):
        repo.store_result(session, job.id, {}, {"displacement.csv": b"x"})
    with pytest.raises(KeyError):
        repo.store_result(
            session, job.id, {}, {"displacement.csv": b"x", "tracks_px.csv": b"y", "x.exe": b""}
        )


def test_result_from_a_directory(session: Session, make: Factory, tmp_path: Path) -> None:
    job = _job(session, make)
    (tmp_path / "result.json").write_text(json.dumps({"version": 1, "vehicle": None}))
    (tmp_path / "displacement.csv").write_bytes(b"d")
    (tmp_path / "tracks_px.csv").write_bytes(b"t")
    (tmp_path / "vehicle.csv").write_bytes(b"v")
    repo.store_result_dir(session, job.id, tmp_path)
    session.commit()
    assert repo.get_result(session, job.org_id, job.id).summary == {"version": 1, "vehicle": None}
    assert repo.get_result_file(session, job.org_id, job.id, "vehicle.csv") == b"v"


# --- retention -----------------------------------------------------------------------------------------


def test_retention_candidates(session: Session, make: Factory) -> None:
    org = make.org()
    old_idle, old_busy, _recent, deleted = (make.video(org) for _ in range(4))
    long_ago = utcnow() - timedelta(days=40)
    session.execute(
        sa.update(Video)
        .where(Video.id.in_([old_idle.id, old_busy.id, deleted.id]))
        .values(created_at=long_ago, last_job_finished_at=long_ago)
    )
    repo.create_job(session, org.id, old_busy.id, SPEC)  # queued: its clip is still needed
    repo.mark_raw_deleted(session, deleted.id)
    session.commit()
    got = repo.retention_candidates(session, utcnow() - timedelta(days=30))
    assert [v.id for v in got] == [old_idle.id]
