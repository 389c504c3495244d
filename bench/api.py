"""The API on loopback (issue 3): latency of ``GET /api/v1/jobs/{id}`` under concurrent clients, and a
2 GiB streamed upload's throughput and the API process's memory.

The API runs as ``vbi api`` runs it (``app.serve.api_argv``: uvicorn, asyncio loop, httptools) in a
subprocess with 1 or more worker processes, SQLite in a temporary data dir, broker
``redis://127.0.0.1:6379/13`` (nothing is enqueued: the one job row is made directly in the database).
Clients are closed-loop keep-alive connections, each sending its next request when the previous one
answered: with ``--load wrk`` (default when ``wrk`` is installed: a C load generator, so that the load
costs little of the machine's CPU) one ``wrk -t1 -cN`` run per level after a warm-up run; with
``--load httpx``, ``httpx.AsyncClient`` clients in load processes. Rows: plain GETs (200) and
conditional ones (``If-None-Match`` of the current ETag, answered 304: what a polling client sends).
The upload (one API process) is a raw body (``Content-Type: video/mp4``) streamed from a generator:
not a video, so the API stores all of it, probes it, deletes it and answers 415 (the path of any large
upload except the final INSERT). Memory: the API's VmHWM (peak RSS) is reset through
``/proc/<pid>/clear_refs`` before the upload and read after; VmRSS is also sampled during it.

    python bench/api.py [--workers 1 2] [--clients 10 100 200] [--seconds 10] [--upload-mib 2048]

Targets (issue 3): p99 ≤ 25 ms at 100 concurrent clients; memory growth during the upload ≤ 50 MB.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import queue
import re
import secrets
import shutil
import signal
import socket
import statistics
import subprocess
import tempfile
import threading
import time
from pathlib import Path

import httpx

BROKER = "redis://127.0.0.1:6379/13"
MiB = 1 << 20
P99_TARGET_MS = 25.0
MEM_TARGET_MB = 50.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _proc_status(pid: int) -> dict[str, int]:
    """VmRSS and VmHWM of ``pid``, bytes."""
    out: dict[str, int] = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in ("VmRSS", "VmHWM"):
            out[key] = int(value.split()[0]) * 1024
    return out


def _reset_peak(pid: int) -> bool:
    """Reset the process's VmHWM to its current RSS (Linux ≥ 4.0); whether that worked."""
    try:
        Path(f"/proc/{pid}/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def _prepare(data_dir: Path, key: str) -> str:
    """Migrate the database, make the bootstrap key's organisation, a video row and a job row; the job id."""
    from app import db, keys
    from app import repositories as repo
    from app.models import new_id
    from app.settings import Settings
    from app.storage import video_key
    from pipeline.video import VideoInfo

    settings = Settings.isolated(data_dir=data_dir, broker_url=BROKER)
    db.upgrade(settings.database_url)
    engine = db.make_engine(settings.database_url)
    try:
        with db.session_scope(db.make_sessionmaker(engine)) as s:
            org = keys.ensure_bootstrap_key(s, key)
            vid = new_id()
            info = VideoInfo(
                width=1920, height=1080, fps=30.0, frames=300, duration_s=10.0, codec="h264", rotation=0
            )
            repo.create_video(
                s,
                org.id,
                video_id=vid,
                storage_key=video_key(org.id, vid),
                size_bytes=1,
                sha256="0" * 64,
                info=info,
            )
            spec = {"bridge_points": [{"id": "p1", "pixel": [960, 540]}], "reference_points": []}
            job, _ = repo.create_job(s, org.id, vid, spec)
            return job.id
    finally:
        engine.dispose()


def _start_api(data_dir: Path, key: str, port: int, max_upload: int, workers: int = 1) -> subprocess.Popen:
    from app.serve import api_argv

    env = {
        **os.environ,
        "VBI_DATA_DIR": str(data_dir),
        "VBI_BROKER_URL": BROKER,
        "VBI_BOOTSTRAP_API_KEY": key,
        "VBI_MAX_UPLOAD_BYTES": str(max_upload),
    }
    env.pop("VBI_DATABASE_URL", None)
    cmd = [*api_argv("127.0.0.1", port, workers=workers, log_level="warning"), "--no-access-log"]
    # idle keep-alive connections wait for the other load processes' warm-up (uvicorn's default: 5 s)
    cmd += ["--timeout-keep-alive", "120"]
    proc = subprocess.Popen(cmd, env=env, cwd=Path(__file__).resolve().parent.parent)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"the API exited with {proc.returncode}")
        try:
            if httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=1).status_code == 200:
                if workers == 1 or len(_tree(proc.pid)) > workers:
                    return proc
        except httpx.HTTPError:
            pass
        time.sleep(0.1)
    proc.kill()
    raise RuntimeError("the API did not start within 60 s")


