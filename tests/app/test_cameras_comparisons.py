"""Camera profiles (``/api/v1/cameras``) and sensor comparisons (``/api/v1/jobs/{id}/comparisons``) through
FastAPI's TestClient, on SQLite and PostgreSQL (the ``db_url`` fixtures), with the broker of
``tests/app/test_api.py``. No worker runs: a calibration job is finished here as the worker does it (a real
``pipeline.calibration.calibrate`` on a rendered checkerboard clip, its profile stored in the transaction
that finishes the row); ``tests/e2e/test_stack.py`` runs the real worker.

- profiles: create (a queued job of kind ``calibrate``, enqueued once), list (paginated, by job), one (with
  the report), delete; bad requests; another organisation's profiles answer 404;
- a spec naming a profile gets the profile's lens model at creation (kept when the profile is deleted); an
  unknown or foreign profile is a 422 on ``spec.camera.profile``;
- comparisons: a sensor record built from the synthetic truth gives what ``pipeline.compare`` gives on the
  same files; one built from the job's own displacement with a known lag gives that lag back; bad records
  and requests are 422 problems naming the field, and nothing is stored.
"""

from __future__ import annotations

import io
import json
import secrets
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app import db as dbmod
from app import repositories as repo
from app.models import CameraProfile, Comparison, Job
from pipeline import synth
from pipeline.calibration import Calibration, calibrate
from pipeline.compare import Pairing, compare, write_comparison
from pipeline.results import read_csv
from pipeline.synth_board import BoardConfig, render_board
from tests.app import test_api as base
from tests.app.test_api import Api, Broker, Clip, Tenant, assert_problem

# the fixtures of test_api.py (an app on both databases, the broker, the small analysed clip)
api, broker, clip, make_api = base.api, base.broker, base.clip, base.make_api

BOARD = (7, 5)
SQUARE_MM = 20.0
LAG_S = 0.137  # sensor time = vision time + lag
FS_HZ = 100.0


@dataclass(frozen=True)
class BoardClip:
    data: bytes
    path: Path
    truth: dict[str, Any]
    calibration: Calibration  # what the worker's calibrate() gives for this clip


@pytest.fixture(scope="session")
def board_clip(tmp_path_factory: pytest.TempPathFactory) -> BoardClip:
    """A small checkerboard clip (320×240, 2 s at 15 fps, 7×5 inner corners) and its calibration."""
    d = tmp_path_factory.mktemp("board")
    cfg = BoardConfig(width=320, height=240, fps=15.0, duration_s=2.0, board=BOARD, square_mm=SQUARE_MM)
    out = render_board(cfg, d)
    cal = calibrate(out.clip, BOARD, SQUARE_MM)
    return BoardClip(out.clip.read_bytes(), out.clip, cfg.true_camera(), cal)


def calibrate_body(video_id: str, **over: Any) -> dict[str, Any]:
    return {"video_id": video_id, "board": "7x5", "square_mm": SQUARE_MM, "name": "phone A", **over}


def finish_calibration(api: Api, job_id: str, cal: Calibration) -> None:
    """What the worker does with a successful calibration: the profile, stored as the row finishes."""
    with dbmod.session_scope(api.sessions) as s:
        assert repo.claim(s, job_id)
    with dbmod.session_scope(api.sessions) as s:
        job = s.get(Job, job_id)
        report = {k: v for k, v in cal.report().items() if k != "camera"}
        repo.create_camera_profile(
            s,
            job.org_id,
            name=job.spec["name"],
            camera=cal.camera,
            report=report,
            source_job_id=job.id,
            source_video_id=job.video_id,
        )
        assert repo.finish(s, job_id, "succeeded")


def make_profile(api: Api, t: Tenant, board: BoardClip, name: str = "phone A") -> dict[str, Any]:
    """Upload the board clip, create the profile through the API, finish its job: the profile."""
    video = api.video(t, board.data)
    r = api.client.post("/api/v1/cameras", json=calibrate_body(video["id"], name=name), headers=t.auth)
    assert r.status_code == 202, r.text
    finish_calibration(api, r.json()["id"], board.calibration)
    page = api.client.get("/api/v1/cameras", params={"job_id": r.json()["id"]}, headers=t.auth).json()
    assert page["total"] == 1
    return page["items"][0]


