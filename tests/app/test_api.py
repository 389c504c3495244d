"""The HTTP API of CONTRACT §4 through FastAPI's TestClient, on a real SQLite file and on the machine's
PostgreSQL (a fresh schema per session, skipped with the reason when it does not answer; ``db_url`` of
``tests/app/conftest.py``), with the broker a dedicated Redis database (``VBI_TEST_REDIS_URL``, default
``redis://127.0.0.1:6379/12``; skipped when it does not answer). No worker runs: jobs stay queued, and the
tests finish them through ``app.repositories`` as a worker would.

- isolation, for every route that ``app.routes`` has (a new route is covered, or the test says what to
  add): no key / a wrong / a revoked key → 401; another organisation's ids → 404 exactly like random ids;
- uploads (raw and multipart), bad uploads (nothing left in storage nor in the database), flat memory
  for large streamed bodies (these drive the ASGI app through ``httpx.ASGITransport``, which streams the
  request body: TestClient reads a whole request body into memory before the app sees it);
- jobs: spec validation with ``spec.``-prefixed field paths, ``Idempotency-Key``, ``ETag``/304, cancel,
  pagination, result routes, delete cascade, redacted frames, health and readiness, OpenAPI.
"""

from __future__ import annotations

import asyncio
import copy
import hashlib
import io
import json
import os
import re
import secrets
import shutil
import struct
import tracemalloc
from collections.abc import AsyncIterator, Callable, Iterator
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import cv2
import httpx
import numpy as np
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker

from app import db as dbmod
from app import keys, sessions
from app import repositories as repo
from app.main import create_app
from app.models import ApiKey, CameraProfile, Comparison, Job, JobResult, Video, WebSession
from app.settings import Settings
from app.storage import ANNOTATED_VIDEO, LocalStorage, job_key
from pipeline import synth

BROKER_URL = os.environ.get("VBI_TEST_REDIS_URL", "redis://127.0.0.1:6379/12")
DEAD_BROKER_URL = "redis://127.0.0.1:1/0"
QUEUE = "vbi"  # app.queue.QUEUE: the Redis list the API's messages land in
PROBLEM = "application/problem+json"
TYPE_BASE = "https://vbi.vision/problems/"
MiB = 1 << 20
CLIP = {"width": 320, "height": 180, "fps": 20.0, "duration_s": 1.0, "seed": 1}
VIDEO_FIELDS = {
    "id",
    "filename",
    "size_bytes",
    "width",
    "height",
    "fps",
    "frames",
    "duration_s",
    "codec",
    "rotation",
    "created_at",
}
JOB_FIELDS = {
    "id",
    "video_id",
    "status",
    "stage",
    "progress",
    "error",
    "created_at",
    "started_at",
    "finished_at",
}


# --- the broker -----------------------------------------------------------------------------------------


@lru_cache(maxsize=2)
def _redis_unreachable(url: str) -> str | None:
    import redis

    try:
        client = redis.Redis.from_url(url, socket_connect_timeout=2, socket_timeout=2)
        client.ping()
        client.close()
    except Exception as e:  # any failure is a reason to skip
        return f"{type(e).__name__}: {e}"
    return None


class Broker:
    """The tests' Redis database: the messages the API sent, removed again at the end of the session."""

    def __init__(self, url: str):
        import redis

        self.url = url
        self.redis = redis.Redis.from_url(url)
        self.job_ids: set[str] = set()

    def messages_for(self, job_id: str) -> int:
        """How many ``vbi.analyze`` messages for ``job_id`` wait in the queue."""
        return sum(job_id in m.decode("utf-8", "replace") for m in self.redis.lrange(QUEUE, 0, -1))

    def cleanup(self) -> None:
        for m in self.redis.lrange(QUEUE, 0, -1):
            text = m.decode("utf-8", "replace")
            if any(j in text for j in self.job_ids):
                self.redis.lrem(QUEUE, 0, m)
        self.redis.close()


@pytest.fixture(scope="session")
def broker() -> Iterator[Broker]:
    reason = _redis_unreachable(BROKER_URL)
    if reason:
        pytest.skip(f"Redis at {BROKER_URL} is unreachable: {reason}")
    b = Broker(BROKER_URL)
    yield b
    b.cleanup()


# --- clips and results ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Clip:
    path: Path
    data: bytes
    spec: dict[str, Any]
    result_dir: Path  # what `vbi analyze` writes: result.json, displacement.csv, tracks_px.csv
    full_result_dir: Path  # the same plus vehicle.csv and spectrogram.npz (every result route answers)


@pytest.fixture(scope="session")
def clip(tmp_path_factory: pytest.TempPathFactory) -> Clip:
    from pipeline.analysis import analyze
    from pipeline.results import write_result

    d = tmp_path_factory.mktemp("api_clip")
    synth.render(synth.scenario_config("static", **CLIP), d)
    spec = json.loads((d / "spec.json").read_text())
    result_dir = d / "result"
    write_result(analyze(d / "clip.mp4", spec), result_dir)
    full = d / "full_result"
    shutil.copytree(result_dir, full)
    (full / "vehicle.csv").write_text("t_s,x_mm,speed_mm_s,located\n0.000000,,,0\n")
    buf = io.BytesIO()
    np.savez(
        buf,
        t_s=np.array([0.0, 0.5]),
        f_hz=np.array([1.0, 2.0, 3.0]),
        power=np.array([[1.0, np.nan], [2.0, 3.0], [np.inf, 4.0]]),
        ridge_hz=np.array([2.0, np.nan]),
    )
    (full / "spectrogram.npz").write_bytes(buf.getvalue())
    return Clip(d / "clip.mp4", (d / "clip.mp4").read_bytes(), spec, result_dir, full)


def padded_mp4_head(data: bytes, pad: int) -> bytes:
    """``data`` (a whole MP4) followed by the header of a top-level ``free`` box of ``pad`` bytes of
    payload (64-bit size): appending ``pad`` zero bytes after it keeps a valid MP4."""
    return data + struct.pack(">I4sQ", 1, b"free", pad + 16)


# --- the API --------------------------------------------------------------------------------------------


@dataclass
class Tenant:
    """An organisation and one of its keys."""

    org_id: str
    key: str

    @property
    def auth(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.key}"}


@dataclass
class Api:
    """An app on its own data dir, a TestClient on it, and helpers to look behind it."""

    app: FastAPI
    client: TestClient
    settings: Settings
    sessions: sessionmaker[Session]
    broker: Broker | None
    tenants: list[Tenant] = field(default_factory=list)

    def tenant(self) -> Tenant:
        with dbmod.session_scope(self.sessions) as s:
            org, key = keys.create_key(s, f"org-{secrets.token_hex(4)}")
            t = Tenant(org.id, key)
        self.tenants.append(t)
        return t

    # requests

    def upload(self, t: Tenant, data: bytes, filename: str = "clip.mp4", **kw: Any) -> httpx.Response:
        headers = {**t.auth, "Content-Type": "video/mp4", "X-Filename": filename, **kw.pop("headers", {})}
        return self.client.post("/api/v1/videos", content=data, headers=headers, **kw)

    def video(self, t: Tenant, data: bytes) -> dict[str, Any]:
        r = self.upload(t, data)
        assert r.status_code == 201, r.text
        return r.json()

    def create_job(
        self, t: Tenant, video_id: str, spec: dict[str, Any], idempotency_key: str | None = None
    ) -> httpx.Response:
        headers = dict(t.auth)
        if idempotency_key is not None:
            headers["Idempotency-Key"] = idempotency_key
        r = self.client.post("/api/v1/jobs", json={"video_id": video_id, "spec": spec}, headers=headers)
        if r.status_code == 202 and self.broker is not None:
            self.broker.job_ids.add(r.json()["id"])
        return r

    def job(self, t: Tenant, video_id: str, spec: dict[str, Any]) -> dict[str, Any]:
        r = self.create_job(t, video_id, spec)
        assert r.status_code == 202, r.text
        return r.json()

    # what a worker does

    def finish(self, job_id: str, result_dir: Path) -> None:
        with dbmod.session_scope(self.sessions) as s:
            assert repo.claim(s, job_id)
        with dbmod.session_scope(self.sessions) as s:
            repo.store_result_dir(s, job_id, result_dir)
            assert repo.finish(s, job_id, "succeeded")

    # what is stored

    def stored_files(self) -> list[str]:
        """Every file under the storage root (temporary and hidden ones included), relative."""
        root = self.settings.storage_dir
        if not root.exists():
            return []
        return sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if not p.is_dir())

    def count(self, model: type, **where: Any) -> int:
        with self.sessions() as s:
            stmt = select(func.count()).select_from(model)
            for k, v in where.items():
                stmt = stmt.where(getattr(model, k) == v)
            return int(s.scalar(stmt) or 0)


def build_api(data_dir: Path, db_url: str, broker: Broker | None, **overrides: Any) -> Iterator[Api]:
    overrides.setdefault("broker_url", broker.url if broker else BROKER_URL)
    settings = Settings.isolated(data_dir=data_dir, database_url=db_url, **overrides)
    app = create_app(settings)
    with TestClient(app) as client:
        yield Api(app, client, settings, app.state.sessionmaker, broker)


