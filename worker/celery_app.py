"""Celery app: ``celery -A worker.celery_app worker --concurrency 1``.

The task takes only an analysis id; the job function (``ccong.jobs.runner.run_job``) reads everything
else from the database and writes progress, heartbeats and the result there. Settings come from the
``CCONG_*`` environment (see ``ccong.settings``); ``CCONG_BROKER_URL`` must be set.
"""

from __future__ import annotations

import logging
import threading
from typing import Any

from celery import Celery
from celery.exceptions import SoftTimeLimitExceeded
from celery.signals import worker_ready, worker_shutdown

from ccong.jobs.queue import TASK_NAME, CeleryQueue, celery_config
from ccong.jobs.reaper import ReaperThread
from ccong.settings import Settings

log = logging.getLogger("ccong.worker")

settings = Settings()
if settings.broker_url is None:
    raise RuntimeError(
        "CCONG_BROKER_URL is not set: the Celery worker needs a broker (e.g. CCONG_BROKER_URL=redis://127.0.0.1:6379/0). "
        "Without a broker, `ccong serve` runs the jobs itself"
    )

app = Celery("ccong")
app.conf.update(celery_config(settings))


@app.task(name=TASK_NAME, bind=True)
def run_analysis_task(self: Any, analysis_id: str) -> str:
    from ccong.jobs.runner import run_job

    try:
        return run_job(analysis_id, settings.database_url, settings.heartbeat_interval_s, settings.db_retry_s)
    except SoftTimeLimitExceeded:

        # the attempt still owns the row; fail it with the reason (the token check is inside finish)
        _fail_timed_out(analysis_id)
        raise


def _fail_timed_out(analysis_id: str) -> None:
    from sqlalchemy import update

    from ccong.db.models import FAILED, RUNNING, Analysis, utcnow
    from ccong.db.session import session_scope

    with session_scope(settings.database_url) as s:
        s.execute(
            update(Analysis)
            .where(Analysis.id == analysis_id, Analysis.status == RUNNING)
            .values(
                status=FAILED,
                finished_at=utcnow(),
                error=f"the analysis exceeded the worker's time limit ({settings.soft_time_limit_s} s); "
                "use shorter horizons or a max_total_s budget, or raise CCONG_JOB_SOFT_TIME_LIMIT_S",
            )
        )


_reaper: list[ReaperThread] = []
_lock = threading.Lock()


@worker_ready.connect
def _start_reaper(**_: Any) -> None:
    """The worker also reaps, so a job whose worker died is requeued even while no API runs."""
    with _lock:
        if _reaper:
            return
        queue = CeleryQueue(settings)
        t = ReaperThread(
            settings.database_url,
            settings.heartbeat_stale_s,
            settings.reaper_interval_s,
            queue.enqueue,
            pending=queue.pending_ids,
            requeue_queued_s=settings.requeue_queued_s,
        )
        t.start()
        _reaper.append(t)


@worker_shutdown.connect
def _stop_reaper(**_: Any) -> None:
    for t in _reaper:
        t.stop()
