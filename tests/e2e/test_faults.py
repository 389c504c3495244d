"""Faults against real parts (embedded Valkey, real Celery worker processes, SQLite; the SIGKILL test on
PostgreSQL + Redis too): a worker killed in the middle of a job, the broker restarted with jobs queued,
a broker message lost, a cancel of a running job, and a clip that kills its worker every time.

The lost-job sweep (``vbi.requeue_lost``) runs from the worker's beat, with short intervals here:
``VBI_JOB_HEARTBEAT_TIMEOUT_S=3`` (a running job whose row was not touched for 3 s lost its worker) and
``VBI_REQUEUE_SWEEP_S=1``.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import httpx

from app.models import JobResult
from tests.e2e import harness as h

SWEEP = {"VBI_JOB_HEARTBEAT_TIMEOUT_S": 3, "VBI_REQUEUE_SWEEP_S": 1}


def _spec(clip_dir: Path) -> dict:
    return json.loads((clip_dir / "spec.json").read_text())


def _start(stack: h.Stack, *, worker: bool = True, **worker_env) -> tuple[h.Proc, h.Proc | None]:
    stack.upgrade()
    api = stack.start_api(use_cli=False)  # uvicorn itself here (test_stack runs `vbi api`)
    w = stack.start_worker(**worker_env) if worker else None
    stack.wait_api_ready(api)
    if w is not None:
        stack.wait_worker_ready(w)
    return api, w


def _kill_worker(stack: h.Stack, worker: h.Proc) -> None:
    """SIGKILL the worker's whole process group (main process, pool child, beat) and make sure it is gone."""
    worker.kill_group()
    h.wait_for(
        lambda: not h.group_members(worker.pid),
        10,
        f"every process of {worker.name}'s group to be gone after SIGKILL",
        stack.logs,
    )


def test_worker_killed_mid_job_is_rerun_once(stack: h.Stack, big_clip: Path, cli_result) -> None:
    cli_dir = cli_result(big_clip)
    # progress written every 0.1 s, so the test sees the job early in its ~1–3 s of tracking (once a second,
    # the second write could already be at 98 %: the kill then came after the last frame)
    _, w1 = _start(stack, VBI_PROGRESS_EVERY_S=0.1)
    assert w1 is not None
    with stack.client() as c:
        video = h.upload_raw(c, big_clip / "clip.mp4")
        job = h.create_job(c, video["id"], _spec(big_clip))
        p = h.poll_job(c, job["id"], h.running_with_progress(attempts=1, min_progress=0.05), 60, stack.logs)
        _kill_worker(stack, w1)
        t_kill = time.monotonic()
        after = h.get_job(c, job["id"])
        assert after["status"] == "running" and after["attempts"] == 1, after  # nobody knows yet
        assert after["progress"] < 1.0, f"the job was not in the middle when killed: {p.job} → {after}"

        stack.start_worker(beat=True, **SWEEP)
        final = h.poll_job(c, job["id"], h.succeeded, 120, stack.logs).job
        h.record(
            f"[{stack.kind}] worker SIGKILLed mid-job → succeeded on the new worker",
            time.monotonic() - t_kill,
        )
        assert final["attempts"] == 2 and final["error"] is None, final
        h.check_results_match_cli(h.fetch_all_results(c, job["id"]), cli_dir)

    row = h.job_row(stack.database.url, job["id"])
    assert (row["status"], row["attempts"]) == ("succeeded", 2), row
    assert h.count_rows(stack.database.url, JobResult, job_id=job["id"]) == 1
    assert h.count_rows(stack.database.url, JobResult) == 1
    requeued = h.iter_lines(stack.procs, r"requeued 1 job\(s\) whose message or worker was lost")
    assert requeued, f"the sweep did not log the requeue\n{stack.logs()}"


def test_broker_restart_keeps_queued_jobs(embedded_stack: h.Stack, static_clip: Path, cli_result) -> None:
    stack = embedded_stack
    cli_dir = cli_result(static_clip)
    _start(stack, worker=False)
    with stack.client() as c:
        video = h.upload_raw(c, static_clip / "clip.mp4")
        jobs = [h.create_job(c, video["id"], _spec(static_clip)) for _ in range(3)]
        assert stack.broker.client().llen("vbi") == 3, "the 3 messages are not in the broker's queue"

        stack.broker.stop()
        h.wait_for(
            lambda: httpx.get(f"{stack.api_url}/readyz", timeout=10).status_code == 503,
            20,
            "/readyz to answer 503 while the broker is down",
            stack.logs,
        )
        stack.broker.start()  # same data dir, same port
        assert stack.broker.client().llen("vbi") == 3, f"queued messages lost in the restart\n{stack.logs()}"
        h.wait_for(
            lambda: httpx.get(f"{stack.api_url}/readyz", timeout=10).status_code == 200,
            20,
            "/readyz to answer 200 once the broker is back",
            stack.logs,
        )

        # no beat: only the restored messages can run the jobs (the sweep would take 15 minutes)
        t0 = time.monotonic()
        stack.start_worker()
        for j in jobs:
            done = h.poll_job(c, j["id"], h.succeeded, 90, stack.logs).job
            assert done["attempts"] == 1, done
            h.check_results_match_cli(h.fetch_all_results(c, j["id"]), cli_dir)
        h.record("[embedded] broker restarted with 3 jobs queued → all 3 succeeded", time.monotonic() - t0)


