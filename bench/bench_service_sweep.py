"""Throughput of the service: the 29-scenario synthetic sweep (peaks 5100:6500:50 veh/h) submitted through
the API (POST /api/v1/sweeps) and run by 1, then 2, Celery workers on PostgreSQL + Redis.

    python bench/bench_service_sweep.py                       # the full sweep (720 steps: long)
    python bench/bench_service_sweep.py --steps 60 --peaks 5100:6500:350 --np 10 --nc 5   # reduced

Prints analyses per hour for each worker count and the speed-up. Each run gets a fresh database
(created on --pg-admin's server, migrated with Alembic, dropped afterwards) and its own Redis queue.
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any

import httpx
import psycopg
from sqlalchemy.engine import make_url

REPO = Path(__file__).resolve().parents[1]


def parse_peaks(spec: str) -> list[float]:
    """'5100:6500:50' (inclusive) or '5100,5500,6000'."""
    if ":" in spec:
        lo, hi, step = (float(x) for x in spec.split(":"))
        n = int(round((hi - lo) / step)) + 1
        return [lo + i * step for i in range(n) if lo + i * step <= hi + 1e-9]
    return [float(x) for x in spec.split(",") if x]


def _libpq(url: str) -> str:
    return make_url(url).set(drivername="postgresql").render_as_string(hide_password=False)


def fresh_database(admin: str) -> str:
    name = f"ccong_bench_{uuid.uuid4().hex[:8]}"
    with psycopg.connect(_libpq(admin), autocommit=True) as conn:
        conn.execute(f'CREATE DATABASE "{name}"')
    url = make_url(admin).set(database=name).render_as_string(hide_password=False)
    subprocess.run([sys.executable, "-m", "alembic", "-c", str(REPO / "alembic.ini"), "upgrade", "head"],
                   env={**os.environ, "CCONG_DATABASE_URL": url}, check=True, capture_output=True)
    return url


def drop_database(admin: str, url: str) -> None:
    with psycopg.connect(_libpq(admin), autocommit=True) as conn:
        conn.execute(f'DROP DATABASE IF EXISTS "{make_url(url).database}" WITH (FORCE)')


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def spawn(args: list[str], env: dict[str, str], log: Path) -> subprocess.Popen[bytes]:
    return subprocess.Popen(args, env=env, cwd=REPO, stdout=open(log, "wb"), stderr=subprocess.STDOUT,  # noqa: SIM115
                            start_new_session=True)


def stop(p: subprocess.Popen[bytes]) -> None:
    if p.poll() is None:
        os.killpg(p.pid, signal.SIGTERM)
        try:
            p.wait(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


def wait_healthy(base: str, api: subprocess.Popen[bytes], what: str, timeout_s: float = 120.0) -> None:
    """Until ``base``/healthz answers 200; SystemExit naming ``what`` (its log) when the API process ends or
    ``timeout_s`` passes first."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            if httpx.get(base + "/healthz", timeout=2).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        if time.monotonic() > deadline or api.poll() is not None:
            raise SystemExit(f"the API did not start; see {what}")
        time.sleep(0.3)


def spawn_worker(queue: str, name: str, env: dict[str, str], log: Path) -> subprocess.Popen[bytes]:
    """One Celery worker (concurrency 1) on ``queue``, as the production topology runs it."""
    return spawn([sys.executable, "-m", "celery", "-A", "worker.celery_app", "worker", "--concurrency", "1", "-Q",
                  queue, "-n", f"{name}@%h", "--without-gossip", "--without-mingle", "-l", "warning"], env, log)