@pytest.fixture
def make_api(
    tmp_path: Path, db_url: str, db: sessionmaker[Session], broker: Broker
) -> Iterator[Callable[..., Api]]:
    """``make_api(**settings)``: an app on ``db_url`` (both backends; tables emptied after the test)."""
    stack: list[Iterator[Api]] = []

    def make(**overrides: Any) -> Api:
        gen = build_api(tmp_path / f"data{len(stack)}", db_url, broker, **overrides)
        stack.append(gen)
        return next(gen)

    yield make
    for gen in reversed(stack):
        gen.close()


@pytest.fixture
def api(make_api: Callable[..., Api]) -> Api:
    return make_api()


@pytest.fixture(scope="session")
def sqlite_url(tmp_path_factory: pytest.TempPathFactory) -> str:
    """A migrated SQLite database for the tests whose subject is not the database (memory)."""
    url = f"sqlite:///{tmp_path_factory.mktemp('api_sqlite') / 'vbi.sqlite3'}"
    dbmod.upgrade(url)
    return url


@pytest.fixture
def sqlite_api(tmp_path: Path, sqlite_url: str, broker: Broker) -> Iterator[Callable[..., Api]]:
    stack: list[Iterator[Api]] = []

    def make(**overrides: Any) -> Api:
        gen = build_api(tmp_path / f"data{len(stack)}", sqlite_url, broker, **overrides)
        stack.append(gen)
        return next(gen)

    yield make
    for gen in reversed(stack):
        gen.close()


def assert_problem(r: httpx.Response, status: int, type_: str | None = None) -> dict[str, Any]:
    """``r`` is a problem document of ``status`` (and ``type_``, a name under TYPE_BASE); returns it."""
    assert r.status_code == status, f"{r.status_code} != {status}: {r.text[:500]}"
    assert r.headers["content-type"].startswith(PROBLEM), r.headers["content-type"]
    doc = r.json()
    assert {"type", "title", "status", "detail"} <= set(doc), doc
    assert doc["status"] == status
    if type_ is not None:
        assert doc["type"] == TYPE_BASE + type_, doc
    return doc


# --- every route ----------------------------------------------------------------------------------------

PARAM = re.compile(r"{(\w+)(?::\w+)?}")
# the path parameters this file knows how to fill; a route with another one fails the isolation tests
KNOWN_PARAMS = {"video_id", "job_id", "k", "filename", "camera_id", "comparison_id"}
# routes without path parameters: their isolation is checked one by one below
COLLECTION_ROUTES = {
    ("GET", "/api/v1/videos"),
    ("POST", "/api/v1/videos"),
    ("GET", "/api/v1/jobs"),
    ("POST", "/api/v1/jobs"),
    ("GET", "/api/v1/cameras"),  # camera profiles (docs/CONTRACT-EXTENSIONS.md §4)
    ("POST", "/api/v1/cameras"),
}
# the dashboard's sign-in (README, "Dashboard sessions"): no path parameters; isolation checked below and
# in the session tests. Signing in is the one route whose credential is the body's key, not a header.
SESSION_ROUTES = {
    ("POST", "/api/v1/session"),
    ("GET", "/api/v1/session"),
    ("DELETE", "/api/v1/session"),
}
PUBLIC_ROUTES = {("POST", "/api/v1/session")}


# CONTRACT §4 (the result files share one route, ``{filename}``)
CONTRACT_ROUTES = COLLECTION_ROUTES | {
    ("GET", "/api/v1/videos/{video_id}"),
    ("DELETE", "/api/v1/videos/{video_id}"),
    ("GET", "/api/v1/videos/{video_id}/frames/{k}.jpg"),
    ("GET", "/api/v1/jobs/{job_id}"),
    ("POST", "/api/v1/jobs/{job_id}/cancel"),
    ("GET", "/api/v1/jobs/{job_id}/result"),
    ("GET", "/api/v1/jobs/{job_id}/spectrogram"),
    ("GET", "/api/v1/jobs/{job_id}/{filename}"),
}


def api_routes(app: FastAPI) -> list[tuple[str, str]]:
    """Every (method, path template) under ``/api/v1`` that the app routes (HEAD left out), routes
    hidden from the schema included. FastAPI >= 0.13x nests included routers (``iter_route_contexts``
    walks them); older versions list every route in ``app.routes``."""
    from fastapi import routing

    walk = getattr(routing, "iter_route_contexts", None)
    routes = list(walk(app.routes)) if walk is not None else list(app.routes)
    out = set()
    for r in routes:
        path, methods = getattr(r, "path", None), getattr(r, "methods", None)
        if not path or not methods or not path.startswith("/api/v1/"):
            continue
        if path in (app.openapi_url, app.docs_url, app.redoc_url):  # documentation, public
            continue
        out |= {(m, path) for m in set(methods) - {"HEAD"}}
    return sorted(out)


def fill(path: str, values: dict[str, str]) -> str:
    unknown = set(PARAM.findall(path)) - set(values)
    if unknown:
        pytest.fail(
            f"route {path} has path parameters {sorted(unknown)} that test_api.py cannot fill: add them"
        )
    return PARAM.sub(lambda m: values[m.group(1)], path)


def call(api: Api, method: str, path: str, headers: dict[str, str]) -> httpx.Response:
    """One request; routes that take a body get a harmless one (auth is checked before the body)."""
    kw: dict[str, Any] = {}
    if method in ("POST", "PUT", "PATCH"):
        if path == "/api/v1/videos":
            kw = {"content": b"x" * 100, "headers": {**headers, "Content-Type": "video/mp4"}}
            return api.client.request(method, path, **kw)
        kw = {"json": {}}
    return api.client.request(method, path, headers=headers, **kw)


WORLD_CAMERA = {
    "model": "pinhole",
    "fx": 300.0,
    "fy": 300.0,
    "cx": 160.0,
    "cy": 90.0,
    "skew": 0.0,
    "dist": [0.0] * 5,
}


@pytest.fixture
def world(api: Api, clip: Clip) -> dict[str, Any]:
    """Organisation A with a video, a finished job (all result files), a camera profile and a comparison
    of the job with a sensor record; organisation B, empty."""
    a, b = api.tenant(), api.tenant()
    video = api.video(a, clip.data)
    job = api.job(a, video["id"], clip.spec)
    api.finish(job["id"], clip.full_result_dir)
    annotated = job_key(a.org_id, job["id"], ANNOTATED_VIDEO)  # what a worker leaves in storage
    LocalStorage(api.settings.storage_dir).put_bytes(annotated, clip.data)
    with dbmod.session_scope(api.sessions) as s:  # what a calibration job and a comparison store
        report = {"rms_px": 0.1, "views": [], "warnings": []}
        camera = repo.create_camera_profile(s, a.org_id, name="world", camera=WORLD_CAMERA, report=report)
        summary = {"lag_s": 0.0, "pairs": [{"point": "p4", "kind": "displacement", "rmse_mm": 0.1}]}
        aligned = b"t_s,t_sensor_s,p4_dy_mm,LVDT1_mm\n0.0,0.0,0.0,0.0\n"
        comparison = repo.create_comparison(
            s, a.org_id, job["id"], request={"map": ["p4=LVDT1"]}, summary=summary, aligned_csv=aligned
        )
        ids = {"camera_id": camera.id, "comparison_id": comparison.id}
    return {"a": a, "b": b, "video": video, "job": job, **ids}


def world_ids(world: dict[str, Any]) -> tuple[dict[str, str], dict[str, str]]:
    """The path parameters of organisation A's objects, and the same with random ids."""
    mine = {"video_id": world["video"]["id"], "job_id": world["job"]["id"], "k": "0"}
    mine |= {"filename": "displacement.csv", "camera_id": world["camera_id"]}
    mine["comparison_id"] = world["comparison_id"]
    random_ids = {k: secrets.token_hex(16) for k in ("video_id", "job_id", "camera_id", "comparison_id")}
    return mine, {**mine, **random_ids}


def test_routes_enumerated_from_the_app_match_openapi(api: Api) -> None:
    routes = api_routes(api.app)
    documented = {
        (m.upper(), p)
        for p, ops in api.app.openapi()["paths"].items()
        if p.startswith("/api/v1/")
        for m in ops
    }
    assert set(routes) == documented
    assert CONTRACT_ROUTES <= set(routes)


def test_every_route_needs_a_valid_key(api: Api, world: dict[str, Any]) -> None:
    a = world["a"]
    values, _ = world_ids(world)
    with dbmod.session_scope(api.sessions) as s:
        org, revoked = keys.create_key(s, f"org-{secrets.token_hex(4)}")
        (row,) = keys.list_keys(s, org.id)
        assert keys.revoke_key(s, org.id, row.id)
    bad_headers = {
        "no key": {},
        "empty bearer": {"Authorization": "Bearer "},
        "other scheme": {"Authorization": f"Basic {a.key}"},
        "wrong key": {"Authorization": f"Bearer vbi_{secrets.token_urlsafe(32)}"},
        "wrong key, right prefix": {"Authorization": f"Bearer {a.key[:12]}{secrets.token_urlsafe(32)}"},
        "revoked key": {"Authorization": f"Bearer {revoked}"},
        "unknown session cookie": {"Cookie": f"{sessions.SESSION_COOKIE}={secrets.token_urlsafe(32)}"},
    }
    for method, template in api_routes(api.app):
        if (method, template) in PUBLIC_ROUTES:  # test_session_sign_in_*
            continue
        path = fill(template, values)
        for why, headers in bad_headers.items():
            r = call(api, method, path, headers)
            assert_problem(r, 401, "unauthorized")
            assert r.headers["www-authenticate"].lower().startswith("bearer"), (method, path, why)
    # and none of those requests changed anything
    assert api.client.get(f"/api/v1/videos/{world['video']['id']}", headers=a.auth).status_code == 200
    assert (
        api.client.get(f"/api/v1/jobs/{world['job']['id']}", headers=a.auth).json()["status"] == "succeeded"
    )
    assert api.count(Video) == 1 and api.count(Job) == 1