def test_lost_broker_message_is_requeued(embedded_stack: h.Stack, static_clip: Path) -> None:
    stack = embedded_stack
    _start(stack, worker=False)
    with stack.client() as c:
        video = h.upload_raw(c, static_clip / "clip.mp4")
        job = h.create_job(c, video["id"], _spec(static_clip))
        stack.broker.client().flushall()  # the broker lost the message (e.g. restarted without its data)
        t0 = time.monotonic()
        stack.start_worker(beat=True, VBI_JOB_REQUEUE_AFTER_S=2, **SWEEP)
        done = h.poll_job(c, job["id"], h.succeeded, 90, stack.logs).job
        h.record("[embedded] lost broker message → requeued by the sweep → succeeded", time.monotonic() - t0)
        assert done["attempts"] == 1, done


def test_cancel_running_job(embedded_stack: h.Stack, big_clip: Path, static_clip: Path) -> None:
    stack = embedded_stack
    _, worker = _start(stack)
    assert worker is not None
    with stack.client() as c:
        video = h.upload_raw(c, big_clip / "clip.mp4")
        job = h.create_job(c, video["id"], _spec(big_clip))
        # cancel as soon as it runs: the whole analysis takes only ~2 s on a quiet machine
        h.poll_job(c, job["id"], h.running_with_progress(), 60, stack.logs, 0.02)
        t0 = time.monotonic()
        r = c.post(f"/api/v1/jobs/{job['id']}/cancel")
        assert r.status_code == 202, r.text
        assert r.json()["status"] in ("running", "cancelled"), r.json()
        done = h.poll_job(c, job["id"], lambda j: j["status"] == "cancelled", 30, stack.logs, 0.02).job
        latency = time.monotonic() - t0
        h.record("[embedded] cancel of a running job → cancelled", latency)
        assert latency <= 5.0, f"cancelled only after {latency:.1f} s"
        assert done["progress"] < 1.0 and done["finished_at"] and done["error"] is None, done
        h.assert_problem(c.get(f"/api/v1/jobs/{job['id']}/result"), 409, "not-ready", "cancelled")
        assert h.count_rows(stack.database.url, JobResult) == 0

        # the worker is fine afterwards: the next job runs
        small = h.upload_raw(c, static_clip / "clip.mp4")
        nxt = h.create_job(c, small["id"], _spec(static_clip))
        h.poll_job(c, nxt["id"], h.succeeded, 60, stack.logs)
    assert worker.alive(), stack.logs()


def test_clip_that_kills_its_worker_every_time_fails(embedded_stack: h.Stack, big_clip: Path) -> None:
    stack = embedded_stack
    env = {"VBI_MAX_JOB_ATTEMPTS": 2, **SWEEP}
    _, w = _start(stack, beat=True, **env)
    assert w is not None
    t0 = time.monotonic()
    with stack.client() as c:
        video = h.upload_raw(c, big_clip / "clip.mp4")
        job = h.create_job(c, video["id"], _spec(big_clip))
        for attempt in (1, 2):  # each claim of the job: wait until it runs, then kill its worker
            h.poll_job(c, job["id"], h.running_with_progress(attempts=attempt), 60, stack.logs)
            _kill_worker(stack, w)
            w = stack.start_worker(beat=True, **env)
        failed = h.poll_job(c, job["id"], lambda j: j["status"] == "failed", 60, stack.logs).job
        h.record("[embedded] clip killing its worker twice (max 2 attempts) → failed", time.monotonic() - t0)
        err = failed["error"]
        assert failed["attempts"] == 2, failed
        assert err["type"].endswith("worker-lost") and err["attempts"] == 2, err
        assert "2 times" in err["detail"] and err["title"] and err["status"] == 500, err
        h.assert_problem(c.get(f"/api/v1/jobs/{job['id']}/result"), 409, "not-ready", "failed")
        # it stays failed: later sweeps neither requeue nor claim it
        time.sleep(2.5)
        assert h.get_job(c, job["id"])["status"] == "failed"
    assert h.count_rows(stack.database.url, JobResult) == 0
    assert w.alive(), stack.logs()