# --- camera profiles ------------------------------------------------------------------------------------


def test_camera_profile_create_list_get_delete(api: Api, board_clip: BoardClip, broker: Broker) -> None:
    t = api.tenant()
    video = api.video(t, board_clip.data)
    r = api.client.post("/api/v1/cameras", json=calibrate_body(video["id"], fisheye=False), headers=t.auth)
    assert r.status_code == 202, r.text
    job = r.json()
    broker.job_ids.add(job["id"])
    assert r.headers["Location"] == f"/api/v1/jobs/{job['id']}" and r.headers["ETag"]
    assert (job["kind"], job["status"], job["video_id"]) == ("calibrate", "queued", video["id"])
    assert job["spec"] == {"board": [7, 5], "square_mm": SQUARE_MM, "model": "pinhole", "name": "phone A"}
    assert broker.messages_for(job["id"]) == 1  # the workers' one task: it dispatches on the kind
    # a calibration job is a job like any other: polled, listed (by kind), without result files
    polled = api.client.get(f"/api/v1/jobs/{job['id']}", headers=t.auth).json()
    assert polled["kind"] == "calibrate"
    assert api.client.get("/api/v1/jobs", params={"kind": "calibrate"}, headers=t.auth).json()["total"] == 1
    assert api.client.get("/api/v1/jobs", params={"kind": "analyze"}, headers=t.auth).json()["total"] == 0
    doc = assert_problem(api.client.get("/api/v1/jobs", params={"kind": "x"}, headers=t.auth), 422)
    assert [e["field"] for e in doc["errors"]] == ["kind"]
    assert api.client.get("/api/v1/cameras", headers=t.auth).json()["total"] == 0  # not finished yet

    finish_calibration(api, job["id"], board_clip.calibration)
    page = api.client.get("/api/v1/cameras", headers=t.auth).json()
    assert (page["total"], page["next_offset"]) == (1, None)
    (item,) = page["items"]
    cal = board_clip.calibration
    assert item["name"] == "phone A" and item["model"] == "pinhole" and item["camera"] == cal.camera
    assert item["rms_px"] == pytest.approx(cal.rms_px, abs=1e-5) and item["views_used"] == len(cal.views)
    assert item["warnings"] == cal.warnings and item["report"] is None  # reports in the one-item route only
    assert (item["source_job_id"], item["source_video_id"]) == (job["id"], video["id"])
    assert abs(item["camera"]["fx"] - board_clip.truth["fx"]) < 0.02 * board_clip.truth["fx"]
    assert api.client.get("/api/v1/cameras", params={"job_id": "0" * 32}, headers=t.auth).json()["total"] == 0

    one = api.client.get(f"/api/v1/cameras/{item['id']}", headers=t.auth).json()
    assert {k: v for k, v in one.items() if k != "report"} == {k: v for k, v in item.items() if k != "report"}
    assert one["report"]["board"] == [7, 5] and one["report"]["rms_px"] == item["rms_px"]
    assert len(one["report"]["views"]) == len(cal.views) and "camera" not in one["report"]
    for name in ("result", "displacement.csv"):  # a calibration makes a profile, not result files
        doc = assert_problem(api.client.get(f"/api/v1/jobs/{job['id']}/{name}", headers=t.auth), 409)
        assert "/api/v1/cameras?job_id=" in doc["detail"]

    # a profile outlives its clip: the video and its calibration job deleted, the profile stays
    assert api.client.delete(f"/api/v1/videos/{video['id']}", headers=t.auth).status_code == 204
    assert api.client.get(f"/api/v1/cameras/{item['id']}", headers=t.auth).status_code == 200
    r = api.client.delete(f"/api/v1/cameras/{item['id']}", headers=t.auth)
    assert r.status_code == 204 and r.content == b""
    assert_problem(api.client.get(f"/api/v1/cameras/{item['id']}", headers=t.auth), 404, "not-found")
    assert_problem(api.client.delete(f"/api/v1/cameras/{item['id']}", headers=t.auth), 404, "not-found")
    assert api.count(CameraProfile) == 0