def test_another_organisations_ids_answer_like_missing_ones(
    api: Api, world: dict[str, Any], clip: Clip
) -> None:
    a, b = world["a"], world["b"]
    mine, random_ids = world_ids(world)
    routes = api_routes(api.app)
    plain = COLLECTION_ROUTES | SESSION_ROUTES
    unknown = [rt for rt in routes if not PARAM.search(rt[1]) and rt not in plain]
    assert not unknown, f"routes without an isolation check in test_api.py: {unknown}"
    parametrised = [rt for rt in routes if PARAM.search(rt[1])]
    for method, template in parametrised:
        theirs = call(api, method, fill(template, mine), b.auth)
        missing = call(api, method, fill(template, random_ids), b.auth)
        doc = assert_problem(theirs, 404)
        assert_problem(missing, 404, doc["type"].removeprefix(TYPE_BASE))
        assert doc["title"] == missing.json()["title"], (method, template)
    # organisation A's objects are untouched, and every GET answers for A
    for method, template in parametrised:
        if method == "GET":
            r = api.client.get(fill(template, mine), headers=a.auth)
            assert r.status_code == 200, (template, r.text[:300])
    assert api.client.get(f"/api/v1/jobs/{mine['job_id']}", headers=a.auth).json()["status"] == "succeeded"
    # the collections: B sees nothing of A, and cannot start a job on A's video
    for path in ("/api/v1/videos", "/api/v1/jobs", "/api/v1/cameras"):
        page = api.client.get(path, headers=b.auth).json()
        assert page["total"] == 0 and page["items"] == []
        assert api.client.get(path, headers=a.auth).json()["total"] == 1
    theirs = api.create_job(b, mine["video_id"], world["job"]["spec"])
    missing = api.create_job(b, random_ids["video_id"], world["job"]["spec"])
    for r in (theirs, missing):
        doc = assert_problem(r, 422, "validation-error")
        assert [e["field"] for e in doc["errors"]] == ["video_id"]
    # nor calibrate a camera from A's clip, nor name A's camera profile in a spec
    for video_id in (mine["video_id"], random_ids["video_id"]):
        body = {"video_id": video_id, "board": "9x6", "square_mm": 25, "name": "x"}
        doc = assert_problem(api.client.post("/api/v1/cameras", json=body, headers=b.auth), 422)
        assert [e["field"] for e in doc["errors"]] == ["video_id"]
    video_b = api.video(b, clip.data)
    for camera_id in (mine["camera_id"], random_ids["camera_id"]):
        spec = {**world["job"]["spec"], "camera": {"profile": camera_id}}
        doc = assert_problem(api.create_job(b, video_b["id"], spec), 422, "validation-error")
        assert [e["field"] for e in doc["errors"]] == ["spec.camera.profile"]
    assert mine["video_id"] not in json.dumps(api.client.get("/api/v1/jobs", headers=b.auth).json())
    by_video = api.client.get("/api/v1/jobs", params={"video_id": mine["video_id"]}, headers=b.auth).json()
    assert by_video["total"] == 0
    assert api.count(Job, org_id=b.org_id) == 0 and api.count(Video, org_id=b.org_id) == 1  # video_b
    assert api.count(CameraProfile, org_id=b.org_id) == 0 and api.count(Comparison, org_id=b.org_id) == 0
    assert api.count(CameraProfile) == 1 and api.count(Comparison) == 1  # A's, not deleted by B
    # the session route tells each key its own organisation
    assert api.client.get("/api/v1/session", headers=b.auth).json()["org_id"] == b.org_id
    assert api.client.get("/api/v1/session", headers=a.auth).json()["org_id"] == a.org_id


# --- uploads --------------------------------------------------------------------------------------------


def _check_video(doc: dict[str, Any], data: bytes, filename: str) -> None:
    assert VIDEO_FIELDS <= set(doc)
    assert doc["filename"] == filename
    assert doc["size_bytes"] == len(data)
    assert doc["sha256"] == hashlib.sha256(data).hexdigest()
    assert (doc["width"], doc["height"], doc["frames"], doc["rotation"]) == (320, 180, 20, 0)
    assert doc["fps"] == pytest.approx(20.0) and doc["duration_s"] == pytest.approx(1.0)
    assert doc["codec"] == "h264"
    assert re.fullmatch(r"[0-9a-f]{32}", doc["id"])


def test_upload_raw_body(api: Api, clip: Clip) -> None:
    t = api.tenant()
    name = "../../evil clip.mp4"
    r = api.upload(t, clip.data, filename=name)
    assert r.status_code == 201, r.text
    doc = r.json()
    _check_video(doc, clip.data, name)
    assert api.stored_files() == [f"orgs/{t.org_id}/videos/{doc['id']}"]
    stored = api.settings.storage_dir / api.stored_files()[0]
    assert stored.read_bytes() == clip.data
    assert api.client.get(f"/api/v1/videos/{doc['id']}", headers=t.auth).json() == doc


def test_upload_multipart(api: Api, clip: Clip) -> None:
    t = api.tenant()
    r = api.client.post(
        "/api/v1/videos", files={"file": ("my bridge.mp4", clip.data, "video/mp4")}, headers=t.auth
    )
    assert r.status_code == 201, r.text
    doc = r.json()
    _check_video(doc, clip.data, "my bridge.mp4")
    assert api.stored_files() == [f"orgs/{t.org_id}/videos/{doc['id']}"]
    assert not any("bridge" in p for p in api.stored_files())


def _assert_nothing_kept(api: Api, t: Tenant) -> None:
    assert api.stored_files() == []
    assert api.count(Video, org_id=t.org_id) == 0
    assert api.client.get("/api/v1/videos", headers=t.auth).json()["total"] == 0


