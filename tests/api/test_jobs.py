"""The job function on real PostgreSQL: run, idempotent rerun, lost worker (reaper), attempt cap,
cancel between windows, figures and charts from the stored result. Jobs run in-process here
(``run_job`` is what the Celery task and the embedded pool call); tests/e2e runs them in real workers."""

from __future__ import annotations

import json
import threading
import time
import uuid
from datetime import UTC, datetime, timedelta
from typing import Any

import pytest
import redis
from ccong_testkit.service import wait_for
from fastapi.testclient import TestClient
from pydantic import ValidationError
from sqlalchemy import func, select

from ccong.db.models import Analysis, AnalysisResultRow
from ccong.db.session import session_scope
from ccong.jobs import store
from ccong.jobs.queue import UNACKED_INDEX_KEY, UNACKED_KEY, CeleryQueue, redis_unacked_tags
from ccong.jobs.reaper import HeartbeatWatch, ReaperThread, reap
from ccong.jobs.runner import run_job
from ccong.settings import Settings

pytestmark = pytest.mark.service
SHORT = {"np": 10, "nc": 5}


def submit(client: TestClient, peak: float = 5500, steps: int = 40, **options: Any) -> str:
    r = client.post("/api/v1/analyses", json={"builtin": "synthetic-bottleneck", "peak_demand_veh_h": peak,
                                              "steps": steps, "options": SHORT | options})
    assert r.status_code == 202, r.text
    return str(r.json()["id"])


def result_rows(settings: Settings, aid: str) -> int:
    with session_scope(settings.database_url) as s:
        return int(s.scalar(select(func.count()).select_from(AnalysisResultRow)
                            .where(AnalysisResultRow.analysis_id == aid)) or 0)


def db_state(settings: Settings, aid: str) -> dict[str, Any]:
    with session_scope(settings.database_url) as s:
        a = s.get(Analysis, aid)
        assert a is not None
        row = {c.name: getattr(a, c.name) for c in Analysis.__table__.columns}
        res = s.scalars(select(AnalysisResultRow).where(AnalysisResultRow.analysis_id == aid)).all()
        row["results"] = [(r.id, r.summary, r.created_at, len(r.fields_npz)) for r in res]
        return row


def reap_one(settings: Settings, aid: str) -> list[str]:
    requeued: list[str] = []
    changed = reap(settings.database_url, 0.0, requeued.append)
    return [status for i, status in changed if i == aid] + [f"requeued:{i}" for i in requeued if i == aid]


def test_job_runs_and_a_rerun_changes_nothing(client: TestClient, api_settings: Settings) -> None:
    aid = submit(client)
    assert run_job(aid, api_settings.database_url, 1.0) == "succeeded"
    a = client.get(f"/api/v1/analyses/{aid}").json()
    assert a["status"] == "succeeded" and a["attempts"] == 1 and a["error"] is None
    assert a["progress"]["windows_total"] > 0
    assert a["progress"]["windows_done"] == a["progress"]["windows_total"]
    for key in ("controllable_congestion", "delay_per_vehicle_min", "uncontrolled_tts_veh_h", "windows"):
        assert key in a["result"]
    before = db_state(api_settings, aid)
    assert len(before["results"]) == 1
    assert run_job(aid, api_settings.database_url, 1.0) == "succeeded"  # e.g. a redelivered message
    assert db_state(api_settings, aid) == before


def test_a_lost_worker_is_requeued_and_the_job_runs_once(client: TestClient, api_settings: Settings) -> None:
    aid = submit(client, peak=5300)
    doomed = store.claim(api_settings.database_url, aid, "worker-that-dies")
    assert isinstance(doomed, store.Claim)
    assert client.get(f"/api/v1/analyses/{aid}").json()["status"] == "running"
    assert reap_one(api_settings, aid) == ["queued", f"requeued:{aid}"]
    a = client.get(f"/api/v1/analyses/{aid}").json()
    assert a["status"] == "queued" and "heartbeat" in a["error"] and a["attempts"] == 1
    # the dead attempt, were it to wake up, can write nothing
    with pytest.raises(store.LostClaim):
        store.progress(api_settings.database_url, doomed, 1, 8, 0.1, None)
    assert not store.store_result(api_settings.database_url, doomed, {}, {}, b"", None, None)
    assert run_job(aid, api_settings.database_url, 1.0) == "succeeded"
    a = client.get(f"/api/v1/analyses/{aid}").json()
    assert a["status"] == "succeeded" and a["attempts"] == 2
    assert result_rows(api_settings, aid) == 1


