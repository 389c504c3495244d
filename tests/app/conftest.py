"""Fixtures of the service's data layer: real databases, SQLite and PostgreSQL.

``db_url`` is parametrised over both backends: a temporary SQLite file, and a fresh schema of the
machine's PostgreSQL (``VBI_TEST_POSTGRES_URL``, default ``postgresql+psycopg://postgres@127.0.0.1:5432/test``)
dropped at the end of the session. PostgreSQL tests are skipped, with the reason, when the server does not
answer. Each is migrated once per session with ``app.db.upgrade``; the ``db`` fixture empties the tables
after every test (tests commit for real: the race tests need several connections).
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import pytest
from sqlalchemy import Engine, text
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker

from app import db as dbmod
from app.models import Base, Organisation, Video
from app.repositories import create_video
from app.storage import video_key
from pipeline.video import VideoInfo

PG_URL = os.environ.get("VBI_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test")
BACKENDS = ["sqlite", "postgresql"]
INFO = VideoInfo(width=640, height=360, fps=30.0, frames=60, duration_s=2.0, codec="h264", rotation=0)


@pytest.fixture(scope="session")
def pg_url() -> str:
    """The PostgreSQL test database's URL; the test is skipped when the server does not answer."""
    reason = _pg_unreachable(PG_URL)
    if reason:
        pytest.skip(f"PostgreSQL at {make_url(PG_URL).render_as_string()} is unreachable: {reason}")
    return PG_URL


@lru_cache(maxsize=4)
def _pg_unreachable(url: str) -> str | None:
    """None if the server answers, else why not (asked once per URL and session)."""
    import psycopg

    u = make_url(url)
    try:
        conn = psycopg.connect(
            host=u.host or "127.0.0.1",
            port=u.port or 5432,
            user=u.username or "postgres",
            password=u.password,
            dbname=u.database or "postgres",
            connect_timeout=3,
        )
    except Exception as e:  # any failure to connect is a reason to skip
        return str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
    conn.close()
    return None


@contextmanager
def pg_schema(base_url: str) -> Iterator[str]:
    """A fresh, empty schema in the PostgreSQL database: the URL whose search_path is it (dropped after)."""
    name = f"vbi_test_{secrets.token_hex(6)}"
    admin = dbmod.make_engine(base_url)
    try:
        with admin.begin() as conn:
            conn.execute(text(f'CREATE SCHEMA "{name}"'))
        yield (
            make_url(base_url)
            .update_query_dict({"options": f"-csearch_path={name}"})
            .render_as_string(hide_password=False)
        )
    finally:
        with admin.begin() as conn:
            conn.execute(text(f'DROP SCHEMA IF EXISTS "{name}" CASCADE'))
        admin.dispose()


@contextmanager
def empty_database(backend: str, tmp_dir: Path) -> Iterator[str]:
    """The URL of a new, empty database of ``backend`` ("sqlite" or "postgresql")."""
    if backend == "sqlite":
        yield f"sqlite:///{tmp_dir / f'vbi-{secrets.token_hex(4)}.sqlite3'}"
        return
    reason = _pg_unreachable(PG_URL)
    if reason:
        pytest.skip(f"PostgreSQL at {make_url(PG_URL).render_as_string()} is unreachable: {reason}")
    with pg_schema(PG_URL) as url:
        yield url


@pytest.fixture(params=BACKENDS)
def empty_db_url(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    """A fresh, never migrated database, per test."""
    with empty_database(request.param, tmp_path) as url:
        yield url


@pytest.fixture(scope="session", params=BACKENDS)
def db_url(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A migrated database, shared by the tests of one backend."""
    with empty_database(request.param, tmp_path_factory.mktemp("db")) as url:
        dbmod.upgrade(url)
        yield url


@pytest.fixture(scope="session")
def engine(db_url: str) -> Iterator[Engine]:
    eng = dbmod.make_engine(db_url)
    yield eng
    eng.dispose()


@pytest.fixture
def db(engine: Engine) -> Iterator[sessionmaker[Session]]:
    """A session factory on the migrated database; every table is emptied after the test."""
    yield dbmod.make_sessionmaker(engine)
    with engine.begin() as conn:
        for table in reversed(Base.metadata.sorted_tables):
            conn.execute(table.delete())


@pytest.fixture
def session(db: sessionmaker[Session]) -> Iterator[Session]:
    """One session; the test commits when it wants other connections to see its writes."""
    s = db()
    yield s
    s.rollback()
    s.close()


@dataclass
class Factory:
    """Rows for tests: organisations and videos, flushed in the given session."""

    session: Session

    def org(self, name: str | None = None) -> Organisation:
        org = Organisation(name=name or f"org-{secrets.token_hex(4)}")
        self.session.add(org)
        self.session.flush()
        return org

    def video(self, org: Organisation, filename: str = "clip.mp4") -> Video:
        from app.models import new_id

        vid = new_id()
        return create_video(
            self.session,
            org.id,
            video_id=vid,
            storage_key=video_key(org.id, vid),
            size_bytes=1234,
            sha256="0" * 64,
            info=INFO,
            filename=filename,
        )


@pytest.fixture
def make(session: Session) -> Factory:
    return Factory(session)


@pytest.fixture
def run_threads() -> Callable[..., list]:
    """``run_threads(fn, n)``: ``fn(i)`` in ``n`` threads started together; their results, in order."""
    import threading

    def run(fn: Callable[[int], object], n: int) -> list:
        barrier = threading.Barrier(n)
        results: list = [None] * n
        errors: list[BaseException] = []

        def target(i: int) -> None:
            try:
                barrier.wait(timeout=30)
                results[i] = fn(i)
            except BaseException as e:
                errors.append(e)

        threads = [threading.Thread(target=target, args=(i,)) for i in range(n)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=120)
        if errors:
            raise errors[0]
        return results

    return run