BAD_BODIES = {
    "text file": (lambda data: b"this is a text file, not a video\n" * 50, "not-a-video"),
    "empty body": (lambda data: b"", "not-a-video"),
    "truncated clip": (lambda data: data[: len(data) // 2], "not-a-video"),
}


@pytest.mark.parametrize("case", sorted(BAD_BODIES))
@pytest.mark.parametrize("form", ["raw", "multipart"])
def test_bad_uploads_leave_nothing(api: Api, clip: Clip, case: str, form: str) -> None:
    t = api.tenant()
    make, type_ = BAD_BODIES[case]
    body = make(clip.data)
    if form == "raw":
        r = api.upload(t, body, filename="secret-name.mp4")
    else:
        r = api.client.post(
            "/api/v1/videos", files={"file": ("secret-name.mp4", body, "video/mp4")}, headers=t.auth
        )
    doc = assert_problem(r, 415, type_)
    assert doc["detail"]
    assert str(api.settings.data_dir) not in doc["detail"]  # never the server's storage path
    assert "videos/" not in doc["detail"]
    _assert_nothing_kept(api, t)


@pytest.mark.parametrize("form", ["raw", "multipart"])
def test_upload_over_the_size_limit(make_api: Callable[..., Api], clip: Clip, form: str) -> None:
    api = make_api(max_upload_bytes=len(clip.data) - 1)
    t = api.tenant()
    if form == "raw":
        r = api.upload(t, clip.data)
    else:
        r = api.client.post(
            "/api/v1/videos", files={"file": ("a.mp4", clip.data, "video/mp4")}, headers=t.auth
        )
    assert_problem(r, 413, "too-large")
    _assert_nothing_kept(api, t)
    # exactly at the limit is fine
    api2 = make_api(max_upload_bytes=len(clip.data))
    t2 = api2.tenant()
    assert api2.upload(t2, clip.data).status_code == 201


@pytest.mark.parametrize("ctype", ["text/plain", "application/json", "image/jpeg", ""])
def test_upload_wrong_content_type(api: Api, clip: Clip, ctype: str) -> None:
    t = api.tenant()
    headers = {**t.auth, "Content-Type": ctype}
    r = api.client.post("/api/v1/videos", content=clip.data, headers=headers)
    assert_problem(r, 415, "unsupported-media-type")
    _assert_nothing_kept(api, t)


def test_multipart_without_a_file_field(api: Api, clip: Clip) -> None:
    t = api.tenant()
    r = api.client.post("/api/v1/videos", files={"video": ("a.mp4", clip.data, "video/mp4")}, headers=t.auth)
    doc = assert_problem(r, 422)
    assert [e["field"] for e in doc["errors"]] == ["file"]
    # a field 'file' that is not a file part
    r = api.client.post(
        "/api/v1/videos",
        data={"file": "not a file"},
        files={"other": ("a.txt", b"x", "text/plain")},
        headers=t.auth,
    )
    doc = assert_problem(r, 422)
    assert [e["field"] for e in doc["errors"]] == ["file"]
    _assert_nothing_kept(api, t)


async def _chunks(head: bytes, total: int, chunk: int = MiB) -> AsyncIterator[bytes]:
    """``head`` then zeros up to ``total`` bytes, in ``chunk``-sized pieces (one reused buffer)."""
    block = bytes(chunk)
    yield head
    left = total - len(head)
    while left > 0:
        n = min(chunk, left)
        yield block if n == chunk else block[:n]
        left -= n


async def _multipart(inner: AsyncIterator[bytes], boundary: str) -> AsyncIterator[bytes]:
    """``inner`` as the one part ``file`` of a multipart/form-data body."""
    yield (
        f'--{boundary}\r\nContent-Disposition: form-data; name="file"; filename="big.mp4"\r\n'
        "Content-Type: video/mp4\r\n\r\n"
    ).encode()
    async for chunk in inner:
        yield chunk
    yield f"\r\n--{boundary}--\r\n".encode()


def _streamed_upload(
    api: Api, t: Tenant, body: AsyncIterator[bytes], content_type: str = "video/mp4"
) -> tuple[httpx.Response, int]:
    """POST ``body`` straight into the ASGI app, streamed (chunked); the response and the peak of traced
    Python memory above the start (bytes)."""

    async def go() -> httpx.Response:
        transport = httpx.ASGITransport(app=api.app)
        async with httpx.AsyncClient(transport=transport, base_url="http://test", timeout=120) as c:
            return await c.post(
                "/api/v1/videos",
                content=body,
                headers={**t.auth, "Content-Type": content_type, "X-Filename": "big.mp4"},
            )

    tracemalloc.start()
    try:
        base, _ = tracemalloc.get_traced_memory()
        tracemalloc.reset_peak()
        r = asyncio.run(go())
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return r, peak - base


def test_a_200_mb_stream_over_the_limit_is_refused_with_flat_memory(
    sqlite_api: Callable[..., Api],
) -> None:
    api = sqlite_api(max_upload_bytes=4 * MiB)
    t = api.tenant()
    consumed = 0

    async def body() -> AsyncIterator[bytes]:
        nonlocal consumed
        async for c in _chunks(b"", 200 * MiB, 256 * 1024):
            consumed += len(c)
            yield c

    r, peak = _streamed_upload(api, t, body())
    assert_problem(r, 413, "too-large")
    assert peak < 8 * MiB, f"traced memory grew by {peak / MiB:.1f} MiB"
    assert consumed < 16 * MiB  # refused as soon as the limit passed, not after the whole body
    _assert_nothing_kept(api, t)


def test_a_150_mb_valid_padded_upload_is_stored_with_flat_memory(
    sqlite_api: Callable[..., Api], clip: Clip
) -> None:
    api = sqlite_api()
    t = api.tenant()
    pad = 150 * MiB
    head = padded_mp4_head(clip.data, pad)
    total = len(head) + pad
    digest = hashlib.sha256(head)
    zeros = bytes(MiB)
    for _ in range(pad // MiB):
        digest.update(zeros)
    r, peak = _streamed_upload(api, t, _chunks(head, total))
    assert r.status_code == 201, r.text
    doc = r.json()
    assert doc["size_bytes"] == total and doc["sha256"] == digest.hexdigest()
    assert (doc["width"], doc["height"], doc["frames"]) == (320, 180, 20)
    assert peak < 16 * MiB, f"traced memory grew by {peak / MiB:.1f} MiB"
    assert api.stored_files() == [f"orgs/{t.org_id}/videos/{doc['id']}"]
    assert (api.settings.storage_dir / api.stored_files()[0]).stat().st_size == total
    assert api.client.delete(f"/api/v1/videos/{doc['id']}", headers=t.auth).status_code == 204
    assert api.stored_files() == []


def test_a_large_non_video_stream_is_refused_and_removed(sqlite_api: Callable[..., Api]) -> None:
    api = sqlite_api()
    t = api.tenant()
    r, peak = _streamed_upload(api, t, _chunks(b"not a video", 64 * MiB))
    assert_problem(r, 415, "not-a-video")
    assert peak < 8 * MiB, f"traced memory grew by {peak / MiB:.1f} MiB"
    _assert_nothing_kept(api, t)


@pytest.mark.parametrize("limit", [4 * MiB, None])
def test_a_100_mb_multipart_stream_keeps_memory_flat(
    sqlite_api: Callable[..., Api], limit: int | None
) -> None:
    """Starlette spools a file part beyond 1 MB to a temporary file: memory stays flat (the part is read
    whole before the size check, so the limit bounds the stored clip, not the spooled part)."""
    api = sqlite_api(**({"max_upload_bytes": limit} if limit else {}))
    t = api.tenant()
    boundary = secrets.token_hex(8)
    body = _multipart(_chunks(b"not a video", 100 * MiB), boundary)
    r, peak = _streamed_upload(api, t, body, f"multipart/form-data; boundary={boundary}")
    if limit:
        assert_problem(r, 413, "too-large")
    else:
        assert_problem(r, 415, "not-a-video")
    assert peak < 8 * MiB, f"traced memory grew by {peak / MiB:.1f} MiB"
    _assert_nothing_kept(api, t)


# --- jobs -----------------------------------------------------------------------------------------------


def _bad_spec(spec: dict[str, Any], change: Callable[[dict[str, Any]], None]) -> dict[str, Any]:
    s = copy.deepcopy(spec)
    change(s)
    return s


SPEC_ERRORS: dict[str, tuple[Callable[[dict[str, Any]], None], list[str]]] = {
    "point outside the frame": (
        lambda s: s["bridge_points"][2].update(pixel=[400.0, 50.0]),
        ["spec.bridge_points[2].pixel"],
    ),
    "unknown field": (lambda s: s.update(surprise=1), ["spec.surprise"]),
    "unknown nested field": (lambda s: s["tracking"].update(surprise=1), ["spec.tracking.surprise"]),
    "wrong type": (lambda s: s["bridge_points"][0].update(pixel="here"), ["spec.bridge_points[0].pixel"]),
    "missing bridge points": (lambda s: s.pop("bridge_points"), ["spec.bridge_points"]),
    "frame past the end": (lambda s: s.update(frame=20), ["spec.frame"]),
    "reference point outside": (
        lambda s: s["reference_points"][1].update(pixel=[-1.0, 10.0]),
        ["spec.reference_points[1].pixel"],
    ),
}


@pytest.mark.parametrize("case", sorted(SPEC_ERRORS))
def test_invalid_spec_names_the_field(api: Api, clip: Clip, case: str) -> None:
    t = api.tenant()
    video = api.video(t, clip.data)
    change, fields = SPEC_ERRORS[case]
    r = api.create_job(t, video["id"], _bad_spec(clip.spec, change))
    doc = assert_problem(r, 422, "validation-error")
    assert [e["field"] for e in doc["errors"]] == fields, doc
    assert all(e["message"] for e in doc["errors"])
    assert api.count(Job, org_id=t.org_id) == 0


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({"spec": {}}, "video_id"),
        ({"video_id": "x"}, "spec"),
        ({"video_id": "x", "spec": [1, 2]}, "spec"),
        ({"video_id": "x", "spec": {}, "surprise": 1}, "surprise"),
    ],
)
def test_invalid_job_body_names_the_field(api: Api, body: dict[str, Any], field: str) -> None:
    t = api.tenant()
    r = api.client.post("/api/v1/jobs", json=body, headers=t.auth)
    doc = assert_problem(r, 422, "validation-error")
    assert [e["field"] for e in doc["errors"]] == [field], doc


def test_malformed_json_is_a_problem(api: Api) -> None:
    t = api.tenant()
    r = api.client.post(
        "/api/v1/jobs", content=b"{not json", headers={**t.auth, "Content-Type": "application/json"}
    )
    doc = assert_problem(r, 422, "validation-error")
    assert [e["field"] for e in doc["errors"]] == [""]  # the whole body, not a character offset
    assert "JSON" in doc["errors"][0]["message"]


def test_unknown_and_deleted_videos(api: Api, clip: Clip) -> None:
    t = api.tenant()
    r = api.create_job(t, secrets.token_hex(16), clip.spec)
    doc = assert_problem(r, 422, "validation-error")
    assert [e["field"] for e in doc["errors"]] == ["video_id"]
    video = api.video(t, clip.data)
    assert api.client.delete(f"/api/v1/videos/{video['id']}", headers=t.auth).status_code == 204
    r = api.create_job(t, video["id"], clip.spec)
    doc = assert_problem(r, 422, "validation-error")
    assert [e["field"] for e in doc["errors"]] == ["video_id"]
    # a clip that retention removed (the video row stays): 410, and no job
    other = api.video(t, clip.data)
    with dbmod.session_scope(api.sessions) as s:
        assert repo.mark_raw_deleted(s, other["id"])
    assert_problem(api.create_job(t, other["id"], clip.spec), 410, "clip-deleted")
    assert_problem(api.client.get(f"/api/v1/videos/{other['id']}/frames/0.jpg", headers=t.auth), 410)
    assert api.count(Job, org_id=t.org_id) == 0


def test_job_is_created_queued_and_enqueued_once(api: Api, clip: Clip, broker: Broker) -> None:
    t = api.tenant()
    video = api.video(t, clip.data)
    r = api.create_job(t, video["id"], clip.spec)
    assert r.status_code == 202, r.text
    job = r.json()
    assert JOB_FIELDS <= set(job)
    assert r.headers["location"] == f"/api/v1/jobs/{job['id']}"
    assert job["status"] == "queued" and job["video_id"] == video["id"] and job["progress"] == 0
    assert job["error"] is None and job["started_at"] is None and job["finished_at"] is None
    assert broker.messages_for(job["id"]) == 1
    got = api.client.get(r.headers["location"], headers=t.auth)
    assert got.status_code == 200 and got.json() == job


def test_idempotency_key(api: Api, clip: Clip, broker: Broker) -> None:
    t, other = api.tenant(), api.tenant()
    video = api.video(t, clip.data)
    first = api.create_job(t, video["id"], clip.spec, idempotency_key="k-1")
    again = api.create_job(t, video["id"], clip.spec, idempotency_key="k-1")
    assert first.status_code == again.status_code == 202
    assert first.json()["id"] == again.json()["id"]
    assert api.count(Job, org_id=t.org_id) == 1
    assert broker.messages_for(first.json()["id"]) == 1  # the replay enqueues nothing
    changed = _bad_spec(clip.spec, lambda s: s.update(frame=1))
    assert_problem(api.create_job(t, video["id"], changed, idempotency_key="k-1"), 422)
    assert api.count(Job, org_id=t.org_id) == 1
    # another key: another job; the same key in another organisation: independent
    assert api.create_job(t, video["id"], clip.spec, idempotency_key="k-2").json()["id"] != first.json()["id"]
    video_b = api.video(other, clip.data)
    assert api.create_job(other, video_b["id"], clip.spec, idempotency_key="k-1").status_code == 202
    assert api.count(Job, org_id=t.org_id) == 2 and api.count(Job, org_id=other.org_id) == 1


def test_etag_and_cancel(api: Api, clip: Clip) -> None:
    t = api.tenant()
    video = api.video(t, clip.data)
    created = api.create_job(t, video["id"], clip.spec)
    url = f"/api/v1/jobs/{created.json()['id']}"
    r = api.client.get(url, headers=t.auth)
    tag = r.headers["etag"]
    assert tag and tag == created.headers["etag"]
    r304 = api.client.get(url, headers={**t.auth, "If-None-Match": tag})
    assert r304.status_code == 304 and r304.content == b"" and r304.headers["etag"] == tag
    assert api.client.get(url, headers={**t.auth, "If-None-Match": f'W/"other", {tag}'}).status_code == 304
    assert api.client.get(url, headers={**t.auth, "If-None-Match": '"nope"'}).status_code == 200
    cancelled = api.client.post(f"{url}/cancel", headers=t.auth)
    assert cancelled.status_code == 202
    assert cancelled.json()["status"] == "cancelled" and cancelled.json()["finished_at"] is not None
    new_tag = cancelled.headers["etag"]
    assert new_tag != tag
    after = api.client.get(url, headers={**t.auth, "If-None-Match": tag})
    assert after.status_code == 200 and after.headers["etag"] == new_tag
    assert after.json()["status"] == "cancelled"
    assert api.client.get(url, headers={**t.auth, "If-None-Match": new_tag}).status_code == 304
    # cancelling again changes nothing
    again = api.client.post(f"{url}/cancel", headers=t.auth)
    assert again.status_code == 202 and again.headers["etag"] == new_tag
    assert_problem(api.client.get(f"{url}/result", headers=t.auth), 409, "not-ready")


def _pages(api: Api, t: Tenant, path: str, limit: int) -> list[str]:
    ids: list[str] = []
    offset: int | None = 0
    while offset is not None:
        page = api.client.get(path, params={"limit": limit, "offset": offset}, headers=t.auth).json()
        assert page["limit"] == limit and page["offset"] == offset
        assert len(page["items"]) <= limit
        ids += [item["id"] for item in page["items"]]
        offset = page["next_offset"]
        if offset is not None:
            assert offset == page["offset"] + len(page["items"])
    return ids


def test_pagination(api: Api, clip: Clip) -> None:
    t, other = api.tenant(), api.tenant()
    videos = [api.video(t, clip.data)["id"] for _ in range(3)]
    api.video(other, clip.data)
    jobs = [api.job(t, videos[i % 3], clip.spec)["id"] for i in range(5)]
    for path, ids in (("/api/v1/videos", videos), ("/api/v1/jobs", jobs)):
        page = api.client.get(path, params={"limit": 2}, headers=t.auth).json()
        assert page["total"] == len(ids) and page["offset"] == 0 and page["next_offset"] == 2
        assert set(page["items"][0]) >= ({"id"} | (VIDEO_FIELDS if "videos" in path else JOB_FIELDS))
        walked = _pages(api, t, path, 2)
        assert sorted(walked) == sorted(ids) and len(set(walked)) == len(ids)
        assert walked == list(reversed(ids))  # newest first
        last = api.client.get(path, params={"limit": 2, "offset": 99}, headers=t.auth).json()
        assert last["items"] == [] and last["next_offset"] is None and last["total"] == len(ids)
        for bad in ({"limit": 0}, {"limit": 10_000}, {"offset": -1}, {"limit": "x"}):
            doc = assert_problem(api.client.get(path, params=bad, headers=t.auth), 422, "validation-error")
            assert [e["field"] for e in doc["errors"]] == list(bad)
    by_video = api.client.get("/api/v1/jobs", params={"video_id": videos[0]}, headers=t.auth).json()
    assert by_video["total"] == 2
    queued = api.client.get("/api/v1/jobs", params={"status": "queued"}, headers=t.auth).json()
    assert queued["total"] == 5
    doc = assert_problem(api.client.get("/api/v1/jobs", params={"status": "nope"}, headers=t.auth), 422)
    assert [e["field"] for e in doc["errors"]] == ["status"]


def test_result_routes_of_a_finished_job(api: Api, clip: Clip) -> None:
    t = api.tenant()
    video = api.video(t, clip.data)
    job = api.job(t, video["id"], clip.spec)
    url = f"/api/v1/jobs/{job['id']}"
    for name in ("result", "displacement.csv", "tracks_px.csv", "spectrogram"):
        assert_problem(api.client.get(f"{url}/{name}", headers=t.auth), 409, "not-ready")
    api.finish(job["id"], clip.result_dir)
    got = api.client.get(url, headers=t.auth).json()
    assert got["status"] == "succeeded" and got["progress"] == 1 and got["finished_at"] is not None
    r = api.client.get(f"{url}/result", headers=t.auth)
    assert r.status_code == 200 and r.headers["content-type"].startswith("application/json")
    assert r.json() == json.loads((clip.result_dir / "result.json").read_text())
    for name in ("displacement.csv", "tracks_px.csv"):
        r = api.client.get(f"{url}/{name}", headers=t.auth)
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
        assert r.content == (clip.result_dir / name).read_bytes()
        assert "attachment" in r.headers["content-disposition"]
    for name in ("vehicle.csv", "spectrogram.npz", "spectrogram"):
        assert_problem(api.client.get(f"{url}/{name}", headers=t.auth), 404, "not-found")
    for name in ("result.json", "secrets.txt", "..%2F..%2Fetc%2Fpasswd"):
        assert_problem(api.client.get(f"{url}/{name}", headers=t.auth), 404, "not-found")


def test_optional_result_files_when_present(api: Api, clip: Clip) -> None:
    t = api.tenant()
    video = api.video(t, clip.data)
    job = api.job(t, video["id"], clip.spec)
    api.finish(job["id"], clip.full_result_dir)
    url = f"/api/v1/jobs/{job['id']}"
    r = api.client.get(f"{url}/vehicle.csv", headers=t.auth)
    assert r.status_code == 200 and r.content == (clip.full_result_dir / "vehicle.csv").read_bytes()
    r = api.client.get(f"{url}/spectrogram.npz", headers=t.auth)
    assert r.status_code == 200 and r.content == (clip.full_result_dir / "spectrogram.npz").read_bytes()
    r = api.client.get(f"{url}/spectrogram", headers=t.auth)
    assert r.status_code == 200
    assert r.json() == {
        "t_s": [0.0, 0.5],
        "f_hz": [1.0, 2.0, 3.0],
        "power": [[1.0, None], [2.0, 3.0], [None, 4.0]],  # JSON has no NaN or infinity
        "ridge_hz": [2.0, None],
    }


def test_delete_video_removes_files_jobs_and_results(api: Api, clip: Clip) -> None:
    t, other = api.tenant(), api.tenant()
    kept = api.video(other, clip.data)
    video = api.video(t, clip.data)
    jobs = [api.job(t, video["id"], clip.spec)["id"] for _ in range(2)]
    api.finish(jobs[0], clip.full_result_dir)
    assert api.client.get(f"/api/v1/videos/{video['id']}/frames/3.jpg", headers=t.auth).status_code == 200
    mine = [p for p in api.stored_files() if p.startswith(f"orgs/{t.org_id}/")]
    assert f"orgs/{t.org_id}/videos/{video['id']}" in mine and len(mine) >= 2  # the clip and a preview
    assert api.count(JobResult, job_id=jobs[0]) == 1
    r = api.client.delete(f"/api/v1/videos/{video['id']}", headers=t.auth)
    assert r.status_code == 204 and r.content == b""
    assert api.stored_files() == [f"orgs/{other.org_id}/videos/{kept['id']}"]
    assert api.count(Video, org_id=t.org_id) == 0 and api.count(Job, org_id=t.org_id) == 0
    assert api.count(JobResult, job_id=jobs[0]) == 0
    assert_problem(api.client.get(f"/api/v1/videos/{video['id']}", headers=t.auth), 404, "not-found")
    for job_id in jobs:
        assert_problem(api.client.get(f"/api/v1/jobs/{job_id}", headers=t.auth), 404, "not-found")
        assert_problem(api.client.get(f"/api/v1/jobs/{job_id}/result", headers=t.auth), 404, "not-found")
    assert_problem(api.client.delete(f"/api/v1/videos/{video['id']}", headers=t.auth), 404, "not-found")
    assert api.client.get(f"/api/v1/videos/{kept['id']}", headers=other.auth).status_code == 200


def test_frames(api: Api, clip: Clip) -> None:
    t = api.tenant()
    video = api.video(t, clip.data)
    url = f"/api/v1/videos/{video['id']}/frames"
    for k in (0, 19):
        r = api.client.get(f"{url}/{k}.jpg", headers=t.auth)
        assert r.status_code == 200 and r.headers["content-type"] == "image/jpeg"
        img = cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_COLOR)
        assert img is not None and img.shape == (180, 320, 3)
        assert api.client.get(f"{url}/{k}.jpg", headers=t.auth).content == r.content  # cached
    for k in (20, 1000, -1):
        assert_problem(api.client.get(f"{url}/{k}.jpg", headers=t.auth), 404, "not-found")
    assert_problem(api.client.get(f"{url}/abc.jpg", headers=t.auth), 422, "validation-error")
    # the cached previews are the organisation's, under server-made keys
    assert all(p.startswith(f"orgs/{t.org_id}/") for p in api.stored_files())