def test_camera_profiles_are_paginated(api: Api, board_clip: BoardClip) -> None:
    t = api.tenant()
    ids = [make_profile(api, t, board_clip, name=f"cam {i}")["id"] for i in range(3)]
    seen, offset = [], 0
    while offset is not None:
        page = api.client.get("/api/v1/cameras", params={"limit": 2, "offset": offset}, headers=t.auth).json()
        assert page["total"] == 3 and len(page["items"]) <= 2
        seen += [p["id"] for p in page["items"]]
        offset = page["next_offset"]
    assert seen == ids[::-1]  # newest first


BAD_CAMERA_BODIES: dict[str, tuple[dict[str, Any], str]] = {
    "board not COLSxROWS": ({"board": "nine by six"}, "board"),
    "board too small": ({"board": "1x6"}, "board"),
    "square_mm zero": ({"square_mm": 0}, "square_mm"),
    "square_mm text": ({"square_mm": "big"}, "square_mm"),
    "no name": ({"name": ""}, "name"),
    "fisheye not a bool": ({"fisheye": "maybe"}, "fisheye"),
    "unknown field": ({"lens": "wide"}, "lens"),
}


@pytest.mark.parametrize("case", sorted(BAD_CAMERA_BODIES))
def test_bad_camera_requests_name_the_field(api: Api, board_clip: BoardClip, case: str) -> None:
    t = api.tenant()
    video = api.video(t, board_clip.data)
    change, field = BAD_CAMERA_BODIES[case]
    r = api.client.post("/api/v1/cameras", json=calibrate_body(video["id"], **change), headers=t.auth)
    doc = assert_problem(r, 422, "validation-error")
    assert [e["field"] for e in doc["errors"]] == [field], doc
    assert api.count(Job) == 0


def test_cameras_of_another_organisation(api: Api, board_clip: BoardClip, clip: Clip) -> None:
    a, b = api.tenant(), api.tenant()
    profile = make_profile(api, a, board_clip)
    video_a = api.client.get("/api/v1/videos", headers=a.auth).json()["items"][0]
    for method in ("GET", "DELETE"):
        theirs = api.client.request(method, f"/api/v1/cameras/{profile['id']}", headers=b.auth)
        missing = api.client.request(method, f"/api/v1/cameras/{secrets.token_hex(16)}", headers=b.auth)
        assert assert_problem(theirs, 404, "not-found")["title"] == assert_problem(missing, 404)["title"]
    assert api.client.get("/api/v1/cameras", headers=b.auth).json() == {
        "items": [],
        "total": 0,
        "limit": 50,
        "offset": 0,
        "next_offset": None,
    }
    # B can neither calibrate from A's clip nor name A's profile in a spec
    r = api.client.post("/api/v1/cameras", json=calibrate_body(video_a["id"]), headers=b.auth)
    doc = assert_problem(r, 422, "validation-error")
    assert [e["field"] for e in doc["errors"]] == ["video_id"]
    video_b = api.video(b, clip.data)
    spec = {**clip.spec, "camera": {"profile": profile["id"]}}
    doc = assert_problem(api.create_job(b, video_b["id"], spec), 422, "validation-error")
    message = f"no camera profile '{profile['id']}'"
    assert doc["errors"] == [{"field": "spec.camera.profile", "message": message}]
    assert api.client.get(f"/api/v1/cameras/{profile['id']}", headers=a.auth).status_code == 200
    assert api.count(Job, org_id=b.org_id) == 0