def _tree(pid: int) -> list[int]:
    """``pid`` and its descendants (uvicorn's supervisor and its worker processes)."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        for task in Path(f"/proc/{p}/task").glob("*"):
            try:
                todo += [int(c) for c in (task / "children").read_text().split()]
            except OSError:
                pass
    return out


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of ``pid`` and its descendants so far."""
    total = 0.0
    for p in _tree(pid):
        try:
            fields = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        total += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return total


_UNIT_MS = {"us": 1e-3, "ms": 1.0, "s": 1e3, "m": 6e4}


def _wrk_ms(text: str) -> float:
    """A wrk duration such as ``812.40us``, ``3.21ms`` or ``1.02s``, in ms."""
    m = re.fullmatch(r"([0-9.]+)(us|ms|s|m)", text.strip())
    if m is None:
        raise ValueError(f"not a wrk duration: {text!r}")
    return float(m.group(1)) * _UNIT_MS[m.group(2)]


def _wrk(url: str, key: str, clients: int, seconds: float, server_pid: int, etag: str | None) -> dict:
    """One warm-up and one measured ``wrk`` run of ``clients`` connections; its latency numbers."""
    cmd = ["wrk", "-t1", f"-c{clients}", "--latency", "-H", f"Authorization: Bearer {key}"]
    if etag is not None:
        cmd += ["-H", f"If-None-Match: {etag}"]
    subprocess.run([*cmd, "-d2s", url], check=True, capture_output=True)
    t0, s0 = time.perf_counter(), _cpu_s(server_pid)
    out = subprocess.run([*cmd, f"-d{seconds:g}s", url], check=True, capture_output=True, text=True).stdout
    wall, server_cpu = time.perf_counter() - t0, _cpu_s(server_pid) - s0
    pct = dict(re.findall(r"^\s+(50|99)%\s+(\S+)$", out, re.M))
    stats = re.search(r"^\s+Latency\s+(\S+)\s+(\S+)\s+(\S+)", out, re.M)
    n = int(re.search(r"^\s+(\d+) requests in", out, re.M).group(1))
    bad = re.search(r"Non-2xx or 3xx responses: (\d+)", out)
    errors = re.search(r"Socket errors: (.*)$", out, re.M)
    if bad or pct.keys() != {"50", "99"}:
        raise RuntimeError(f"wrk: unexpected answers\n{out}")
    return {
        "n": n,
        "p50": _wrk_ms(pct["50"]),
        "p99": _wrk_ms(pct["99"]),
        "max": _wrk_ms(stats.group(3)),
        "mean": _wrk_ms(stats.group(1)),
        "rps": float(re.search(r"Requests/sec:\s+([0-9.]+)", out).group(1)),
        "server_cores": server_cpu / wall,
        "client_cores": float("nan"),
        "procs": "wrk",
        "errors": errors.group(1) if errors else "",
    }


async def _clients(
    base: str, key: str, url: str, clients: int, requests: int, warmup: int, barrier
) -> list[float]:
    """``clients`` closed-loop clients on one keep-alive ``httpx.AsyncClient``: ``warmup`` requests, then
    (once every load process is warm) ``requests`` measured ones; their latencies, s."""
    limits = httpx.Limits(max_connections=clients, max_keepalive_connections=clients)
    headers = {"Authorization": f"Bearer {key}"}
    async with httpx.AsyncClient(base_url=base, limits=limits, headers=headers, timeout=120) as c:

        async def run(n: int, out: list[float] | None) -> None:
            left = n

            async def one_client() -> None:
                nonlocal left
                while left > 0:
                    left -= 1
                    t0 = time.perf_counter()
                    r = await c.get(url)
                    dt = time.perf_counter() - t0
                    if r.status_code != 200:
                        raise RuntimeError(f"GET {url}: {r.status_code} {r.text[:200]}")
                    if out is not None:
                        out.append(dt)

            await asyncio.gather(*(one_client() for _ in range(clients)))

        await run(warmup, None)
        await asyncio.to_thread(barrier.wait)
        lat: list[float] = []
        await run(requests, lat)
    return lat