def test_reads_do_not_write(api: Api, clip: Clip) -> None:
    """A GET writes nothing once the key's ``last_used_at`` is fresh (on SQLite any UPDATE, even of no
    row, takes the database's write lock: every read would queue for it)."""
    from sqlalchemy import event

    t = api.tenant()
    video = api.video(t, clip.data)
    job = api.job(t, video["id"], clip.spec)
    statements: list[str] = []

    def record(conn, cursor, statement, *args) -> None:
        statements.append(statement.split(None, 1)[0].upper())

    event.listen(api.app.state.engine, "before_cursor_execute", record)
    try:
        for path in (f"/api/v1/jobs/{job['id']}", "/api/v1/jobs", f"/api/v1/videos/{video['id']}"):
            assert api.client.get(path, headers=t.auth).status_code == 200
    finally:
        event.remove(api.app.state.engine, "before_cursor_execute", record)
    assert statements and set(statements) <= {"SELECT"}, statements


# --- health, readiness, OpenAPI -------------------------------------------------------------------------


def test_health_and_readiness(make_api: Callable[..., Api]) -> None:
    api = make_api()
    assert api.client.get("/healthz").json() == {"status": "ok"}
    r = api.client.get("/readyz")
    assert r.status_code == 200, r.text
    assert r.json()["checks"] == {"database": "ok", "broker": "ok"}
    dead = make_api(broker_url=DEAD_BROKER_URL)
    assert dead.client.get("/healthz").status_code == 200
    r = dead.client.get("/readyz")
    assert r.status_code == 503
    assert r.json()["checks"]["broker"] != "ok" and r.json()["checks"]["database"] == "ok"