def test_a_spec_naming_a_profile_gets_its_lens(api: Api, board_clip: BoardClip, clip: Clip) -> None:
    t = api.tenant()
    profile = make_profile(api, t, board_clip)
    video = api.video(t, clip.data)
    job = api.job(t, video["id"], {**clip.spec, "camera": {"profile": profile["id"]}})
    assert job["kind"] == "analyze"
    assert job["spec"]["camera"] == profile["camera"]  # the lens itself: the job runs the same later
    assert "profile" not in json.dumps(job["spec"])  # the spec's camera objects have no room for the id
    assert api.client.delete(f"/api/v1/cameras/{profile['id']}", headers=t.auth).status_code == 204
    kept = api.client.get(f"/api/v1/jobs/{job['id']}", headers=t.auth).json()
    assert kept["spec"]["camera"] == profile["camera"]
    # unknown, empty and malformed profiles
    cases = {
        "0" * 32: f"no camera profile '{'0' * 32}'",
        profile["id"]: f"no camera profile '{profile['id']}'",  # deleted
        "": "must not be empty",
        5: "must be a string (got 5)",
    }
    for ref, message in cases.items():
        r = api.create_job(t, video["id"], {**clip.spec, "camera": {"profile": ref}})
        doc = assert_problem(r, 422, "validation-error")
        assert doc["errors"] == [{"field": "spec.camera.profile", "message": message}], doc
    assert api.count(Job, org_id=t.org_id, kind="analyze") == 1


# --- comparisons ----------------------------------------------------------------------------------------


def sensor_csv(
    t_s: np.ndarray,
    y: np.ndarray,
    *,
    lag_s: float = LAG_S,
    offset_mm: float = 1.5,
    noise_mm: float = 0.0,
    t_from: float = -0.5,
    t_to: float = 1.5,
) -> bytes:
    """An LVDT ``LVDT1[mm]`` at 100 Hz on the sensor's clock: ``y(t_s)`` interpolated at sensor time − lag,
    plus a zero offset and noise."""
    ts = np.arange(t_from, t_to, 1.0 / FS_HZ)
    ok = np.isfinite(y)
    v = np.interp(ts - lag_s, t_s[ok], y[ok]) + offset_mm
    v += np.random.default_rng(0).normal(0.0, noise_mm, ts.size) if noise_mm else 0.0
    rows = "".join(f"{a:.6f},{b:.6f}\n" for a, b in zip(ts, v, strict=True))
    return ("time[s],LVDT1[mm]\n" + rows).encode()


def truth_csv(clip: Clip, **kw: Any) -> bytes:
    truth = synth.load_truth(clip.path.parent / "truth.csv")
    return sensor_csv(truth["t_s"], truth["p4_dy_mm"], noise_mm=0.002, **kw)


def vision_csv(clip: Clip, **kw: Any) -> bytes:
    disp = read_csv(clip.result_dir / "displacement.csv")
    y = np.where(disp["p4_valid"] == 1, disp["p4_dy_mm"], np.nan)
    return sensor_csv(disp["t_s"], y, **kw)


def finished_job(api: Api, t: Tenant, clip: Clip) -> dict[str, Any]:
    video = api.video(t, clip.data)
    job = api.job(t, video["id"], clip.spec)
    api.finish(job["id"], clip.result_dir)
    return job


def post_comparison(
    api: Api, t: Tenant, job_id: str, data: bytes | None, filename: str = "lvdt.csv", **fields: str
) -> Any:
    """A multipart request: ``file`` (when ``data`` is given) and the text fields (``map`` p4=LVDT1 unless
    given)."""
    form = {"map": "p4=LVDT1", **fields}
    parts: dict[str, Any] = {k: (None, v) for k, v in form.items()}  # text parts, multipart even with no file
    if data is not None:
        parts["file"] = (filename, io.BytesIO(data), "text/csv")
    return api.client.post(f"/api/v1/jobs/{job_id}/comparisons", files=parts, headers=t.auth)