def run_once(n_workers: int, peaks: list[float], args: argparse.Namespace, logs: Path) -> dict[str, Any]:
    url = fresh_database(args.pg_admin)
    queue = f"ccong-bench-{uuid.uuid4().hex[:6]}"
    env = {k: v for k, v in os.environ.items() if not k.startswith("CCONG_")}
    env.update(CCONG_DATABASE_URL=url, CCONG_BROKER_URL=args.redis, CCONG_QUEUE_NAME=queue, PYTHONUNBUFFERED="1")
    port = free_port()
    procs = [spawn([sys.executable, "-m", "ccong.cli.service", "serve", "--port", str(port), "--log-level", "warning"],
                   env, logs / f"api-{n_workers}.log")]
    base = f"http://127.0.0.1:{port}"
    try:
        wait_healthy(base, procs[0], f"{logs}/api-{n_workers}.log")
        for i in range(n_workers):
            procs.append(spawn_worker(queue, f"bench{i}", env, logs / f"worker-{n_workers}-{i}.log"))
        # wait for the workers to be ready, so the clock measures the analyses and not the start-up
        ready = time.monotonic() + 120
        while time.monotonic() < ready:
            out = subprocess.run([sys.executable, "-m", "celery", "-A", "worker.celery_app", "inspect", "ping",
                                  "--timeout", "2"], env=env, cwd=REPO, capture_output=True, text=True)
            if out.stdout.count("pong") >= n_workers:
                break
        options: dict[str, Any] = {}
        if args.np is not None:
            options["np"] = args.np
        if args.nc is not None:
            options["nc"] = args.nc
        body = {"builtin": "synthetic-bottleneck", "steps": args.steps, "values": peaks, "options": options}
        t0 = time.monotonic()
        r = httpx.post(base + "/api/v1/sweeps", json=body, timeout=60)
        r.raise_for_status()
        sid = r.json()["id"]
        while True:
            sweep = httpx.get(f"{base}/api/v1/sweeps/{sid}", timeout=60).json()
            if sweep["status"] not in ("queued", "running"):
                break
            if time.monotonic() - t0 > args.timeout:
                raise SystemExit(f"the sweep did not finish in {args.timeout} s: {sweep['counts']}")
            time.sleep(0.5)
        wall = time.monotonic() - t0
        return {
            "workers": n_workers,
            "analyses": len(peaks),
            "succeeded": sweep["counts"].get("succeeded", 0),
            "wall_s": wall,
            "per_hour": len(peaks) / wall * 3600.0,
            "table": sweep["table"],
        }
    finally:
        for p in reversed(procs):
            stop(p)
        drop_database(args.pg_admin, url)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=720, help="steps of each scenario (720 = the paper's 2 h)")
    ap.add_argument("--peaks", default="5100:6500:50", help="lo:hi:step (inclusive) or a comma list, veh/h")
    ap.add_argument("--np", type=int, default=None, help="prediction horizon (default: the engine's, 40)")
    ap.add_argument("--nc", type=int, default=None, help="control horizon (default: the engine's, 5)")
    ap.add_argument("--workers", default="1,2", help="worker counts to compare")
    ap.add_argument("--pg-admin", default=os.environ.get("CCONG_TEST_PG_ADMIN",
                                                         "postgresql+psycopg://postgres@127.0.0.1:5432/postgres"))
    ap.add_argument("--redis", default=os.environ.get("CCONG_BENCH_REDIS", "redis://127.0.0.1:6379/12"))
    ap.add_argument("--timeout", type=float, default=6 * 3600, help="give up on one sweep after this, s")
    args = ap.parse_args(argv)
    peaks = parse_peaks(args.peaks)
    logs = Path(tempfile.mkdtemp(prefix="ccong-bench-"))
    print(f"sweep: {len(peaks)} synthetic scenarios, peaks {peaks[0]:g}..{peaks[-1]:g} veh/h, {args.steps} steps, "
          f"np={args.np or 'default'} nc={args.nc or 'default'}; cpus={os.cpu_count()}; logs {logs}", flush=True)
    results = []
    for n in (int(x) for x in args.workers.split(",")):
        res = run_once(n, peaks, args, logs)
        results.append(res)
        print(f"{n} worker(s): {res['succeeded']}/{res['analyses']} succeeded in {res['wall_s']:.1f} s "
              f"-> {res['per_hour']:.0f} analyses/hour", flush=True)
    if len(results) > 1:
        base = results[0]
        for res in results[1:]:
            print(f"speed-up {res['workers']} vs {base['workers']} worker(s): {res['per_hour'] / base['per_hour']:.2f}x")
    cc = {row["peak_demand_veh_h"]: row["controllable_congestion"] for row in results[-1]["table"]}
    print("controllable congestion by peak:", ", ".join(f"{k:g}: {v:.3f}" if v is not None else f"{k:g}: -"
                                                        for k, v in cc.items()))
    return 0 if all(r["succeeded"] == r["analyses"] for r in results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
