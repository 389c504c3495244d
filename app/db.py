"""Database engines, sessions and migrations.

SQLite (the default, one machine) and PostgreSQL (production) behave the same for the repositories:

- SQLite runs in WAL mode (readers never block the writer), with foreign keys enforced and a busy
  timeout, so that a second writer waits for the first instead of failing. The driver's default
  transaction handling is kept on purpose: a transaction begins at the first write statement, so a
  write always takes the lock with the busy wait, and reads before it see the latest committed data (as
  PostgreSQL's READ COMMITTED does). SAVEPOINTs are therefore not used by the repositories.
- PostgreSQL goes through psycopg 3; ``postgresql://`` and ``postgres://`` URLs are rewritten to
  ``postgresql+psycopg://``.

After ``fork()`` (Celery's prefork pool) call ``engine.dispose(close=False)`` in the child, so that it
never uses a connection of its parent.

Migrations are Alembic's, run from code (no ``alembic.ini``) on the ``migrations`` directory installed
beside the ``app`` package. They are atomic and serialised: two processes upgrading at once leave one
migrated database (an advisory lock on PostgreSQL, ``BEGIN IMMEDIATE`` on SQLite).
"""

from __future__ import annotations

import importlib.util
from collections.abc import Iterator
from contextlib import contextmanager
from functools import lru_cache
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, create_engine, event, pool
from sqlalchemy.engine import URL, make_url
from sqlalchemy.orm import Session, sessionmaker

__all__ = [
    "current_revision",
    "get_engine",
    "get_sessionmaker",
    "head_revision",
    "insert_ignoring_conflict",
    "make_engine",
    "make_migration_engine",
    "make_sessionmaker",
    "migrations_dir",
    "normalize_url",
    "schema_differences",
    "session_scope",
    "upgrade",
]

SQLITE_BUSY_TIMEOUT_S = 30.0


def normalize_url(url: str | URL) -> URL:
    """``url`` as an SQLAlchemy URL, PostgreSQL ones on the psycopg 3 driver."""
    u = make_url(url)
    if u.drivername in ("postgresql", "postgres", "postgresql+psycopg2"):
        u = u.set(drivername="postgresql+psycopg")
    return u


def _is_memory(u: URL) -> bool:
    return u.database in (None, "", ":memory:") or str(u.database).startswith("file::memory:")


def make_engine(url: str | URL, *, sqlite_foreign_keys: bool = True, **kwargs: Any) -> Engine:
    """An engine for ``url`` with this project's connection settings (see the module's docstring).

    The parent directory of an SQLite file is created. Extra keyword arguments go to ``create_engine``.
    """
    u = normalize_url(url)
    if u.get_backend_name() == "sqlite":
        connect_args = {"check_same_thread": False, "timeout": SQLITE_BUSY_TIMEOUT_S}
        connect_args.update(kwargs.pop("connect_args", {}))
        if _is_memory(u):
            kwargs.setdefault("poolclass", pool.StaticPool)
        else:
            Path(u.database).expanduser().parent.mkdir(parents=True, exist_ok=True)
        engine = create_engine(u, connect_args=connect_args, **kwargs)
        _sqlite_pragmas(engine, foreign_keys=sqlite_foreign_keys)
        return engine
    kwargs.setdefault("pool_pre_ping", True)
    return create_engine(u, **kwargs)


def _sqlite_pragmas(engine: Engine, *, foreign_keys: bool) -> None:
    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_connection: Any, _record: Any) -> None:
        cur = dbapi_connection.cursor()
        try:
            if not _is_memory(engine.url):
                cur.execute("PRAGMA journal_mode=WAL")
                # durable with WAL, except for the last commits on a power loss
                cur.execute("PRAGMA synchronous=NORMAL")
            cur.execute(f"PRAGMA busy_timeout={int(SQLITE_BUSY_TIMEOUT_S * 1000)}")
            cur.execute(f"PRAGMA foreign_keys={'ON' if foreign_keys else 'OFF'}")
        finally:
            cur.close()


def make_migration_engine(url: str | URL) -> Engine:
    """An engine for running migrations: on SQLite, real transactions (DDL included) that begin with
    ``BEGIN IMMEDIATE`` (one migrator at a time) and foreign keys off (batch table rebuilds need it)."""
    u = normalize_url(url)
    if u.get_backend_name() != "sqlite":
        return make_engine(u, poolclass=pool.NullPool)
    engine = make_engine(u, sqlite_foreign_keys=False, poolclass=pool.NullPool)

    @event.listens_for(engine, "connect")
    def _driver_autocommit(dbapi_connection: Any, _record: Any) -> None:
        dbapi_connection.isolation_level = None  # SQLAlchemy emits BEGIN itself, below

    @event.listens_for(engine, "begin")
    def _begin_immediate(conn: Any) -> None:
        conn.exec_driver_sql("BEGIN IMMEDIATE")

    return engine