def test_openapi_is_served(api: Api) -> None:
    r = api.client.get("/api/v1/openapi.json")
    assert r.status_code == 200 and r.headers["content-type"].startswith("application/json")
    doc = r.json()
    assert doc["openapi"].startswith("3.")
    assert {"/api/v1/videos", "/api/v1/jobs", "/api/v1/jobs/{job_id}"} <= set(doc["paths"])


def test_unknown_routes_are_problems(api: Api) -> None:
    t = api.tenant()
    assert_problem(api.client.get("/api/v1/nothing-here", headers=t.auth), 404, "not-found")
    assert_problem(api.client.put("/api/v1/videos", headers=t.auth), 405, "method-not-allowed")


# the polling fast path (app.polling) and the key cache (app.authcache)


def _asgi_get(asgi: Any, url: str, headers: dict[str, str]) -> httpx.Response:
    async def go() -> httpx.Response:
        transport = httpx.ASGITransport(app=asgi)
        async with httpx.AsyncClient(transport=transport, base_url="http://t") as c:
            return await c.get(url, headers=headers)

    return asyncio.run(go())


def test_polling_fast_path_answers_successes_like_the_route(api: Api, clip: Clip) -> None:
    """The layer answers a valid key's successful polls itself (authenticating a key it does not
    remember), byte for byte what the FastAPI route answers, and passes every other request (no key,
    unknown key, unknown or foreign job, other paths, query strings) to the app."""
    from app.polling import PollingFastPath
    from app.schemas import JobOut

    t, other = api.tenant(), api.tenant()
    video = api.video(t, clip.data)
    job_id = api.job(t, video["id"], clip.spec)["id"]
    url = f"/api/v1/jobs/{job_id}"
    passed: list[str] = []

    async def downstream(scope: Any, receive: Any, send: Any) -> None:
        passed.append(scope["path"])
        await send({"type": "http.response.start", "status": 599, "headers": []})
        await send({"type": "http.response.body", "body": b""})

    layer = PollingFastPath(downstream, api.app.state)
    api.app.state.auth_cache.clear()
    first = _asgi_get(layer, url, t.auth)  # the layer looks the key up itself
    assert first.status_code == 200 and passed == []
    reference = api.client.get(url, headers=t.auth)
    assert reference.status_code == 200
    fast = _asgi_get(layer, url, t.auth)
    assert fast.status_code == 200 and passed == [] and first.content == fast.content
    assert fast.content == reference.content and fast.headers["etag"] == reference.headers["etag"]
    assert fast.headers["content-type"] == reference.headers["content-type"] == "application/json"
    with api.sessions() as s:  # the Core row serialises exactly like the ORM object
        orm_body = JobOut.model_validate(repo.get_job(s, t.org_id, job_id)).model_dump_json().encode()
    assert fast.content == orm_body
    tag = fast.headers["etag"]
    r304 = _asgi_get(layer, url, {**t.auth, "If-None-Match": f'"x", {tag}'})
    assert r304.status_code == 304 and r304.content == b"" and r304.headers["etag"] == tag
    assert _asgi_get(layer, url, {**t.auth, "If-None-Match": '"x"'}).status_code == 200
    api.client.get("/api/v1/jobs", headers=other.auth)  # the other tenant's key remembered too
    for path, headers in [
        (url, {}),
        (url, {"Authorization": "Bearer " + "x" * 40}),
        (url, {"Authorization": "Basic " + t.key}),
        (url, other.auth),  # another organisation's job: the route's 404
        (f"/api/v1/jobs/{'0' * 32}", t.auth),
        (f"{url}/result", t.auth),
        (f"{url}?x=1", t.auth),
    ]:
        passed.clear()
        assert _asgi_get(layer, path, headers).status_code == 599, path
        assert passed == [path.split("?")[0]]
    assert_problem(api.client.get(url, headers=other.auth), 404, "not-found")
    assert_problem(api.client.get(url, headers={"Authorization": "Bearer " + "x" * 40}), 401)


def test_polling_fast_path_is_never_stale_and_looks_a_key_up_once(api: Api, clip: Clip) -> None:
    """Every change of the row shows in the next answer (the body is reused only at the same revision),
    and concurrent requests of a key the process does not remember share one database look-up."""
    from app.polling import PollingFastPath

    t = api.tenant()
    job_id = api.job(t, api.video(t, clip.data)["id"], clip.spec)["id"]
    url = f"/api/v1/jobs/{job_id}"

    async def downstream(scope: Any, receive: Any, send: Any) -> None:
        raise AssertionError(f"fell through: {scope['path']}")

    layer = PollingFastPath(downstream, api.app.state)
    before = _asgi_get(layer, url, t.auth)
    assert before.json()["status"] == "queued"
    with api.sessions() as s:
        assert repo.claim(s, job_id)
        s.commit()
    with api.sessions() as s:
        assert repo.update_progress(s, job_id, "tracking", 0.25)
        s.commit()
    after = _asgi_get(layer, url, t.auth)
    assert after.json()["status"] == "running" and after.json()["progress"] == 0.25
    assert after.headers["etag"] != before.headers["etag"]
    assert after.content == api.client.get(url, headers=t.auth).content
    r304 = _asgi_get(layer, url, {**t.auth, "If-None-Match": before.headers["etag"]})
    assert r304.status_code == 200  # the old ETag no longer matches

    from sqlalchemy import event

    lookups: list[str] = []

    def count(conn: Any, cursor: Any, statement: str, *args: Any) -> None:
        if "FROM api_keys" in statement:
            lookups.append(statement)

    api.app.state.auth_cache.clear()

    async def many() -> list[int]:
        transport = httpx.ASGITransport(app=layer)
        async with httpx.AsyncClient(transport=transport, base_url="http://t") as c:
            rs = await asyncio.gather(*(c.get(url, headers=t.auth) for _ in range(50)))
        return [r.status_code for r in rs]

    event.listen(api.app.state.engine, "before_cursor_execute", count)
    try:
        assert asyncio.run(many()) == [200] * 50
    finally:
        event.remove(api.app.state.engine, "before_cursor_execute", count)
    calls = lookups

    async def leader_goes_away() -> Any:  # the request that started the look-up is cancelled
        api.app.state.auth_cache.clear()
        first = asyncio.ensure_future(layer._caller(t.key))
        await asyncio.sleep(0)
        second = asyncio.ensure_future(layer._caller(t.key))
        await asyncio.sleep(0)
        first.cancel()
        return await second

    assert asyncio.run(leader_goes_away()).id == t.org_id
    assert len(calls) == 1, len(calls)


