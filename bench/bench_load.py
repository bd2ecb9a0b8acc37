"""Load: 200 short analyses submitted by 20 concurrent clients while readers fetch results and figures.

    python bench/bench_load.py                         # PostgreSQL + Redis + 2 Celery workers, loopback
    python bench/bench_load.py --workers 1 --analyses 60 --clients 10

Starts the production topology on this machine (a fresh database on --pg-admin's server, migrated with
Alembic; a Redis queue of its own; `ccong serve --require-keys`; N `celery worker` processes), creates an
agency and its key, then:

- 20 client threads submit the analyses (built-in case, 20-40 steps, np 10, nc 5; a 429 is waited out
  with its Retry-After and counted apart: it is the per-agency cap working, not an error) and poll them;
- reader threads fetch analyses, their time-space and speed-limit figures and the decision chart
  until every analysis ended, as a client that caches would: an ended analysis, a figure or the decision
  chart is asked again with If-None-Match and answers 304 while unchanged;
- 2 upload processes (--uploads) keep sending large uploads meanwhile: a 15 MB segment table of 500,000 rows
  (refused: 422 before it is parsed), an 8,640-step series with its segment table (a corridor, 201), and
  two that pass every check and take seconds to parse (--parsed-ramps on-ramp columns on a 200-segment
  corridor, 8,640 steps): the series CSV with its segment table, and the same scenario as one JSON body
  (each 201). The JSON body is parsed strictly by the API process itself (the route guard) before the
  parsing process reads it, so it is the upload that competes with the reads for the API's interpreter;
- the readers also time GET /healthz.

Prints p50/p99 latency of reads (and of those that started while a parsed upload was being answered), the
parsed uploads' answer times, the error count (any answer other than 2xx/304 and the cap's 429, an upload
answer other than the expected one, or a failed request; must be 0), analyses completed and the wall time.
The solver workers run at nice +10 and their sessions' autogroup at +10 too (worker/celery_app.py,
ccong.jobs.priority), below the API; the API runs 2 processes (--api-workers), as docker-compose.yml does.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import random
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import psycopg

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_service_sweep import (  # noqa: E402
    _libpq,
    drop_database,
    free_port,
    fresh_database,
    spawn,
    spawn_worker,
    stop,
    wait_healthy,
)


def read_kind(path: str) -> str:
    """What a read asks for, to split latencies: analysis, figure, list, decision chart or healthz."""
    if path.startswith("/healthz"):
        return "healthz"
    if "/figures/" in path:
        return "figure"
    if path.startswith("/api/v1/decision-chart"):
        return "decision chart"
    if "?" in path:
        return "list"
    return "analysis"


class Stats:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.read_ms: list[float] = []
        self.read_kind: list[str] = []
        self.read_at: list[float] = []  # time.time() at each read's start, to match the uploads' intervals
        self.server_ms: list[float] = []
        self.errors: list[str] = []
        self.throttled = 0
        self.revalidated = 0
        self.uploads: dict[int, int] = {}
        self.parsed: list[tuple[str, float, float]] = []  # (what, start, end) of each parsed upload, time.time()

    def read(self, http: httpx.Client, path: str, tags: dict[str, tuple[str, httpx.Response]] | None = None
             ) -> httpx.Response | None:
        """GET; with ``tags`` (this client's cache) what carries an ETag (an ended analysis, a figure, the decision
        chart) is revalidated (304 while unchanged)."""
        cached = tags.get(path) if tags is not None else None
        headers = {"If-None-Match": cached[0]} if cached else {}
        started = time.time()
        t0 = time.perf_counter()
        try:
            r = http.get(path, headers=headers)
        except httpx.HTTPError as e:
            self.error(f"GET {path}: {type(e).__name__}: {e}")
            return None
        ms = (time.perf_counter() - t0) * 1000
        with self.lock:
            self.read_ms.append(ms)
            self.read_kind.append(read_kind(path))
            self.read_at.append(started)
            timing = r.headers.get("server-timing", "")
            if timing.startswith("app;dur="):
                self.server_ms.append(float(timing.split("=", 1)[1]))
            if r.status_code == 304:
                self.revalidated += 1
        if path.startswith("/healthz"):
            if r.status_code != 200:
                self.error(f"GET {path}: {r.status_code} {r.text[:200]}")
            return r
        if r.status_code == 304 and cached:
            return cached[1]
        if r.status_code != 200:
            self.error(f"GET {path}: {r.status_code} {r.text[:200]}")
            return None
        if tags is not None and "etag" in r.headers:
            tags[path] = (r.headers["etag"], r)
        return r

    def error(self, what: str) -> None:
        with self.lock:
            self.errors.append(what)


def client_thread(base: str, key: str, n: int, seed: int, stats: Stats, ids: list[str], lock: threading.Lock) -> None:
    rng = random.Random(seed)
    with httpx.Client(base_url=base, timeout=60, headers={"Authorization": f"Bearer {key}"}) as http:
        mine: list[str] = []
        for _ in range(n):
            body = {"builtin": "synthetic-bottleneck", "steps": rng.randint(20, 40),
                    "peak_demand_veh_h": rng.choice(range(4800, 6600, 100)), "options": {"np": 10, "nc": 5}}
            while True:
                try:
                    r = http.post("/api/v1/analyses", json=body)
                except httpx.HTTPError as e:
                    stats.error(f"POST: {type(e).__name__}: {e}")
                    break
                if r.status_code == 429:
                    with stats.lock:
                        stats.throttled += 1
                    time.sleep(float(r.headers.get("retry-after", "5")))
                    continue
                if r.status_code != 202:
                    stats.error(f"POST: {r.status_code} {r.text[:200]}")
                else:
                    mine.append(r.json()["id"])
                    with lock:
                        ids.append(r.json()["id"])
                break
        # read my own analyses until they end, with their figures
        pending = list(mine)
        while pending:
            aid = pending.pop(0)
            got = stats.read(http, f"/api/v1/analyses/{aid}")
            if got is None:
                continue
            a = got.json()
            if a["status"] in ("queued", "running"):
                pending.append(aid)
                time.sleep(0.2)
            elif a["status"] == "succeeded":
                stats.read(http, f"/api/v1/analyses/{aid}/figures/time-space")
            else:
                stats.error(f"analysis {aid} ended {a['status']}: {a['error']}")


def reader_thread(base: str, key: str, stats: Stats, ids: list[str], lock: threading.Lock,
                  done: threading.Event, seed: int) -> None:
    rng = random.Random(seed)
    tags: dict[str, tuple[str, httpx.Response]] = {}
    with httpx.Client(base_url=base, timeout=60, headers={"Authorization": f"Bearer {key}"}) as http:
        while not done.is_set():
            with lock:
                aid = rng.choice(ids) if ids else None
            choice = rng.random()
            if choice < 0.1:
                stats.read(http, "/healthz")
            elif aid is None or choice < 0.2:
                stats.read(http, "/api/v1/decision-chart", tags)  # as the dashboard's browser does: ETag
            elif choice < 0.3:
                stats.read(http, "/api/v1/analyses?status=succeeded&limit=50")
            else:
                r = stats.read(http, f"/api/v1/analyses/{aid}", tags)
                if r is not None and r.json()["status"] == "succeeded":
                    stats.read(http, f"/api/v1/analyses/{aid}/figures/{rng.choice(['time-space', 'speed-limits'])}",
                               tags)
            time.sleep(0.02)


def parsed_upload_bodies(ramps: int, segments: int = 200, steps: int = 8640) -> tuple[bytes, bytes, bytes]:
    """(segment table CSV, series CSV, the same scenario as a JSON body) of an upload that passes every check
    and takes seconds to parse: ``segments`` segments (the default CCONG_MAX_SEGMENTS), ``steps`` steps (the
    default CCONG_MAX_STEPS) and ``ramps`` on-ramp columns (8640 x 50: 1.8 MB of CSV, 3.2 MB of JSON)."""
    import json

    head = "segment,length_m,lanes,v_free_mph,rho_cr_veh_km_lane,alpha,tau_s,nu_km2_h,kappa_veh_km_lane,controlled"
    zone = range(segments // 2, segments // 2 + 20)
    table = "\n".join([head] + [f"{i},400,3,68.35,33.5,1.8,18,30,40,{int(i in zone)}" for i in range(segments)])
    on = list(range(0, 2 * ramps, 2))
    cols = ["time_s", "demand_veh_h", "downstream_veh_km_lane"] + [f"on_ramp_{j}_veh_h" for j in on]
    rows = [",".join([str(10 * t), str(3000 + t % 50), "20"] + [str(100 + (t + j) % 7) for j in on])
            for t in range(steps)]
    series = "\n".join([",".join(cols)] + rows)
    from ccong.io.formats import scenario_from_bytes

    scenario = scenario_from_bytes("segs.csv", table.encode(), ("day.csv", series.encode()))
    return table.encode(), series.encode(), json.dumps(scenario.model_dump(mode="json")).encode()


def upload_process(base: str, key: str, done: Any, out: Any, ramps: int) -> None:
    """Large uploads while the load runs, from a process of their own (another agency's machine: their
    encoding and sending must not hold the readers' interpreter): a 500,000-row segment table (refused
    before it is parsed: 422), an 8,640-step series with its segments (the largest scenario the default
    limits take: 201), and the two parsed ones of :func:`parsed_upload_bodies` (CSV and JSON: 201). Puts
    ({status: count}, [errors], [(what, start, end) of each parsed upload]) on ``out`` when ``done`` is set."""
    examples = Path(__file__).resolve().parents[1] / "examples"
    seg_lines = (examples / "corridor-segments.csv").read_text().splitlines()
    huge = ("\n".join(seg_lines[:2] + [seg_lines[-1]] * 500_000)).encode()
    segs = (examples / "corridor-segments.csv").read_bytes()
    head = (examples / "corridor-series.csv").read_text().splitlines()[:2]
    series = "\n".join(head + [f"{10 * i},{3000 + i % 50},20,300,0.05" for i in range(8640)]).encode()
    wide_table, wide_series, wide_json = parsed_upload_bodies(ramps)
    counts: dict[int, int] = {}
    errors: list[str] = []
    parsed: list[tuple[str, float, float]] = []
    uploads: list[tuple[str, dict[str, Any], int]] = [
        ("refused", {"files": {"file": ("big.csv", huge, "text/csv")}}, 422),
        ("8640 steps", {"files": {"file": ("segs.csv", segs, "text/csv"),
                                  "series": ("day.csv", series, "text/csv")}}, 201),
        ("parsed csv", {"files": {"file": ("wide.csv", wide_table, "text/csv"),
                                  "series": ("wide-day.csv", wide_series, "text/csv")}}, 201),
        ("parsed json", {"content": wide_json, "headers": {"Content-Type": "application/json"}}, 201),
    ]
    with httpx.Client(base_url=base, timeout=300, headers={"Authorization": f"Bearer {key}"}) as http:
        while not done.is_set():
            for what, kwargs, want in uploads:
                started = time.time()
                try:
                    r = http.post("/api/v1/corridors", **kwargs)
                except httpx.HTTPError as e:
                    errors.append(f"upload {what}: {type(e).__name__}: {e}")
                    continue
                if what.startswith("parsed"):
                    parsed.append((what, started, time.time()))
                counts[r.status_code] = counts.get(r.status_code, 0) + 1
                if r.status_code != want:
                    errors.append(f"upload {what}: {r.status_code} (expected {want}) {r.text[:200]}")
    out.put((counts, errors, parsed))


def during(at: np.ndarray, intervals: list[tuple[str, float, float]]) -> np.ndarray:
    """Which reads (their start times ``at``) started while one of ``intervals`` was under way."""
    inside = np.zeros(at.size, dtype=bool)
    for _, start, end in intervals:
        inside |= (at >= start) & (at <= end)
    return inside


def percentiles(ms: np.ndarray) -> str:
    if ms.size == 0:
        return "none"
    return (f"{ms.size} reads, p50 {np.percentile(ms, 50):.1f} ms, p99 {np.percentile(ms, 99):.1f} ms, "
            f"max {ms.max():.1f} ms")


def database_sessions(admin: str, url: str) -> int:
    """Connections ever opened to the bench's database (pg_stat_database.sessions, PostgreSQL 14+)."""
    from sqlalchemy.engine import make_url

    with psycopg.connect(_libpq(admin), autocommit=True) as conn:
        row = conn.execute("SELECT sessions FROM pg_stat_database WHERE datname = %s",
                           (make_url(url).database,)).fetchone()
    return int(row[0]) if row and row[0] is not None else 0