def attempt(aid: str, beat: datetime | None, token: str = "t1") -> store.RunningAttempt:
    return store.RunningAttempt(aid, token, 1, 3, False, beat)


def test_a_heartbeat_is_stale_once_it_stood_still_for_the_limit_on_the_reapers_own_clock() -> None:
    watch = HeartbeatWatch()
    long_ago = datetime.now(UTC) - timedelta(hours=5)  # by the clock of its host: never consulted

    def passes(running: list[store.RunningAttempt], start: float, end: float) -> list[tuple[float, str, float]]:
        """A pass every second from ``start`` to ``end``: (time, analysis, silent for) of each stale find."""
        return [(float(t), r.analysis_id, silent) for t in range(int(start), int(end) + 1)
                for r, silent in watch.stale(running, 15.0, now=float(t))]

    first = attempt("a", long_ago)
    assert passes([first], 100, 114) == []  # first seen at 100: it may be beating still
    assert passes([first], 115, 115) == [(115.0, "a", 15.0)]
    # a heartbeat that moved starts the count again; so does a new attempt (token) of the same analysis
    moved = attempt("a", long_ago + timedelta(seconds=3))
    assert passes([moved], 116, 130) == []
    assert passes([attempt("a", long_ago + timedelta(seconds=3), token="t2")], 131, 145) == []
    # a pass that could not read the database restarts the watch: nobody could write a heartbeat meanwhile
    watch.restart()
    assert passes([moved], 200, 214) == [] and len(passes([moved], 215, 215)) == 1
    # so does a pause of the reaper itself longer than half the limit: it did not watch meanwhile
    assert passes([moved], 223, 237) == [] and len(passes([moved], 238, 238)) == 1
    # what ran no more is forgotten
    assert passes([], 239, 239) == [] and passes([moved], 240, 254) == []


def test_the_heartbeat_defaults_requeue_within_30_s_and_a_limit_under_three_beats_or_passes_stops_the_start() -> None:
    s = Settings()
    # the requeue comes at most the limit and two reaper passes after the last beat (docs/service.md)
    assert s.heartbeat_stale_s + 2 * s.reaper_interval_s < 30
    assert s.heartbeat_stale_s >= 3 * s.heartbeat_interval_s
    with pytest.raises(ValidationError, match="CCONG_HEARTBEAT_STALE_S = 15 must be at least 3 x"):
        Settings(heartbeat_interval_s=10, heartbeat_stale_s=15)
    with pytest.raises(ValidationError, match="CCONG_REAPER_INTERVAL_S = 10 must be at most"):
        Settings(heartbeat_stale_s=15, reaper_interval_s=10)


def test_the_reaper_takes_only_a_job_whose_heartbeat_stopped(client: TestClient, api_settings: Settings) -> None:
    url, stale_s = api_settings.database_url, 1.0
    aid = submit(client, peak=5400)
    claim = store.claim(url, aid, "worker-that-beats-then-dies")
    assert isinstance(claim, store.Claim)
    watch, requeued, dropped = HeartbeatWatch(), [], []

    def one_pass() -> list[str]:
        time.sleep(0.05)
        changed = reap(url, stale_s, requeued.append, lambda i: dropped.append(i) or 0, watch)
        return [status for i, status in changed if i == aid]

    assert one_pass() == []
    started = time.monotonic()
    while time.monotonic() - started < 0.6:
        assert one_pass() == []
    assert store.heartbeat(url, claim)
    beat = time.monotonic()
    found = wait_for(one_pass, 30, "the reaper to find the stopped heartbeat", 0)
    assert found == ["queued"]
    assert time.monotonic() - beat >= stale_s  # counted from the beat it saw, not from the claim
    assert aid in requeued and aid in dropped  # its lost delivery dropped, then sent again
    assert not store.heartbeat(url, claim)


