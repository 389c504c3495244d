"""Camera calibration through the whole stack: a real Celery worker runs the ``calibrate`` jobs of
``POST /api/v1/cameras`` on a rendered checkerboard clip (``pipeline.synth_board``), on both backends.

A good clip gives a profile whose lens is the clip's (within 2 %: the pipeline's own tests hold the 0.5 %
of issue 7 on larger clips); a board size that does not match fails the job with the calibration's message
(naming the client's file, not the stored one) and stores nothing; a cancel while the calibration runs
stops it (the calibration polls for it per frame and candidate) and ends the job ``cancelled``.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from app.models import CameraProfile
from pipeline.synth_board import BoardConfig, render_board
from tests.e2e import harness as h


@pytest.fixture(scope="module")
def board(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    """A 2 s checkerboard clip (320×240, 15 fps, 7×5 inner corners of 20 mm) and its true lens."""
    cfg = BoardConfig(width=320, height=240, fps=15.0, duration_s=2.0, board=(7, 5), square_mm=20.0)
    out = render_board(cfg, tmp_path_factory.mktemp("e2e_board"))
    return out.clip, cfg.true_camera()


def _calibrate(c, video_id: str, board: str = "7x5", name: str = "phone") -> dict:
    r = c.post(
        "/api/v1/cameras", json={"video_id": video_id, "board": board, "square_mm": 20.0, "name": name}
    )
    assert r.status_code == 202, r.text
    assert r.json()["kind"] == "calibrate"
    return r.json()


def test_calibration_jobs_on_a_real_worker(stack: h.Stack, board: tuple[Path, dict]) -> None:
    clip, truth = board
    stack.upgrade()
    worker = stack.start_worker()
    api = stack.start_api()
    stack.wait_api_ready(api)
    stack.wait_worker_ready(worker)
    with stack.client() as c:
        video = h.upload_raw(c, clip, "board.mp4")

        job = _calibrate(c, video["id"])
        poll = h.poll_job(c, job["id"], h.succeeded, 120, stack.logs)
        done = poll.job
        assert done["stage"] == "done" and done["progress"] == 1.0 and done["attempts"] == 1, done
        page = c.get("/api/v1/cameras", params={"job_id": job["id"]}).json()
        assert page["total"] == 1, page
        profile = c.get(f"/api/v1/cameras/{page['items'][0]['id']}").json()
        assert profile["name"] == "phone" and profile["source_video_id"] == video["id"]
        cam = profile["camera"]
        assert cam["model"] == "pinhole" and len(cam["dist"]) == 5
        for k in ("fx", "fy", "cx", "cy"):
            assert abs(cam[k] - truth[k]) <= 0.02 * truth[k], (k, cam[k], truth[k])
        assert profile["rms_px"] < 0.3 and profile["views_used"] >= 5, profile
        assert len(profile["report"]["views"]) == profile["views_used"]
        h.record(f"[{stack.kind}] calibration job (320×240, 2 s at 15 fps) created → succeeded", poll.seconds)

        # a board of another size: the job fails with the calibration's message, nothing is stored
        bad = _calibrate(c, video["id"], board="9x6")
        failed = h.poll_job(c, bad["id"], lambda j: j["status"] == "failed", 120, stack.logs).job
        err = failed["error"]
        assert err["type"].endswith("/invalid-input") and err["status"] == 422, err
        assert "no 9×6 checkerboard found" in err["detail"] and err["detail"].startswith("board.mp4:"), err
        assert video["id"] not in err["detail"], err  # the stored clip's name never shows

        # cancelled while it runs: the calibration stops and the job ends cancelled, nothing stored
        third = _calibrate(c, video["id"], name="never")
        h.poll_job(c, third["id"], lambda j: j["status"] == "running", 60, stack.logs)
        assert c.post(f"/api/v1/jobs/{third['id']}/cancel").status_code == 202
        cancelled = h.poll_job(c, third["id"], lambda j: j["status"] == "cancelled", 30, stack.logs).job
        assert cancelled["finished_at"] is not None
        h.wait_for(
            lambda: h.iter_lines([worker], r"vbi\.analyze\[.*\] succeeded in .*'cancelled'"),
            120,
            "the cancelled calibration's task to return",
            stack.logs,
        )
        assert c.get(f"/api/v1/jobs/{third['id']}").json()["status"] == "cancelled"
        assert c.get("/api/v1/cameras").json()["total"] == 1

    assert h.count_rows(stack.database.url, CameraProfile) == 1
    tasks = h.iter_lines([worker], r"Task vbi\.analyze\[.*\] succeeded in .*'(succeeded|failed|cancelled)'")
    assert len(tasks) == 3, worker.tail()
