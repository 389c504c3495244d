"""The API process: ``create_app()`` (uvicorn ``--factory``)."""

from __future__ import annotations

from contextlib import asynccontextmanager

from fastapi import FastAPI

from app import problems
from app.authcache import AuthCache
from app.db import make_engine, make_sessionmaker
from app.polling import PollingFastPath
from app.routes import cameras, comparisons, dashboard, health, jobs, session, videos
from app.settings import Settings, get_settings
from app.storage import LocalStorage


def create_app(settings: Settings | None = None) -> FastAPI:
    """The FastAPI app for ``settings`` (default: the environment's). The database must be migrated
    (``vbi db upgrade``; ``vbi serve`` does it)."""
    s = settings or get_settings()
    engine = make_engine(s.database_url)

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        if s.bootstrap_api_key is not None:
            from app import keys
            from app.db import session_scope

            with session_scope(app.state.sessionmaker) as session:
                keys.ensure_bootstrap_key(session, s.bootstrap_api_key.get_secret_value())
        yield
        revisions = getattr(app.state, "job_revisions", None)
        if revisions is not None:
            revisions.close()
        engine.dispose()

    app = FastAPI(
        title="VBI Vision",
        version="1",
        description="Bridge displacement, vehicle and time-varying frequencies from a phone video.",
        openapi_url="/api/v1/openapi.json",
        docs_url="/api/v1/docs",
        redoc_url=None,
        lifespan=lifespan,
    )
    app.state.settings = s
    app.state.engine = engine
    app.state.sessionmaker = make_sessionmaker(engine)
    app.state.storage = LocalStorage(s.storage_dir)
    app.state.auth_cache = AuthCache(s.auth_cache_s)
    # primary-key reads that may run on the event loop (app.polling.job_view_async)
    app.state.inline_reads = engine.dialect.name == "sqlite"
    problems.install(app)
    app.add_middleware(PollingFastPath, state=app.state)
    # before jobs: its GET /jobs/{id}/{filename} would take GET /jobs/{id}/comparisons (4 cheap regexes)
    app.include_router(comparisons.router)
    app.include_router(jobs.router)  # first: routes are matched in order, and clients poll a job's
    app.include_router(videos.router)
    app.include_router(cameras.router)
    app.include_router(health.router)
    app.include_router(session.router)
    app.include_router(dashboard.router)  # the browser dashboard at / (app/dashboard/)
    return app