def count_status(base: str, key: str) -> dict[str, int]:
    counts: dict[str, int] = {}
    with httpx.Client(base_url=base, timeout=60, headers={"Authorization": f"Bearer {key}"}) as http:
        for status in ("queued", "running", "succeeded", "failed", "cancelled"):
            counts[status] = http.get(f"/api/v1/analyses?status={status}&limit=1").json()["total"]
    return counts


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--analyses", type=int, default=200)
    ap.add_argument("--clients", type=int, default=20)
    ap.add_argument("--readers", type=int, default=4)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--api-workers", type=int, default=2,
                    help="API processes (ccong serve --workers); 2 as docker-compose.yml runs the API")
    ap.add_argument("--uploads", type=int, default=2, help="processes sending large uploads meanwhile")
    ap.add_argument("--parsed-ramps", type=int, default=50,
                    help="on-ramp columns of the parsed uploads (8,640 steps x 200 segments; 50: 1.8 MB CSV)")
    ap.add_argument("--pg-admin", default=os.environ.get("CCONG_TEST_PG_ADMIN",
                                                          "postgresql+psycopg://postgres@127.0.0.1:5432/postgres"))
    ap.add_argument("--redis", default=os.environ.get("CCONG_BENCH_REDIS", "redis://127.0.0.1:6379/12"))
    ap.add_argument("--db-pool-size", type=int, default=None,
                    help="CCONG_DB_POOL_SIZE of the API processes (default: the service's, 40; 10 was it before)")
    ap.add_argument("--timeout", type=float, default=1800)
    args = ap.parse_args()

    url = fresh_database(args.pg_admin)
    logs = Path(tempfile.mkdtemp(prefix="ccong-load-"))
    queue = f"ccong-load-{uuid.uuid4().hex[:8]}"
    env = {k: v for k, v in os.environ.items() if not k.startswith("CCONG_")}
    env.update(CCONG_DATABASE_URL=url, CCONG_BROKER_URL=args.redis, CCONG_QUEUE_NAME=queue, PYTHONUNBUFFERED="1",
               CCONG_RETRY_AFTER_S="3")
    if args.db_pool_size is not None:
        env["CCONG_DB_POOL_SIZE"] = str(args.db_pool_size)
    procs = []
    try:
        from ccong.db.repo import Agencies
        from ccong.db.session import session_scope

        with session_scope(url) as s:
            _, key = Agencies(s).create("load-bench")
        port = free_port()
        base = f"http://127.0.0.1:{port}"
        procs.append(spawn([sys.executable, "-m", "ccong.cli.service", "serve", "--port", str(port),
                            "--require-keys", "--log-level", "warning", "--workers", str(args.api_workers)], env,
                           logs / "serve.log"))
        for i in range(args.workers):
            procs.append(spawn_worker(queue, f"load{i}", env, logs / f"worker{i}.log"))
        wait_healthy(base, procs[0], str(logs))

        stats = Stats()
        ids: list[str] = []
        lock = threading.Lock()
        done = threading.Event()
        per = [args.analyses // args.clients + (1 if i < args.analyses % args.clients else 0)
               for i in range(args.clients)]
        sessions_before = database_sessions(args.pg_admin, url)
        t0 = time.perf_counter()
        clients = [threading.Thread(target=client_thread, args=(base, key, n, i, stats, ids, lock))
                   for i, n in enumerate(per)]
        readers = [threading.Thread(target=reader_thread, args=(base, key, stats, ids, lock, done, 1000 + i))
                   for i in range(args.readers)]
        spawn_ctx = multiprocessing.get_context("spawn")
        uploads_done, upload_out = spawn_ctx.Event(), spawn_ctx.Queue()
        uploaders = [spawn_ctx.Process(target=upload_process,
                                       args=(base, key, uploads_done, upload_out, args.parsed_ramps))
                     for _ in range(args.uploads)]
        for p in uploaders:
            p.start()
        for t in clients + readers:
            t.start()
        for t in clients:
            t.join(timeout=max(1.0, args.timeout - (time.perf_counter() - t0)))
        done.set()
        uploads_done.set()
        for t in readers:
            t.join(timeout=300)
        for _ in uploaders:
            counts_of, errors_of, parsed_of = upload_out.get(timeout=300)
            for code, count in counts_of.items():
                stats.uploads[code] = stats.uploads.get(code, 0) + count
            stats.errors.extend(errors_of)
            stats.parsed.extend(parsed_of)
        for p in uploaders:
            p.join(timeout=30)
        wall = time.perf_counter() - t0
        sessions_opened = database_sessions(args.pg_admin, url) - sessions_before
        counts = count_status(base, key)
        lat = np.asarray(stats.read_ms)
        print(f"topology: ccong serve --workers {args.api_workers} (PostgreSQL + Redis) with {args.workers} celery "
              f"worker(s), {args.clients} clients + {args.readers} readers, loopback; logs in {logs}")
        print(f"analyses submitted {len(ids)}, completed (succeeded) {counts['succeeded']}, failed {counts['failed']}, "
              f"left queued/running {counts['queued'] + counts['running']}")
        print(f"reads {lat.size}: p50 {np.percentile(lat, 50):.1f} ms, p99 {np.percentile(lat, 99):.1f} ms, "
              f"max {lat.max():.1f} ms")
        inside = during(np.asarray(stats.read_at), stats.parsed)
        print(f"  while a parsed upload was answered: {percentiles(lat[inside])}")
        print(f"  while none was: {percentiles(lat[~inside])}")
        health = np.asarray(stats.read_kind) == "healthz"
        print(f"  /healthz while a parsed upload was answered: {percentiles(lat[inside & health])}")
        if stats.server_ms:  # the service's own time to the response (Server-Timing), without the client's
            srv = np.asarray(stats.server_ms)
            print(f"  in the service (Server-Timing): p50 {np.percentile(srv, 50):.1f} ms, "
                  f"p99 {np.percentile(srv, 99):.1f} ms, max {srv.max():.1f} ms")
        kinds = np.asarray(stats.read_kind)
        for kind in sorted(set(stats.read_kind)):
            part = lat[kinds == kind]
            print(f"  {kind}: {part.size} reads, p50 {np.percentile(part, 50):.1f} ms, "
                  f"p99 {np.percentile(part, 99):.1f} ms, max {part.max():.1f} ms")
        print(f"of them 304 (If-None-Match on an ended analysis or figure) {stats.revalidated}")
        print(f"large uploads meanwhile ({args.uploads} processes): {dict(sorted(stats.uploads.items()))} by status")
        for what in ("parsed csv", "parsed json"):
            took = np.asarray([end - start for w, start, end in stats.parsed if w == what])
            if took.size:
                print(f"  {what} ({args.parsed_ramps} on-ramp columns, 8640 steps, 200 segments): {took.size} "
                      f"answered 201 in p50 {np.percentile(took, 50):.1f} s, max {took.max():.1f} s")
        busy = sum(end - start for _, start, end in stats.parsed)
        print(f"  a parsed upload was under way {busy:.0f} s of the {wall:.0f} s (summed over the processes)")
        print(f"PostgreSQL connections opened during the run {sessions_opened} ({sessions_opened / wall:.2f} per s; "
              f"pool size {args.db_pool_size or 'default'})")
        print(f"errors {len(stats.errors)}; 429 (per-agency cap, retried after Retry-After) {stats.throttled}")
        print(f"wall {wall:.1f} s; {counts['succeeded'] / wall * 3600:.0f} analyses per hour")
        for e in stats.errors[:10]:
            print("  error:", e)
        p99 = float(np.percentile(lat, 99))
        print(f"read p99 under 200 ms: {'yes' if p99 < 200 else 'NO'} ({p99:.1f} ms)")
        ok = not stats.errors and counts["succeeded"] == args.analyses and p99 < 200
        return 0 if ok else 1
    finally:
        for child in multiprocessing.active_children():  # the upload processes, if the run broke off
            child.terminate()
        for proc in procs:
            stop(proc)
        drop_database(args.pg_admin, url)


if __name__ == "__main__":
    raise SystemExit(main())