def test_comparison_against_a_finished_job(api: Api, clip: Clip, tmp_path: Path) -> None:
    t = api.tenant()
    job = finished_job(api, t, clip)
    url = f"/api/v1/jobs/{job['id']}/comparisons"
    assert api.client.get(url, headers=t.auth).json()["total"] == 0

    # the truth as a sensor: the service gives exactly what pipeline.compare gives on the same files
    data = truth_csv(clip)
    fields = {"lag_s": str(LAG_S)}  # the lag known: no search
    r = post_comparison(api, t, job["id"], data, **fields)
    assert r.status_code == 201, r.text
    got = r.json()
    assert r.headers["Location"] == f"{url}/{got['id']}"
    (tmp_path / "lvdt.csv").write_bytes(data)
    want = compare(clip.result_dir, tmp_path / "lvdt.csv", [Pairing("p4", "LVDT1")], lag_s=LAG_S)
    expected = {**want.summary(), "result_dir": f"/api/v1/jobs/{job['id']}", "sensors_file": "lvdt.csv"}
    assert got["summary"] == expected
    pair = got["summary"]["pairs"][0]
    assert got["summary"]["lag_s"] == pytest.approx(LAG_S, abs=1e-9)
    assert pair["kind"] == "displacement" and pair["samples"] == 20 and pair["rmse_mm"] > 0
    assert got["request"] == {
        "filename": "lvdt.csv",
        "size_bytes": len(data),
        "map": ["p4=LVDT1"],
        "kinds": {},
        "units": {},
        "time_column": None,
        "fs_hz": None,
        "lag_s": LAG_S,
        "lag_guess_s": None,
        "max_lag_s": None,
        "f_min_hz": None,
        "f_max_hz": None,
    }
    aligned = api.client.get(got["aligned_csv"], headers=t.auth)
    assert aligned.status_code == 200 and aligned.headers["content-type"].startswith("text/csv")
    paths = write_comparison(want, tmp_path / "out")
    assert aligned.content == (tmp_path / "out" / "aligned.csv").read_bytes() and len(paths) == 2

    # the job's own displacement on the sensor's clock: the lag is found back (within a sensor sample)
    r = post_comparison(api, t, job["id"], vision_csv(clip), filename="vision as lvdt.csv")
    assert r.status_code == 201, r.text
    found = r.json()["summary"]
    assert abs(found["lag_s"] - LAG_S) <= 1.0 / FS_HZ, found["lag"]
    assert found["pairs"][0]["correlation"] > 0.99 and found["pairs"][0]["rmse_mm"] < 0.02
    assert found["sensors_file"] == "vision as lvdt.csv"

    page = api.client.get(url, headers=t.auth).json()
    assert page["total"] == 2 and [c["id"] for c in page["items"]] == [r.json()["id"], got["id"]]
    one = api.client.get(f"{url}/{got['id']}", headers=t.auth).json()
    assert one == got
    assert api.count(Comparison, job_id=job["id"]) == 2
    # deleting the video deletes its jobs' comparisons
    assert api.client.delete(f"/api/v1/videos/{job['video_id']}", headers=t.auth).status_code == 204
    assert api.count(Comparison) == 0
    assert_problem(api.client.get(url, headers=t.auth), 404, "not-found")


def _bad_cell(clip: Clip) -> bytes:
    lines = vision_csv(clip).decode().splitlines()
    lines[5] = lines[5].split(",")[0] + ",n/a"
    return ("\n".join(lines) + "\n").encode()


