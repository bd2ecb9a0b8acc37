"""Sending jobs: to Celery over the broker (production) or to the embedded process pool."""

from __future__ import annotations

from typing import Any, Protocol

from ccong.settings import Settings

TASK_NAME = "ccong.run_analysis"


class JobQueue(Protocol):
    def enqueue(self, analysis_id: str) -> None: ...

    def health(self) -> dict[str, Any]: ...

    def close(self) -> None: ...


def celery_config(settings: Settings) -> dict[str, Any]:
    """Celery settings shared by the API (producer) and the workers (consumers)."""
    return {
        "broker_url": settings.broker_url,
        "broker_connection_retry_on_startup": True,
        # a job is acknowledged when it ends, so a worker that dies mid-job does not lose it
        "task_acks_late": True,
        "task_reject_on_worker_lost": True,
        "worker_prefetch_multiplier": 1,
        # Redis redelivers an unacknowledged job after this; it must exceed the longest job
        "broker_transport_options": {"visibility_timeout": settings.visibility_timeout_s},
        "task_soft_time_limit": settings.job_soft_time_limit_s,
        "task_time_limit": settings.job_soft_time_limit_s + 60,
        "task_default_queue": settings.queue_name,
        "task_serializer": "json",
        "accept_content": ["json"],
        "task_ignore_result": True,
        "worker_send_task_events": False,
        "worker_hijack_root_logger": False,
    }


class CeleryQueue:
    def __init__(self, settings: Settings) -> None:
        from celery import Celery

        self.settings = settings
        self.app = Celery("ccong-api")
        self.app.conf.update(celery_config(settings))

    def enqueue(self, analysis_id: str) -> None:
        self.app.send_task(TASK_NAME, args=[analysis_id], queue=self.settings.queue_name)

    def health(self) -> dict[str, Any]:
        url = self.settings.broker_url or ""
        try:
            if url.startswith(("redis://", "rediss://", "unix://")):
                import redis

                client = redis.Redis.from_url(url, socket_connect_timeout=2, socket_timeout=2)
                client.ping()
                depth = client.llen(self.settings.queue_name)
                client.close()
                return {"ok": True, "kind": "redis", "queued_messages": int(depth)}  # type: ignore[arg-type]
            with self.app.connection_for_write() as conn:
                conn.ensure_connection(max_retries=1, timeout=2)
            return {"ok": True, "kind": url.split(":", 1)[0]}
        except Exception as e:
            return {"ok": False, "kind": url.split(":", 1)[0], "error": f"{type(e).__name__}: {e}"}

    def close(self) -> None:
        self.app.close()


def make_queue(settings: Settings) -> JobQueue:
    if settings.embedded:
        from ccong.jobs.local import LocalQueue

        return LocalQueue(settings)
    return CeleryQueue(settings)
