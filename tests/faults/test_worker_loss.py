"""A lost worker with real processes: `ccong serve` on PostgreSQL, Redis, `celery worker` processes.

A worker SIGKILLed mid-job (its whole process group: no chance to requeue or clean up) is found by its
stopped heartbeat within seconds under the default settings, its job runs again on another worker, and its
message leaves Redis's unacked hash. (A single IPOPT solve longer than the stale limit is not taken for a
dead worker: tests/api/test_jobs.py.)"""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path

import httpx
import pytest
import redis
from ccong_testkit.service import (
    SHORT_OPTIONS,
    poll_analysis,
    service_env,
    start_server,
    start_worker,
    wait_for,
)
from sqlalchemy import select

from ccong.db.models import Analysis, AnalysisResultRow
from ccong.db.session import session_scope
from ccong.jobs.queue import UNACKED_INDEX_KEY, UNACKED_KEY, redis_pending_ids, redis_unacked_tags
from ccong.settings import Settings

pytestmark = pytest.mark.service

#: the shipped heartbeat settings (the fixtures' service_env shortens them for the other service tests)
DEFAULT_HEARTBEATS = {f"CCONG_{name.upper()}": str(Settings.model_fields[name].default)
                      for name in ("heartbeat_interval_s", "heartbeat_stale_s", "reaper_interval_s")}
#: the issue's bound on the time from the kill to the job's next start (issue 33)
RESTART_WITHIN_S = 30.0


def submit(http: httpx.Client, steps: int) -> str:
    r = http.post("/api/v1/analyses", json={"builtin": "synthetic-bottleneck", "peak_demand_veh_h": 5500,
                                            "steps": steps, "options": SHORT_OPTIONS})
    assert r.status_code == 202, r.text
    return str(r.json()["id"])


def analysis_row(url: str, aid: str) -> tuple[Analysis, list[AnalysisResultRow]]:
    with session_scope(url) as s:
        a = s.get(Analysis, aid)
        assert a is not None
        results = list(s.scalars(select(AnalysisResultRow).where(AnalysisResultRow.analysis_id == aid)))
        s.expunge_all()
        return a, results


def test_a_killed_workers_job_runs_again_within_seconds_and_leaves_unacked(
    own_pg_url: str, redis_url: str, queue_name: str, tmp_path: Path
) -> None:
    env = service_env(own_pg_url, redis_url, queue_name, **DEFAULT_HEARTBEATS)
    broker = redis.Redis.from_url(redis_url)
    server, base = start_server(env, tmp_path)
    doomed = start_worker(env, "doomed", tmp_path)
    rescuer = None
    try:
        with httpx.Client(base_url=base, timeout=30) as http:
            aid = submit(http, steps=240)
            url = f"/api/v1/analyses/{aid}"
            a = wait_for(lambda: (lambda b: b if b["status"] == "running" and b["progress"]["windows_done"] >= 1
                                  else None)(http.get(url).json()), 180, "the job to start its windows")
            assert a["progress"]["windows_done"] < a["progress"]["windows_total"], "the job ended before the kill"
            first_worker = analysis_row(own_pg_url, aid)[0].worker
            lost_tags = redis_unacked_tags(broker, aid)
            assert len(lost_tags) == 1, f"the running job's message should be unacknowledged: {lost_tags}"

            killed_at = datetime.now(UTC)
            doomed.kill()  # SIGKILL of the worker's process group, mid-job
            rescuer = start_worker(env, "rescuer", tmp_path)
            a = poll_analysis(http, url, timeout_s=300)
        row, results = analysis_row(own_pg_url, aid)
        logs = server.whole_log() + rescuer.whole_log()
        assert a["status"] == "succeeded", f"{a}\n{logs[-12000:]}"
        assert a["attempts"] == 2 and row.worker != first_worker
        assert len(results) == 1
        # the reaper found the stopped heartbeat (not Redis's visibility timeout, hours away)
        assert "its worker stopped sending heartbeats" in logs, logs[-12000:]
        assert row.enqueued_at is not None and row.started_at is not None
        requeued_s = (row.enqueued_at - killed_at).total_seconds()
        restarted_s = (row.started_at - killed_at).total_seconds()
        print(f"\nworker killed mid-job: requeued after {requeued_s:.1f} s, attempt 2 started after {restarted_s:.1f} s "
              f"(heartbeat every {DEFAULT_HEARTBEATS['CCONG_HEARTBEAT_INTERVAL_S']} s, stale after "
              f"{DEFAULT_HEARTBEATS['CCONG_HEARTBEAT_STALE_S']} s, reaper every "
              f"{DEFAULT_HEARTBEATS['CCONG_REAPER_INTERVAL_S']} s)")
        assert 0 < requeued_s <= restarted_s < RESTART_WITHIN_S, (requeued_s, restarted_s)
        # the killed worker's delivery left kombu's unacked hash and its index: Redis will not hand it out again
        for tag in lost_tags:
            assert not broker.hexists(UNACKED_KEY, tag) and broker.zscore(UNACKED_INDEX_KEY, tag) is None, tag
        # and the rescuer acknowledges its own once the task returns (acks_late: just after the result is stored)
        wait_for(lambda: redis_unacked_tags(broker, aid) == [], 60, "the rescuer to acknowledge its message")
        assert aid not in redis_pending_ids(redis_url, queue_name)  # nor is a copy waiting in the queue
    finally:
        doomed.stop()
        if rescuer is not None:
            rescuer.stop()
        server.stop()
        broker.close()