def test_revoked_key_is_refused_once_the_cache_forgets_it(make_api: Callable[..., Api], clip: Clip) -> None:
    """A key revoked by another process works in this one for at most ``VBI_AUTH_CACHE_S``; with 0, not
    at all."""
    import time

    for ttl in (0.0, 0.5):
        api = make_api(auth_cache_s=ttl)
        t = api.tenant()
        job_id = api.job(t, api.video(t, clip.data)["id"], clip.spec)["id"]
        url = f"/api/v1/jobs/{job_id}"
        assert api.client.get(url, headers=t.auth).status_code == 200
        with dbmod.session_scope(api.sessions) as s:
            key_id = s.scalar(select(ApiKey.id).where(ApiKey.org_id == t.org_id))
            assert keys.revoke_key(s, t.org_id, key_id)
        if ttl:
            time.sleep(ttl + 0.2)
        for path in (url, "/api/v1/jobs", "/api/v1/videos"):
            assert_problem(api.client.get(path, headers=t.auth), 401, "unauthorized")


def test_auth_cache_expiry_capacity_and_forgetting() -> None:
    import time

    from app.authcache import AuthCache, Caller

    off = AuthCache(0)
    off.put("d", Caller("org", "k"))
    assert off.get("d") is None
    cache = AuthCache(60, max_entries=2)
    for i in range(3):
        cache.put(f"d{i}", Caller("org", f"k{i}"))
    assert cache.get("d0") is None and cache.get("d1") == Caller("org", "k1") and cache.get("d2")
    cache.forget_key("k1")
    assert cache.get("d1") is None and cache.get("d2") == Caller("org", "k2")
    short = AuthCache(0.05)
    short.put("d", Caller("org", "k"))
    assert short.get("d") is not None
    time.sleep(0.1)
    assert short.get("d") is None


def test_annotated_video_is_served_with_byte_ranges(api: Api, world: dict[str, Any], clip: Clip) -> None:
    a, job_id = world["a"], world["job"]["id"]
    url = f"/api/v1/jobs/{job_id}/annotated.mp4"
    whole = api.client.get(url, headers=a.auth)
    assert whole.status_code == 200 and whole.content == clip.data
    assert whole.headers["content-type"] == "video/mp4" and whole.headers["accept-ranges"] == "bytes"
    assert whole.headers["content-disposition"].startswith("inline")
    part = api.client.get(url, headers={**a.auth, "Range": "bytes=10-109"})
    assert part.status_code == 206 and part.content == clip.data[10:110]
    assert part.headers["content-range"] == f"bytes 10-109/{len(clip.data)}"
    # a job without one (annotation off or failed): 404 with a reason; a job not finished: 409
    other = api.job(a, world["video"]["id"], {**clip.spec, "frame": 1})
    other_url = f"/api/v1/jobs/{other['id']}/annotated.mp4"
    assert_problem(api.client.get(other_url, headers=a.auth), 409, "not-ready")
    api.finish(other["id"], clip.full_result_dir)
    doc = assert_problem(api.client.get(other_url, headers=a.auth), 404)
    assert "annotated video" in doc["detail"]


def test_videos_say_when_their_clip_will_be_deleted(make_api: Callable[..., Api], clip: Clip) -> None:
    from datetime import datetime, timedelta

    api = make_api(retention_days=7)
    t = api.tenant()
    video = api.video(t, clip.data)
    created = datetime.fromisoformat(video["created_at"])
    assert datetime.fromisoformat(video["raw_delete_after"]) == created + timedelta(days=7)
    job = api.job(t, video["id"], clip.spec)
    api.finish(job["id"], clip.full_result_dir)
    got = api.client.get(f"/api/v1/videos/{video['id']}", headers=t.auth).json()
    finished = datetime.fromisoformat(got["last_job_finished_at"])
    assert datetime.fromisoformat(got["raw_delete_after"]) == finished + timedelta(days=7)
    listed = api.client.get("/api/v1/videos", headers=t.auth).json()["items"][0]
    assert listed["raw_delete_after"] == got["raw_delete_after"]


# --- dashboard sessions (app.sessions, app/routes/session.py) and the dashboard's files ------------------

CSRF = sessions.CSRF_HEADER


def browser(api: Api) -> TestClient:
    """A client with its own cookie jar, as a browser is (``api.client`` stays cookie-free)."""
    return TestClient(api.app)


def sign_in(c: TestClient, key: str) -> str:
    """Sign ``c`` in with ``key``: the session's CSRF token."""
    r = c.post("/api/v1/session", json={"api_key": key}, headers={CSRF: "1"})
    assert r.status_code == 201, r.text
    return c.cookies[sessions.CSRF_COOKIE]


def _cookie_attrs(r: httpx.Response, name: str) -> tuple[str, set[str]]:
    (header,) = [v for v in r.headers.get_list("set-cookie") if v.startswith(f"{name}=")]
    value, *attrs = header.split(";")
    return value.split("=", 1)[1], {a.strip().lower() for a in attrs}


def test_session_sign_in_sets_an_http_only_strict_cookie(api: Api, world: dict[str, Any]) -> None:
    a = world["a"]
    c = browser(api)
    # no CSRF header, an unknown key, a malformed body: no session
    assert_problem(c.post("/api/v1/session", json={"api_key": a.key}), 403, "csrf-failed")
    unknown = {"api_key": f"vbi_{secrets.token_urlsafe(32)}"}
    assert_problem(c.post("/api/v1/session", json=unknown, headers={CSRF: "1"}), 401, "unauthorized")
    doc = assert_problem(c.post("/api/v1/session", json={}, headers={CSRF: "1"}), 422, "validation-error")
    assert [e["field"] for e in doc["errors"]] == ["api_key"]
    assert not c.cookies and api.count(WebSession) == 0

    r = c.post("/api/v1/session", json={"api_key": a.key}, headers={CSRF: "1"})
    assert r.status_code == 201, r.text
    body = r.json()
    assert body["org_id"] == a.org_id and body["via"] == "cookie" and body["expires_at"], body
    assert r.headers["cache-control"] == "no-store"
    token, attrs = _cookie_attrs(r, sessions.SESSION_COOKIE)
    assert {"httponly", "samesite=strict", "path=/"} <= attrs, attrs
    csrf, csrf_attrs = _cookie_attrs(r, sessions.CSRF_COOKIE)
    assert "httponly" not in csrf_attrs and "samesite=strict" in csrf_attrs, csrf_attrs
    assert a.key not in r.text and a.key not in str(r.headers) and token != csrf
    # only SHA-256 digests are stored
    with api.sessions() as s:
        row = s.scalar(select(WebSession))
        assert row.org_id == a.org_id and row.expires_at > row.created_at
        assert row.token_hash == hashlib.sha256(token.encode()).hexdigest()
        assert row.csrf_hash == hashlib.sha256(csrf.encode()).hexdigest()
    # the cookie alone authenticates: the organisation's objects
    assert c.get("/api/v1/session").json()["via"] == "cookie"
    assert c.get(f"/api/v1/videos/{world['video']['id']}").status_code == 200
    assert c.get(f"/api/v1/jobs/{world['job']['id']}/displacement.csv").status_code == 200
    assert c.get("/api/v1/jobs").json()["total"] == 1
    # a Bearer key wins over a cookie, and needs no CSRF token
    bearer = c.get("/api/v1/session", headers=world["b"].auth).json()
    assert (bearer["org_id"], bearer["via"], bearer["expires_at"]) == (world["b"].org_id, "bearer", None)
    # signing in again replaces the browser's session
    sign_in(c, a.key)
    assert api.count(WebSession) == 1


