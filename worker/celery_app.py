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
from celery.signals import worker_process_init, worker_ready, worker_shutdown

from ccong.jobs.priority import SOLVER_NICENESS, lower_cpu_priority
from ccong.jobs.queue import TASK_NAME, CeleryQueue, celery_config
from ccong.jobs.reaper import ReaperThread
from ccong.jobs.runner import TimeLimit, run_job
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


#: the soft time limit as the job sees it: Celery raises the exception inside the task, and the attempt
#: (only this attempt: the failure is token-checked in ``ccong.jobs.store``) is failed with the reason
TIME_LIMIT = TimeLimit(
    SoftTimeLimitExceeded,
    f"the analysis exceeded the worker's time limit ({settings.soft_time_limit_s} s); use shorter horizons or "
    "a max_total_s budget, or raise CCONG_JOB_SOFT_TIME_LIMIT_S",
)


@app.task(name=TASK_NAME, bind=True)
def run_analysis_task(self: Any, analysis_id: str) -> str:
    return run_job(analysis_id, settings.database_url, settings.heartbeat_interval_s, settings.db_retry_s,
                   time_limit=TIME_LIMIT)


_reaper: list[ReaperThread] = []
_lock = threading.Lock()


@worker_process_init.connect
def _lower_priority(**_: Any) -> None:
    """Solver processes run below the API (nice +10, and their session's autogroup where the scheduler
    shares the CPU by session): on a machine they share, reads stay fast while the workers saturate the
    CPUs (ccong.jobs.local lowers the embedded pool, which shares the API's session, by nice alone)."""
    lower_cpu_priority(SOLVER_NICENESS)


@worker_ready.connect
def _start_reaper(**_: Any) -> None:
    """The worker also reaps, so a job whose worker died is requeued even while no API runs."""
    with _lock:
        if _reaper:
            return
        t = ReaperThread.from_settings(settings, CeleryQueue(settings))
        t.start()
        _reaper.append(t)


@worker_shutdown.connect
def _stop_reaper(**_: Any) -> None:
    for t in _reaper:
        t.stop()
