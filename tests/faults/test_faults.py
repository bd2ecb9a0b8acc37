"""Faults with real processes: Redis restarted (without persistence) while jobs are queued, PostgreSQL
restarted while a job writes. Each shows that no analysis is lost or left running and that no result is
duplicated. (A worker SIGKILLed mid-job: tests/faults/test_worker_loss.py.)"""

from __future__ import annotations

from pathlib import Path

import httpx
import pytest
from ccong_testkit.faults import OwnPostgres, OwnRedis, assert_nothing_lost, final_states
from ccong_testkit.service import (
    SHORT_OPTIONS,
    alembic_upgrade,
    poll_analysis,
    service_env,
    start_server,
    start_worker,
    wait_for,
)

pytestmark = pytest.mark.service


def submit(http: httpx.Client, steps: int, peak: float) -> str:
    r = http.post("/api/v1/analyses", json={"builtin": "synthetic-bottleneck", "peak_demand_veh_h": peak,
                                            "steps": steps, "options": SHORT_OPTIONS})
    assert r.status_code == 202, r.text
    return str(r.json()["id"])


def test_redis_restarted_while_jobs_are_queued(own_pg_url: str, queue_name: str, tmp_path: Path) -> None:
    broker = OwnRedis(tmp_path)
    env = service_env(own_pg_url, broker.url, queue_name, CCONG_REQUEUE_QUEUED_S="3")
    server, base = start_server(env, tmp_path)
    worker = None
    try:
        with httpx.Client(base_url=base, timeout=30) as http:
            worker = start_worker(env, "w1", tmp_path)
            ids = [submit(http, 120, 5200 + 100 * i) for i in range(4)]
            # the worker runs the first; the other three wait in Redis
            wait_for(lambda: http.get(f"/api/v1/analyses/{ids[0]}").json()["status"] == "running", 120,
                     "the first job to run")
            assert broker.llen(queue_name) >= 2
            broker.restart()  # no persistence: every queued message is gone
            assert broker.llen(queue_name) == 0
            assert all(http.get(f"/api/v1/analyses/{i}").json()["status"] in ("queued", "running", "succeeded")
                       for i in ids)
            for aid in ids:
                a = poll_analysis(http, f"/api/v1/analyses/{aid}", timeout_s=240)
                assert a["status"] == "succeeded", f"{a}\n{worker.log()}\n{server.log()}"
        states = final_states(own_pg_url, ids)
        assert_nothing_lost(states)
        assert all(st["status"] == "succeeded" for st in states.values()), states
        logs = server.whole_log() + worker.whole_log()
        assert "message was lost; resent" in logs, logs[-12000:]  # the reconciler, not luck, brought them back
    finally:
        if worker is not None:
            worker.stop()
        server.stop()
        broker.stop()


def test_postgres_restarted_while_a_job_writes(redis_url: str, queue_name: str, tmp_path: Path) -> None:
    pg = OwnPostgres()
    server = worker = None
    try:
        alembic_upgrade(pg.url)
        env = service_env(pg.url, redis_url, queue_name, CCONG_DB_RETRY_S="60", CCONG_HEARTBEAT_STALE_S="20")
        server, base = start_server(env, tmp_path)
        worker = start_worker(env, "w1", tmp_path)
        with httpx.Client(base_url=base, timeout=30) as http:
            ids = [submit(http, 720, 5500), submit(http, 60, 5000)]
            url = f"/api/v1/analyses/{ids[0]}"
            a = wait_for(lambda: (lambda b: b if b["status"] == "running" and b["progress"]["windows_done"] >= 2
                                  else None)(http.get(url).json()), 180, "the job to write its windows")
            assert a["progress"]["windows_done"] < a["progress"]["windows_total"], "ended before the restart"
            pg.stop()
            wait_for(lambda: "database unavailable" in worker.log(), 60, "the job to hit the outage")
            pg.start()
            for aid in ids:
                poll_analysis(http, f"/api/v1/analyses/{aid}", timeout_s=300)
        states = final_states(pg.url, ids)
        assert_nothing_lost(states)
        assert states[ids[0]]["status"] == "succeeded", (states, worker.log())
    finally:
        if worker is not None:
            worker.stop()
        if server is not None:
            server.stop()
        pg.destroy()