def test_cookie_requests_that_change_state_need_the_csrf_token(
    api: Api, world: dict[str, Any], clip: Clip
) -> None:
    a, b = world["a"], world["b"]
    c = browser(api)
    csrf = sign_in(c, a.key)
    other = browser(api)
    other_csrf = sign_in(other, b.key)
    video_id, job_id = world["video"]["id"], world["job"]["id"]
    changes: list[tuple[str, str, dict[str, Any]]] = [
        ("POST", "/api/v1/jobs", {"json": {"video_id": video_id, "spec": clip.spec}}),
        ("POST", f"/api/v1/jobs/{job_id}/cancel", {}),
        ("POST", "/api/v1/videos", {"content": clip.data, "headers": {"Content-Type": "video/mp4"}}),
        ("DELETE", f"/api/v1/videos/{video_id}", {}),
        ("DELETE", "/api/v1/session", {}),
        (
            "POST",
            "/api/v1/cameras",
            {"json": {"video_id": video_id, "board": "9x6", "square_mm": 25, "name": "x"}},
        ),
        ("DELETE", f"/api/v1/cameras/{world['camera_id']}", {}),
        (
            "POST",
            f"/api/v1/jobs/{job_id}/comparisons",
            {"files": {"file": ("s.csv", b"t,x\n"), "map": (None, "p4=x")}},
        ),
    ]
    for method, path, kw in changes:
        for bad in ({}, {CSRF: ""}, {CSRF: "1"}, {CSRF: secrets.token_urlsafe(24)}, {CSRF: other_csrf}):
            r = c.request(method, path, **{**kw, "headers": {**kw.get("headers", {}), **bad}})
            assert_problem(r, 403, "csrf-failed")
    # nothing changed, and the session lives
    assert api.count(Video) == 1 and api.count(Job) == 1 and api.count(WebSession) == 2
    assert api.count(CameraProfile) == 1 and api.count(Comparison) == 1
    assert c.get(f"/api/v1/jobs/{job_id}").json()["status"] == "succeeded"
    # with the session's own token they work
    r = c.post("/api/v1/jobs", json={"video_id": video_id, "spec": clip.spec}, headers={CSRF: csrf})
    assert r.status_code == 202, r.text
    if api.broker is not None:
        api.broker.job_ids.add(r.json()["id"])
    r = c.post("/api/v1/videos", content=clip.data, headers={"Content-Type": "video/mp4", CSRF: csrf})
    assert r.status_code == 201, r.text
    assert c.delete(f"/api/v1/videos/{r.json()['id']}", headers={CSRF: csrf}).status_code == 204
    # reads need no token
    assert c.get(f"/api/v1/videos/{video_id}/frames/0.jpg").status_code == 200


def test_sign_out_ends_the_session(api: Api, world: dict[str, Any]) -> None:
    c = browser(api)
    csrf = sign_in(c, world["a"].key)
    token = c.cookies[sessions.SESSION_COOKIE]
    r = c.delete("/api/v1/session", headers={CSRF: csrf})
    assert r.status_code == 204
    for name in (sessions.SESSION_COOKIE, sessions.CSRF_COOKIE):
        value, attrs = _cookie_attrs(r, name)
        assert value in ("", '""') and "max-age=0" in attrs, (name, attrs)
    assert not c.cookies and api.count(WebSession) == 0
    # a browser that kept the cookie is refused
    stale = {"Cookie": f"{sessions.SESSION_COOKIE}={token}"}
    assert_problem(api.client.get("/api/v1/videos", headers=stale), 401, "unauthorized")
    assert_problem(api.client.get("/api/v1/session", headers=stale), 401, "unauthorized")
    # with a Bearer key there is no session to end
    assert api.client.delete("/api/v1/session", headers=world["a"].auth).status_code == 204


def test_a_session_ends_at_its_expiry_and_with_its_key(api: Api, world: dict[str, Any]) -> None:
    from datetime import timedelta

    a = world["a"]
    with dbmod.session_scope(api.sessions) as s:
        org_id, key_id = keys.authenticate_ids(s, a.key)
        expired = sessions.open_session(s, org_id, key_id, ttl=timedelta(seconds=-1))
    cookie = {"Cookie": f"{sessions.SESSION_COOKIE}={expired.token}"}
    doc = assert_problem(api.client.get("/api/v1/videos", headers=cookie), 401, "unauthorized")
    assert "sign in again" in doc["detail"]
    c = browser(api)
    sign_in(c, a.key)
    assert api.count(WebSession) == 1  # opening a session removed the expired one
    assert c.get("/api/v1/videos").status_code == 200
    with dbmod.session_scope(api.sessions) as s:
        assert keys.revoke_key(s, org_id, key_id)
    assert_problem(c.get("/api/v1/videos"), 401, "unauthorized")


def test_another_organisations_session_sees_nothing(api: Api, world: dict[str, Any]) -> None:
    """The isolation of test_another_organisations_ids_answer_like_missing_ones, signed in with a cookie."""
    b = browser(api)
    csrf = sign_in(b, world["b"].key)
    mine, random_ids = world_ids(world)
    for method, template in api_routes(api.app):
        if not PARAM.search(template):
            continue
        theirs = call(api_with(api, b), method, fill(template, mine), {CSRF: csrf})
        missing = call(api_with(api, b), method, fill(template, random_ids), {CSRF: csrf})
        doc = assert_problem(theirs, 404)
        assert doc["title"] == assert_problem(missing, 404)["title"], (method, template)
    for path in ("/api/v1/videos", "/api/v1/jobs", "/api/v1/cameras"):
        assert b.get(path).json()["total"] == 0
    assert b.get("/api/v1/session").json()["org_id"] == world["b"].org_id
    assert api.count(Video) == 1 and api.count(Job) == 1


def api_with(api: Api, client: TestClient) -> Api:
    """``api`` whose requests go through ``client`` (for :func:`call`)."""
    return Api(api.app, client, api.settings, api.sessions, api.broker)


def test_dashboard_pages_and_files(api: Api) -> None:
    r = api.client.get("/")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    csp = r.headers["content-security-policy"]
    assert "script-src 'self'" in csp and "default-src 'none'" in csp and "frame-ancestors 'none'" in csp
    assert "unsafe-eval" not in csp and "'unsafe-inline'" not in csp.split("script-src")[1].split(";")[0]
    assert "<script" in r.text and not re.search(r"<script(?![^>]*\bsrc=)[^>]*>", r.text), "an inline script"
    for name in re.findall(r'(?:src|href)="/static/([^"]+)"', r.text):
        assert api.client.get(f"/static/{name}").status_code == 200, name
    js = api.client.get("/static/app.js")
    assert js.headers["content-type"].startswith("text/javascript")
    for name in re.findall(r'from "\./([\w-]+\.js)"', js.text):
        assert api.client.get(f"/static/{name}").status_code == 200, name
    plotly = api.client.get("/static/plotly.min.js")
    assert plotly.status_code == 200 and plotly.headers["content-type"].startswith("text/javascript")
    assert len(plotly.content) > 1_000_000
    for bad in ("../main.py", "..%2Fmain.py", "index.html", "nope.js", "app.js.map", "%2e%2e/sessions.py"):
        assert_problem(api.client.get(f"/static/{bad}"), 404)


def test_no_route_serves_an_unredacted_frame(make_api: Callable[..., Api], bus_clip: Any) -> None:
    """bus.jpg made into a clip: every frame the API (and so the dashboard, which shows only these)
    serves has the people's heads and torsos blurred (Laplacian variance ≤ 15 % of the clip's); the
    only other images are the annotated video's (tests/pipeline/test_annotate.py, the same check)."""
    from pipeline.video import iter_frames
    from tests.conftest import people_blurred

    api = make_api(max_upload_bytes=64 * MiB)
    t = api.tenant()
    video = api.video(t, bus_clip.path.read_bytes())
    frames = {f.index: f.bgr for f in iter_frames(bus_clip.path, color=True)}
    for k in (0, 7, bus_clip.frames - 1):
        r = api.client.get(f"/api/v1/videos/{video['id']}/frames/{k}.jpg", headers=t.auth)
        assert r.status_code == 200 and r.headers["content-type"] == "image/jpeg"
        shown = cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_COLOR)
        for x, y, ratio in people_blurred(frames[k], shown, bus_clip.people(k)):
            assert ratio <= 0.15, (k, (x, y), ratio)
        again = api.client.get(f"/api/v1/videos/{video['id']}/frames/{k}.jpg", headers=t.auth)
        assert again.content == r.content  # the cached copy is the redacted one
    assert not [p for p in api.stored_files() if "previews" in p and not p.endswith(".jpg")]


def test_revision_reader_follows_commits_in_an_odd_path(tmp_path: Path) -> None:
    """The fast path's read-only connection opens a database whose path needs percent-encoding, sees each
    commit at the next read, and is refused for an in-memory database (the layer then reads the row)."""
    from sqlalchemy import text

    from app.db import make_engine
    from app.polling import SqliteRevisions

    db_file = tmp_path / "a dir #1?x" / "vbi.db"
    engine = make_engine(f"sqlite:///{db_file}")
    with engine.begin() as conn:
        conn.execute(text("CREATE TABLE jobs (id TEXT, org_id TEXT, revision INTEGER)"))
        conn.execute(text("INSERT INTO jobs VALUES ('j', 'o', 1)"))
    reader = SqliteRevisions(engine)
    try:
        assert reader.revision("o", "j") == 1 and reader.revision("other", "j") is None
        with engine.begin() as conn:
            conn.execute(text("UPDATE jobs SET revision = 2"))
        assert reader.revision("o", "j") == 2
    finally:
        reader.close()
        engine.dispose()
    with pytest.raises(ValueError, match="file-backed"):
        SqliteRevisions(make_engine("sqlite://"))
