"""Only the attempt that owns a job changes it: a stale attempt's time limit cannot end the newer attempt,
and a failed send fails the job only while no worker has it.

The Celery task runs in this process (``run_analysis_task`` is what a worker calls), on the real
PostgreSQL database, with the soft-time-limit handler that billiard installs in each pool process: the
limit is delivered the way a worker delivers it, as SIGUSR1 raising ``SoftTimeLimitExceeded``."""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Iterator
from types import ModuleType

import pytest
from billiard.exceptions import SoftTimeLimitExceeded
from billiard.pool import soft_timeout_sighandler
from ccong_testkit.service import wait_for
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, text
from sqlalchemy.engine import make_url

from ccong.db.models import Analysis, AnalysisStatus
from ccong.db.session import session_scope
from ccong.jobs import store
from ccong.jobs.reaper import reap
from ccong.settings import Settings

pytestmark = pytest.mark.service


@pytest.fixture()
def worker_module(api_settings: Settings, monkeypatch: pytest.MonkeyPatch) -> Iterator[ModuleType]:
    """``worker.celery_app`` on the test database, its statements giving up on a lock after 100 ms (the
    job then retries, as it does while the database is unreachable)."""
    monkeypatch.setenv("CCONG_BROKER_URL", str(api_settings.broker_url))
    import worker.celery_app as celery_app

    url = make_url(api_settings.database_url).update_query_dict({"options": "-c lock_timeout=100"})
    monkeypatch.setattr(celery_app, "settings", api_settings.model_copy(
        update={"database_url": url.render_as_string(hide_password=False), "db_retry_s": 60.0}))
    previous = signal.signal(signal.SIGUSR1, soft_timeout_sighandler)  # what billiard's pool process installs
    try:
        yield celery_app
    finally:
        signal.signal(signal.SIGUSR1, previous)


def sleeping_in_a_retry(thread_id: int, operation: str) -> bool:
    """True while thread ``thread_id`` waits between two tries of ``store.<operation>`` (``retrying``)."""
    frame = sys._current_frames().get(thread_id)
    return (frame is not None and frame.f_code.co_name == "wrapper"
            and frame.f_code.co_filename.endswith("store.py")
            and getattr(frame.f_locals.get("fn"), "__name__", None) == operation)


def submit(client: TestClient) -> str:
    r = client.post("/api/v1/analyses", json={"builtin": "synthetic-bottleneck", "steps": 40,
                                              "options": {"np": 10, "nc": 5}})
    assert r.status_code == 202, r.text
    return str(r.json()["id"])


def test_a_stale_attempts_time_limit_leaves_the_newer_attempt_alone(
    client: TestClient, api_settings: Settings, worker_module: ModuleType
) -> None:
    url = api_settings.database_url
    aid = submit(client)
    # attempt 1's worker stalled: the reaper requeued the job, and attempt 2 owns it now
    assert isinstance(store.claim(url, aid, "worker-that-stalled"), store.Claim)
    assert [s for i, s in reap(url, 0.0, lambda _: None) if i == aid] == [AnalysisStatus.QUEUED]
    newer = store.claim(url, aid, "worker-now-running-it")
    assert isinstance(newer, store.Claim) and newer.attempt == 2

    # attempt 1's message comes back to its worker (redelivered when the worker came back), and the
    # worker's time limit fires while the task waits for its claim: the database does not let it write
    # (a lock on the table, and the lock timeout of the task's connection), so it sleeps between tries
    main = threading.get_ident()
    locker = create_engine(url).connect()
    outcome: list[object] = []
    try:
        locker.execute(text("LOCK TABLE analyses IN EXCLUSIVE MODE"))  # reads go on, writes wait

        def deliver_the_time_limit() -> None:
            try:
                wait_for(lambda: sleeping_in_a_retry(main, "claim"), 60, "the task retrying its claim", 0.005)
                signal.pthread_kill(main, signal.SIGUSR1)  # what billiard's pool does at the soft limit
            finally:
                locker.rollback()  # the database answers again

        helper = threading.Thread(target=deliver_the_time_limit, daemon=True)
        helper.start()
        try:
            outcome.append(worker_module.run_analysis_task(aid))
        except SoftTimeLimitExceeded as e:  # nothing of this attempt to fail: the limit goes to Celery
            outcome.append(e)
        helper.join(timeout=30)
    finally:
        locker.rollback()
        locker.close()

    assert isinstance(outcome[0], SoftTimeLimitExceeded), outcome
    with session_scope(url) as s:
        a = s.get(Analysis, aid)
        assert a is not None
        assert (a.status, a.run_token, a.attempts, a.error) == (AnalysisStatus.RUNNING, newer.token, 2, None), \
            f"the stale attempt's time limit changed the newer attempt: {a.status}, {a.error}"
    # and the newer attempt still owns the job: it writes its heartbeat and can end it
    assert store.heartbeat(url, newer)
    assert store.finish(url, newer, AnalysisStatus.CANCELLED)


def test_a_failed_send_fails_the_job_only_while_it_is_still_queued(client: TestClient, api_settings: Settings) -> None:
    url = api_settings.database_url
    unsent, delivered = submit(client), submit(client)
    # the broker took the second message after all: a worker claimed it before the API saw the error
    running = store.claim(url, delivered, "worker-that-got-the-message")
    assert isinstance(running, store.Claim)
    why = "the job broker could not be reached"
    with session_scope(url) as s:
        assert store.fail_unsent(s, unsent, why)
        assert not store.fail_unsent(s, delivered, why)
    with session_scope(url) as s:
        a, b = s.get(Analysis, unsent), s.get(Analysis, delivered)
        assert a is not None and b is not None
        assert (a.status, a.error) == (AnalysisStatus.FAILED, why) and a.finished_at is not None
        assert (b.status, b.run_token, b.error) == (AnalysisStatus.RUNNING, running.token, None)