def _load_process(args: tuple, barrier, results) -> None:
    base, key, url, clients, requests, warmup = args
    c0 = time.process_time()
    lat = asyncio.run(_clients(base, key, url, clients, requests, warmup, barrier))
    results.put((lat, time.process_time() - c0))


def _latency(
    base: str, key: str, job_id: str, clients: int, requests: int, procs: int, server_pid: int
) -> dict[str, float]:
    """``clients`` closed-loop clients, spread over ``procs`` load processes (one httpx client each: its
    cost per request grows with its number of connections), ``requests`` measured GETs in all."""
    import multiprocessing as mp

    ctx = mp.get_context("fork")
    procs = max(1, min(procs, clients))
    barrier, results = ctx.Barrier(procs + 1), ctx.Queue()
    url = f"/api/v1/jobs/{job_id}"
    warmup = max(2 * clients, requests // 5)
    workers = []
    for i in range(procs):
        share = (clients // procs + (i < clients % procs), requests // procs + (i < requests % procs))
        w = (base, key, url, share[0], share[1], max(2 * share[0], warmup // procs))
        workers.append(ctx.Process(target=_load_process, args=(w, barrier, results), daemon=True))
    for w in workers:
        w.start()
    barrier.wait(timeout=300)  # every load process is warm: measure from here
    t0, s0 = time.perf_counter(), _cpu_s(server_pid)
    got = []
    while len(got) < len(workers):
        try:
            got.append(results.get(timeout=1))
        except queue.Empty:
            dead = [w for w in workers if w.exitcode not in (None, 0)]
            if dead:
                raise RuntimeError(f"a load process failed (exit code {dead[0].exitcode})") from None
    wall, server_cpu = time.perf_counter() - t0, _cpu_s(server_pid) - s0
    for w in workers:
        w.join(timeout=30)
    ms = sorted(x * 1000 for lat, _ in got for x in lat)
    return {
        "n": len(ms),
        "p50": statistics.median(ms),
        "p99": ms[min(len(ms) - 1, round(0.99 * (len(ms) - 1)))],
        "max": ms[-1],
        "mean": statistics.fmean(ms),
        "rps": len(ms) / wall,
        "server_cores": server_cpu / wall,
        "client_cores": sum(cpu for _, cpu in got) / wall,
        "procs": procs,
    }


async def _upload(base: str, key: str, size: int, chunk: int = MiB) -> tuple[httpx.Response, float]:
    block = secrets.token_bytes(chunk)  # not zeros: nothing on the way may compress it

    async def body():
        left = size
        while left > 0:
            n = min(chunk, left)
            yield block if n == chunk else block[:n]
            left -= n

    headers = {"Authorization": f"Bearer {key}", "Content-Type": "video/mp4", "X-Filename": "big.mp4"}
    async with httpx.AsyncClient(base_url=base, timeout=httpx.Timeout(600, connect=10)) as c:
        t0 = time.perf_counter()
        r = await c.post("/api/v1/videos", content=body(), headers=headers)
        return r, time.perf_counter() - t0


class _RssSampler(threading.Thread):
    def __init__(self, pid: int, every_s: float = 0.02):
        super().__init__(daemon=True)
        self.pid, self.every_s, self.max_rss, self._done = pid, every_s, 0, threading.Event()

    def run(self) -> None:
        while not self._done.is_set():
            self.max_rss = max(self.max_rss, _proc_status(self.pid)["VmRSS"])
            self._done.wait(self.every_s)

    def stop(self) -> int:
        self._done.set()
        self.join()
        return self.max_rss


async def _pollers(
    base: str, key: str, url: str, clients: int, interval_s: float, seconds: float
) -> list[float]:
    """``clients`` keep-alive clients each sending one GET every ``interval_s`` (an open loop: what REST
    clients polling a job do), random phases, for ``seconds`` after one round of warm-up; latencies, s."""
    import random

    limits = httpx.Limits(max_connections=clients, max_keepalive_connections=clients)
    headers = {"Authorization": f"Bearer {key}"}
    out: list[float] = []
    async with httpx.AsyncClient(base_url=base, limits=limits, headers=headers, timeout=60) as c:
        start = time.perf_counter() + interval_s  # the first round warms up (connections, the key cache)

        async def one(phase: float) -> None:
            await asyncio.sleep(phase)
            while True:
                t0 = time.perf_counter()
                if t0 > start + seconds:
                    return
                r = await c.get(url)
                dt = time.perf_counter() - t0
                if r.status_code != 200:
                    raise RuntimeError(f"GET {url}: {r.status_code}")
                if t0 >= start:
                    out.append(dt)
                await asyncio.sleep(max(0.0, interval_s - dt))

        await asyncio.gather(*(one(random.uniform(0, interval_s)) for _ in range(clients)))
    return out


def _start_floor(port: int) -> subprocess.Popen:
    """uvicorn with ``vbi api``'s options on the bare app of ``bench/asgi_floor.py``."""
    from app.serve import api_argv

    cmd = api_argv("127.0.0.1", port, log_level="warning")
    cmd[cmd.index("app.main:create_app")] = "asgi_floor:app"
    cmd.remove("--factory")
    cmd += ["--no-access-log", "--timeout-keep-alive", "120"]
    proc = subprocess.Popen(cmd, cwd=Path(__file__).resolve().parent)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        try:
            httpx.get(f"http://127.0.0.1:{port}/", timeout=1)
            return proc
        except httpx.HTTPError:
            time.sleep(0.1)
    proc.kill()
    raise RuntimeError("the floor app did not start within 30 s")


def _stop(proc: subprocess.Popen) -> None:
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()


def _etag(base: str, key: str, job_id: str) -> str:
    r = httpx.get(f"{base}/api/v1/jobs/{job_id}", headers={"Authorization": f"Bearer {key}"})
    r.raise_for_status()
    return r.headers["etag"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--load", choices=["wrk", "httpx"], default="wrk" if shutil.which("wrk") else "httpx")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="API processes per run")
    ap.add_argument("--clients", type=int, nargs="+", default=[10, 100, 200])
    ap.add_argument("--seconds", type=float, default=10.0, help="wrk: measured seconds per level")
    ap.add_argument("--requests", type=int, default=3000, help="httpx: measured requests per level")
    ap.add_argument("--load-procs", type=int, default=4, help="httpx: load-generating processes")
    ap.add_argument("--upload-mib", type=int, default=2048, help="size of the streamed upload, MiB (0: none)")
    ap.add_argument("--poll-interval", type=float, default=0.5, help="open loop: s between a client's GETs")
    args = ap.parse_args(argv)

    cpus = os.cpu_count()
    key = "bench_" + secrets.token_urlsafe(24)
    size = args.upload_mib * MiB
    rows = []
    polls: list[tuple[int, int, int, float, float, float]] = []
    upload = None
    floor = []
    if args.load == "wrk":
        port = _free_port()
        proc = _start_floor(port)
        try:
            for n in args.clients:
                floor.append((n, _wrk(f"http://127.0.0.1:{port}/", key, n, args.seconds, proc.pid, None)))
        finally:
            _stop(proc)
    with tempfile.TemporaryDirectory(prefix="vbi-bench-api-") as tmp:
        data_dir = Path(tmp)
        job_id = _prepare(data_dir, key)
        for workers in args.workers:
            port = _free_port()
            base = f"http://127.0.0.1:{port}"
            proc = _start_api(data_dir, key, port, max_upload=MiB, workers=workers)
            try:
                tag = _etag(base, key, job_id)
                for n in args.clients:
                    for cond in (None, tag):
                        if args.load == "wrk":
                            url = f"{base}/api/v1/jobs/{job_id}"
                            r = _wrk(url, key, n, args.seconds, proc.pid, cond)
                        elif cond is None:
                            r = _latency(base, key, job_id, n, args.requests, args.load_procs, proc.pid)
                        else:
                            continue
                        rows.append((workers, n, 304 if cond else 200, r))
                for n in args.clients:
                    lat = asyncio.run(
                        _pollers(base, key, f"/api/v1/jobs/{job_id}", n, args.poll_interval, args.seconds)
                    )
                    ms = sorted(x * 1000 for x in lat)
                    p99 = ms[round(0.99 * (len(ms) - 1))]
                    polls.append((workers, n, len(ms), ms[len(ms) // 2], p99, ms[-1]))
            finally:
                _stop(proc)
        if size:
            port = _free_port()
            base = f"http://127.0.0.1:{port}"
            proc = _start_api(data_dir, key, port, max_upload=size + MiB)
            try:
                before = _proc_status(proc.pid)
                reset = _reset_peak(proc.pid)
                start = _proc_status(proc.pid)
                sampler = _RssSampler(proc.pid)
                sampler.start()
                resp, secs = asyncio.run(_upload(base, key, size))
                sampled = sampler.stop()
                after = _proc_status(proc.pid)
                leftovers = [p for p in (data_dir / "files").rglob("*") if p.is_file()]
                upload = (before, reset, start, resp, secs, sampled, after, leftovers)
            finally:
                _stop(proc)

    print(f"## API on loopback — `python bench/api.py` ({time.strftime('%Y-%m-%d')}, {cpus} CPUs)\n")
    how = (
        "one `wrk -t1 -cN` run per row (closed loop: each connection sends its next request when the last "
        f"one answered), {args.seconds:g} s after a 2 s warm-up"
        if args.load == "wrk"
        else "closed-loop keep-alive httpx clients in load processes"
    )
    print(
        f"`GET /api/v1/jobs/{{id}}` as `vbi api` serves it, SQLite; {how}. Answer 304: with the current "
        f"ETag in `If-None-Match`. API CPU in cores (of {cpus}) during the measurement:\n"
    )
    print("| API procs | clients | answer | requests | p50 ms | p99 ms | max ms | req/s | API CPU "
          "| p99 target |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|")
    for workers, n, code, r in rows:
        target = ("met" if r["p99"] <= P99_TARGET_MS else "**missed**") if n == 100 else ""
        print(
            f"| {workers} | {n} | {code} | {r['n']} | {r['p50']:.1f} | {r['p99']:.1f} | {r['max']:.1f} "
            f"| {r['rps']:.0f} | {r['server_cores']:.2f} | {target} |"
        )
    if floor:
        print("\nThe floor, run in the same command: a bare ASGI app (`bench/asgi_floor.py`, a fixed "
              "job-sized body) under the same uvicorn, one process:\n")
        print("| clients | p50 ms | p99 ms | max ms | req/s | API CPU | API / floor req/s |")
        print("|---:|---:|---:|---:|---:|---:|---:|")
        one = {n: r for w, n, code, r in rows if w == 1 and code == 200}
        for n, r in floor:
            ratio = f"{one[n]['rps'] / r['rps']:.2f}" if n in one else ""
            print(f"| {n} | {r['p50']:.1f} | {r['p99']:.1f} | {r['max']:.1f} | {r['rps']:.0f} "
                  f"| {r['server_cores']:.2f} | {ratio} |")
    print(
        f"\nPolling clients (open loop): each client sends one GET every {args.poll_interval:g} s (random "
        "phases; httpx keep-alive clients in this process, so the latency includes the client's own cost):\n"
    )
    print("| API procs | clients | req/s offered | requests | p50 ms | p99 ms | max ms | p99 target |")
    print("|---:|---:|---:|---:|---:|---:|---:|---|")
    for workers, n, count, p50, p99, mx in polls:
        target = ("met" if p99 <= P99_TARGET_MS else "**missed**") if n == 100 else ""
        print(
            f"| {workers} | {n} | {n / args.poll_interval:.0f} | {count} | {p50:.1f} | {p99:.1f} | {mx:.1f} "
            f"| {target} |"
        )
    if upload is None:
        return 0
    before, reset, start, resp, secs, sampled, after, leftovers = upload
    base_rss = start["VmRSS"] if reset else before["VmHWM"]
    growth_hwm = (after["VmHWM"] - base_rss) / 1e6
    growth_sampled = (sampled - start["VmRSS"]) / 1e6
    mem_ok = "met" if max(growth_hwm, growth_sampled) <= MEM_TARGET_MB else "**missed**"
    print(f"\nUpload of {size / 2**30:.2f} GiB (one API process; raw body from a generator, 1 MiB chunks):\n")
    print("| answer | s | MB/s | RSS before MB | peak RSS MB | growth MB (VmHWM) | growth MB (sampled) |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    print(
        f"| {resp.status_code} {resp.json().get('type', '').rsplit('/', 1)[-1]} | {secs:.1f} "
        f"| {size / 1e6 / secs:.0f} | {start['VmRSS'] / 1e6:.1f} | {after['VmHWM'] / 1e6:.1f} "
        f"| {growth_hwm:.1f} | {growth_sampled:.1f} |"
    )
    print(
        f"\nMemory target (≤ {MEM_TARGET_MB:.0f} MB growth): {mem_ok}. "
        f"VmHWM reset before the upload: {'yes' if reset else 'no (growth from the earlier peak)'}. "
        f"Files left in storage after the 415: {len(leftovers)}."
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