# case → (sensor CSV maker or None, form fields, field, words in the message)
BAD_COMPARISONS: dict[str, tuple[Callable[[Clip], bytes] | None, dict[str, str], str, str]] = {
    "no overlap in time": (lambda c: vision_csv(c, t_from=50.0, t_to=60.0), {}, "file", "no overlap in time"),
    "unknown point": (vision_csv, {"map": "p9=LVDT1"}, "map", "'p9' names no bridge point"),
    "a reference point": (vision_csv, {"map": "s1=LVDT1"}, "map", "'s1' is a reference point"),
    "unknown column": (vision_csv, {"map": "p4=LVDT7"}, "map", "no sensor column 'LVDT7'"),
    "non-numeric cell": (_bad_cell, {}, "file", "line 6, column 'LVDT1[mm]': 'n/a' is not a number"),
    "malformed map": (vision_csv, {"map": "p4"}, "map", "expected POINT=SENSOR"),
    "no map": (vision_csv, {"map": ""}, "map", "required"),
    "no file": (None, {}, "file", "required"),
    "fs_hz not a number": (vision_csv, {"fs_hz": "fast"}, "fs_hz", "must be a number"),
    "time column and rate": (vision_csv, {"fs_hz": "100", "time_column": "time"}, "fs_hz", "not both"),
    "unknown time column": (vision_csv, {"time_column": "clock"}, "time_column", "no time column 'clock'"),
    "bad kind": (vision_csv, {"kinds": "LVDT1=velocity"}, "kinds", "displacement or acceleration"),
    "malformed kinds": (vision_csv, {"kinds": "LVDT1"}, "kinds", "expected SENSOR=VALUE"),
    "unknown unit": (vision_csv, {"units": "LVDT1=furlong"}, "units", "unknown unit 'furlong'"),
    "unknown field": (vision_csv, {"lag": "0.1"}, "lag", "unknown field"),
    "lag not a number": (vision_csv, {"lag_s": "soon"}, "lag_s", "must be a number"),
}


@pytest.mark.parametrize("case", sorted(BAD_COMPARISONS))
def test_bad_comparisons_are_problems_and_store_nothing(api: Api, clip: Clip, case: str) -> None:
    t = api.tenant()
    job = finished_job(api, t, clip)
    make, fields, field, words = BAD_COMPARISONS[case]
    r = post_comparison(api, t, job["id"], make(clip) if make else None, **fields)
    doc = assert_problem(r, 422, "validation-error")
    assert [e["field"] for e in doc["errors"]] == [field], doc
    assert words in doc["errors"][0]["message"] and words in doc["detail"], doc
    assert "/tmp" not in r.text and "vbi-compare" not in r.text  # no server path in the message
    assert api.count(Comparison) == 0


def test_comparisons_need_a_succeeded_analysis(
    make_api: Callable[..., Api], board_clip: BoardClip, clip: Clip
) -> None:
    api = make_api(max_sensor_csv_bytes=3000)
    a, b = api.tenant(), api.tenant()
    video = api.video(a, clip.data)
    queued = api.job(a, video["id"], clip.spec)
    data = vision_csv(clip)
    doc = assert_problem(post_comparison(api, a, queued["id"], data), 409, "not-ready")
    assert "queued" in doc["detail"]
    profile = make_profile(api, a, board_clip)
    doc = assert_problem(post_comparison(api, a, profile["source_job_id"], data), 409, "not-ready")
    assert "calibration" in doc["detail"]
    done = finished_job(api, a, clip)
    assert len(data) > 3000
    assert_problem(post_comparison(api, a, done["id"], data), 413, "too-large")
    url = f"/api/v1/jobs/{done['id']}/comparisons"
    assert_problem(api.client.post(url, json={"map": "p4=LVDT1"}, headers=a.auth), 415)
    small = vision_csv(clip, t_from=-0.1, t_to=0.7)  # under the limit: accepted
    assert len(small) <= 3000
    r = post_comparison(api, a, done["id"], small, max_lag_s="0.3")
    assert r.status_code == 201, r.text
    cid = r.json()["id"]
    # another organisation: 404 like a missing job, nothing stored for it
    for path in (url, f"{url}/{cid}", f"{url}/{cid}/aligned.csv"):
        theirs = api.client.get(path, headers=b.auth)
        missing = api.client.get(path.replace(done["id"], secrets.token_hex(16)), headers=b.auth)
        assert assert_problem(theirs, 404, "not-found")["title"] == assert_problem(missing, 404)["title"]
    assert_problem(post_comparison(api, b, done["id"], small), 404, "not-found")
    assert api.count(Comparison) == 1