def test_a_solve_longer_than_the_stale_limit_keeps_its_attempt(client: TestClient, api_settings: Settings) -> None:
    """The full-horizon bound is one IPOPT solve of the whole period, with no progress written meanwhile: only
    the job's heartbeat thread keeps the attempt alive through it, beside a reaper whose stale limit is shorter
    than the solve. In-process, as in a worker's pool process: the solve and the thread share one interpreter
    (a real worker would run at nice +10, slow to test on a busy host)."""
    # 360 steps: the whole-period solve took 1.7 s at 180 on an idle machine, under the limit, so the test
    # showed nothing there; it needs a solve that outlasts the limit on a fast machine too
    url, stale_s = api_settings.database_url, 2.5
    aid = submit(client, steps=360, bound="full-horizon", nc=10)
    requeued: list[str] = []
    reaper = ReaperThread(url, stale_s, 0.25, requeued.append)
    reaper.start()
    try:
        assert run_job(aid, url, heartbeat_interval_s=0.25) == "succeeded"
    finally:
        reaper.stop()
        reaper.join(timeout=30)
    a = client.get(f"/api/v1/analyses/{aid}").json()
    with session_scope(url) as s:
        summary = s.scalars(select(AnalysisResultRow.summary).where(AnalysisResultRow.analysis_id == aid)).one()
    solves = [float(x["seconds"]) for x in summary["bound"]["full_horizon_attempts"]]
    print(f"\nfull-horizon solves of {', '.join(f'{x:.1f}' for x in solves)} s beside a stale limit of {stale_s} s: "
          f"attempts {a['attempts']}")
    assert max(solves) > stale_s, f"no solve outlasted the stale limit, so nothing was shown: {solves}"
    assert a["attempts"] == 1 and aid not in requeued


def test_dropping_a_lost_delivery_removes_exactly_its_message_from_unacked(api_settings: Settings) -> None:
    """kombu's Redis transport keeps a delivered message in the ``unacked`` hash and ``unacked_index`` until it
    is acknowledged, and hands it out again after the visibility timeout: the reaper drops the message of
    the job it takes from a dead worker, and no other."""
    from kombu import Connection

    settings = api_settings.model_copy(update={"queue_name": f"ccong-drop-{uuid.uuid4().hex[:8]}"})
    assert settings.broker_url is not None
    queue, broker = CeleryQueue(settings), redis.Redis.from_url(settings.broker_url)
    lost, other = f"lost-{uuid.uuid4().hex[:8]}", f"live-{uuid.uuid4().hex[:8]}"
    try:
        queue.enqueue(lost)
        queue.enqueue(other)
        with Connection(settings.broker_url) as conn:
            channel = conn.channel()
            # delivered to consumers, acknowledged by neither: one died with its message, the other still runs
            delivered = [channel.basic_get(settings.queue_name, no_ack=False) for _ in range(2)]
            assert all(m is not None for m in delivered)
            (lost_tag,), (other_tag,) = redis_unacked_tags(broker, lost), redis_unacked_tags(broker, other)
            assert broker.zscore(UNACKED_INDEX_KEY, lost_tag) is not None
            assert queue.drop_deliveries(lost) == 1
            assert not broker.hexists(UNACKED_KEY, lost_tag) and broker.zscore(UNACKED_INDEX_KEY, lost_tag) is None
            assert redis_unacked_tags(broker, other) == [other_tag]
            pending = queue.pending_ids()
            assert pending is not None and other in pending and lost not in pending
            assert queue.drop_deliveries(lost) == 0
            channel.basic_ack(other_tag)
        # the channel's close restores what it still holds unacknowledged: the dropped message is not among it
        assert broker.llen(settings.queue_name) == 0
        assert redis_unacked_tags(broker, lost) == redis_unacked_tags(broker, other) == []
    finally:
        broker.delete(settings.queue_name)
        broker.close()
        queue.close()


def test_the_attempt_cap_fails_the_job_with_the_reason(client: TestClient, api_settings: Settings) -> None:
    aid = submit(client, peak=5200)
    statuses = []
    for _ in range(api_settings.max_attempts):
        assert isinstance(store.claim(api_settings.database_url, aid, "flaky-worker"), store.Claim)
        statuses += reap_one(api_settings, aid)
    assert [s for s in statuses if not s.startswith("requeued")] == ["queued"] * (api_settings.max_attempts - 1) + [
        "failed"]
    a = client.get(f"/api/v1/analyses/{aid}").json()
    assert a["status"] == "failed" and a["attempts"] == api_settings.max_attempts
    assert "worker lost" in a["error"] and f"attempt {api_settings.max_attempts} of" in a["error"]
    assert run_job(aid, api_settings.database_url, 1.0) == "failed"  # a late redelivery runs nothing
    assert result_rows(api_settings, aid) == 0