def make_sessionmaker(engine: Engine) -> sessionmaker[Session]:
    """Sessions on ``engine``; objects stay readable after commit (``expire_on_commit=False``)."""
    return sessionmaker(bind=engine, expire_on_commit=False)


@lru_cache(maxsize=4)
def _engine_for(url: str) -> Engine:
    return make_engine(url)


def get_engine(url: str | None = None) -> Engine:
    """The process's engine for ``url`` (default: the settings' ``database_url``), made once."""
    if url is None:
        from app.settings import get_settings

        url = get_settings().database_url
    return _engine_for(url)


def get_sessionmaker(url: str | None = None) -> sessionmaker[Session]:
    """Sessions on :func:`get_engine`'s engine."""
    return make_sessionmaker(get_engine(url))


@contextmanager
def session_scope(factory: sessionmaker[Session] | None = None) -> Iterator[Session]:
    """A session in one transaction: committed when the block ends, rolled back if it raises.

    ``factory`` defaults to :func:`get_sessionmaker` (the settings' database).
    """
    session = (factory or get_sessionmaker())()
    try:
        yield session
        session.commit()
    except BaseException:
        session.rollback()
        raise
    finally:
        session.close()


def insert_ignoring_conflict(
    session: Session, model: type[Any], values: dict[str, Any], conflict_columns: list[str]
) -> bool:
    """INSERT ``values`` into ``model``'s table unless a row with the same ``conflict_columns`` (a
    unique constraint) exists: ``INSERT ... ON CONFLICT DO NOTHING`` on SQLite and PostgreSQL.

    Returns whether a row was inserted. Safe against concurrent inserts (no IntegrityError, no
    SAVEPOINT); column defaults of the model apply.
    """
    name = session.get_bind().dialect.name
    if name == "postgresql":
        from sqlalchemy.dialects.postgresql import insert
    elif name == "sqlite":
        from sqlalchemy.dialects.sqlite import insert
    else:  # pragma: no cover - only the two supported backends
        raise NotImplementedError(f"no ON CONFLICT for {name}")
    table = model.__table__
    stmt = (
        insert(table)
        .values(**values)
        .on_conflict_do_nothing(index_elements=conflict_columns)
        .returning(*table.primary_key.columns)  # a row back only if it was inserted
    )
    return session.connection().execute(stmt).first() is not None


# --- migrations --------------------------------------------------------------------------------------


def migrations_dir() -> Path:
    """The Alembic script directory: ``migrations/`` beside the ``app`` package (a source checkout and
    an installed wheel alike), else wherever the importable ``migrations`` package lives."""
    here = Path(__file__).resolve().parent.parent / "migrations"
    if (here / "env.py").is_file():
        return here
    spec = importlib.util.find_spec("migrations")
    if spec is not None and spec.submodule_search_locations:
        for location in spec.submodule_search_locations:
            if (Path(location) / "env.py").is_file():
                return Path(location)
    raise RuntimeError(f"the Alembic migrations directory was not found (looked in {here})")


def _alembic_config(url: str | URL | None = None) -> Any:
    from alembic.config import Config

    cfg = Config()
    cfg.set_main_option("script_location", str(migrations_dir()))
    cfg.set_main_option("path_separator", "os")
    if url is not None:
        cfg.attributes["url"] = normalize_url(url).render_as_string(hide_password=False)
    return cfg


def upgrade(url: str | URL, revision: str = "head") -> None:
    """Migrate the database at ``url`` to ``revision`` (a no-op when it is there already)."""
    from alembic import command

    command.upgrade(_alembic_config(url), revision)


def current_revision(url: str | URL) -> str | None:
    """The database's Alembic revision, None for an empty (never migrated) database."""
    from alembic.runtime.migration import MigrationContext

    engine = make_engine(url, poolclass=pool.NullPool)
    try:
        with engine.connect() as conn:
            return MigrationContext.configure(conn).get_current_revision()
    finally:
        engine.dispose()


def head_revision() -> str | None:
    """The newest revision of the migration scripts."""
    from alembic.script import ScriptDirectory

    return ScriptDirectory.from_config(_alembic_config()).get_current_head()


def schema_differences(url: str | URL) -> list[Any]:
    """Alembic's ``compare_metadata`` of the database against :mod:`app.models`: [] when they agree."""
    from alembic.autogenerate import compare_metadata
    from alembic.runtime.migration import MigrationContext

    from app.models import Base

    engine = make_engine(url, poolclass=pool.NullPool)
    try:
        with engine.connect() as conn:
            ctx = MigrationContext.configure(
                conn, opts={"compare_type": True, "compare_server_default": True, "render_as_batch": True}
            )
            return list(compare_metadata(ctx, Base.metadata))
    finally:
        engine.dispose()
