"""Alembic environment: run from code by :func:`app.db.upgrade` (no ``alembic.ini``).

The database comes in through the config's attributes: ``connection`` (an open SQLAlchemy connection)
or ``url``; else the ``sqlalchemy.url`` option, else the settings' ``database_url``. Batch mode
(``render_as_batch``) lets SQLite alter tables by rebuilding them. Each run is one transaction, DDL
included, and one migrator at a time: PostgreSQL takes an advisory lock, SQLite ``BEGIN IMMEDIATE``.
"""

from __future__ import annotations

from alembic import context
from sqlalchemy import text
from sqlalchemy.engine import Connection

from app.db import make_migration_engine
from app.models import Base

# Any constant: the key of the PostgreSQL advisory lock that serialises migrators.
_PG_LOCK_KEY = 0x76_62_69_5F_6D_69_67  # "vbi_mig"

config = context.config
target_metadata = Base.metadata


def _url() -> str:
    url = config.attributes.get("url") or config.get_main_option("sqlalchemy.url")
    if not url:
        from app.settings import get_settings

        url = get_settings().database_url
    return str(url)


def _configure(**kwargs: object) -> None:
    context.configure(
        target_metadata=target_metadata,
        render_as_batch=True,
        compare_type=True,
        compare_server_default=True,
        **kwargs,
    )


def run_migrations_offline() -> None:
    """Emit the SQL to stdout instead of running it (``alembic upgrade --sql``)."""
    _configure(url=_url(), literal_binds=True, dialect_opts={"paramstyle": "named"})
    with context.begin_transaction():
        context.run_migrations()


def _run(connection: Connection) -> None:
    _configure(connection=connection, transactional_ddl=True)
    with context.begin_transaction():
        if connection.dialect.name == "postgresql":
            connection.execute(text("SELECT pg_advisory_xact_lock(:k)"), {"k": _PG_LOCK_KEY})
        context.run_migrations()


def run_migrations_online() -> None:
    connection = config.attributes.get("connection")
    if connection is not None:
        _run(connection)
        return
    engine = make_migration_engine(_url())
    try:
        with engine.connect() as conn:
            _run(conn)
    finally:
        engine.dispose()


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