def test_cancel_stops_a_running_job_between_windows(client: TestClient, api_settings: Settings) -> None:
    aid = submit(client, steps=200)
    out: list[str] = []
    t = threading.Thread(target=lambda: out.append(run_job(aid, api_settings.database_url, 1.0)))
    t.start()
    try:
        wait_for(lambda: client.get(f"/api/v1/analyses/{aid}").json()["progress"]["windows_done"] >= 1, 120,
                 "the first window")
        r = client.post(f"/api/v1/analyses/{aid}/cancel")
        assert r.status_code == 200 and r.json()["cancel_requested"]
    finally:
        t.join(timeout=300)
    assert out == ["cancelled"]
    a = client.get(f"/api/v1/analyses/{aid}").json()
    assert a["status"] == "cancelled" and a["result"] is None
    assert a["progress"]["windows_done"] < a["progress"]["windows_total"]
    assert result_rows(api_settings, aid) == 0


def test_figures_tables_and_the_decision_chart_come_from_stored_results(
    client: TestClient, api_settings: Settings
) -> None:
    peaks = [5000.0, 6000.0]
    sweep = client.post("/api/v1/sweeps", json={"builtin": "synthetic-bottleneck", "steps": 40, "values": peaks,
                                                "options": SHORT}).json()
    queued_aid = submit(client)
    r = client.get(f"/api/v1/analyses/{queued_aid}/figures/time-space")
    assert r.status_code == 409 and "queued" in r.json()["message"]
    for aid in sweep["analyses"]:
        assert run_job(aid, api_settings.database_url, 1.0) == "succeeded"
    table = client.get(f"/api/v1/sweeps/{sweep['id']}").json()
    assert table["status"] == "succeeded"
    for row in table["table"]:
        a = client.get(f"/api/v1/analyses/{row['analysis_id']}").json()
        assert row["controllable_congestion"] == a["result"]["controllable_congestion"]
        assert row["delay_per_vehicle_min"] == a["result"]["delay_per_vehicle_min"]
    aid = sweep["analyses"][0]
    for name in ("time-space", "speed-limits"):
        metric = client.get(f"/api/v1/analyses/{aid}/figures/{name}")
        us = client.get(f"/api/v1/analyses/{aid}/figures/{name}?units=us")
        assert metric.status_code == 200 and us.status_code == 200
        assert metric.json()["data"] and metric.json()["layout"]
        assert metric.json() != us.json()
    r = client.get(f"/api/v1/analyses/{aid}/figures/contour")
    assert r.status_code == 422 and "time-space" in r.json()["message"]  # the names are an enum of the schema
    assert client.get(f"/api/v1/analyses/{aid}/figures/time-space?units=furlongs").status_code == 422
    bars = client.get(f"/api/v1/sweeps/{sweep['id']}/figures/delay-bars")
    assert bars.status_code == 200 and bars.json()["data"]
    assert client.get(f"/api/v1/analyses/{aid}/figures/delay-bars").json() == bars.json()
    assert client.get(f"/api/v1/analyses/{queued_aid}/figures/delay-bars").status_code == 404
    chart = client.get("/api/v1/decision-chart")
    assert chart.status_code == 200
    text = json.dumps(chart.json())  # plotly escapes "/" in its text; compare what a JSON reader sees
    labels = [client.get(f"/api/v1/analyses/{i}").json()["label"] for i in sweep["analyses"]]
    assert all(label in text for label in labels)


def test_a_constraint_sweep_has_its_table_and_delay_bars(client: TestClient, api_settings: Settings) -> None:
    sweep = client.post("/api/v1/sweeps", json={"builtin": "synthetic-bottleneck", "steps": 40, "parameter":
                                                "min_speed_limit_kmh", "values": [30, 60], "options": SHORT}).json()
    for aid in sweep["analyses"]:
        assert run_job(aid, api_settings.database_url, 1.0) == "succeeded"
    table = client.get(f"/api/v1/sweeps/{sweep['id']}").json()
    assert table["status"] == "succeeded" and [r["value"] for r in table["table"]] == [30, 60]
    bars = client.get(f"/api/v1/sweeps/{sweep['id']}/figures/delay-bars?units=us")
    assert bars.status_code == 200
    fig = bars.json()
    assert fig["layout"]["xaxis"]["title"]["text"] == "minimum speed limit (mph)"
    assert fig["data"][0]["x"] == pytest.approx([30 / 1.609344, 60 / 1.609344])
