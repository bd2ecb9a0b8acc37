"""Sending jobs: to Celery over the broker (production) or to the embedded process pool."""

from __future__ import annotations

import base64
import json
from typing import Any, Protocol

from ccong.settings import Settings

TASK_NAME = "ccong.run_analysis"


class JobQueue(Protocol):
    def enqueue(self, analysis_id: str) -> None: ...

    def health(self) -> dict[str, Any]: ...

    def pending_ids(self) -> set[str] | None:
        """Ids whose job message the broker (or pool) holds, waiting or delivered; None = cannot tell."""
        ...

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
        "task_soft_time_limit": settings.soft_time_limit_s,
        "task_time_limit": settings.hard_time_limit_s,
        "task_default_queue": settings.queue_name,
        "task_serializer": "json",
        "accept_content": ["json"],
        "task_ignore_result": True,
        "worker_send_task_events": False,
        "worker_hijack_root_logger": False,
    }


def _message_analysis_id(raw: bytes | str) -> str | None:
    """The analysis id of a Celery (protocol 2, JSON) message as kombu stores it in Redis."""
    try:
        msg = json.loads(raw)
        if isinstance(msg, list):  # the unacked hash holds [message, exchange, routing_key]
            msg = msg[0]
        body = msg.get("body")
        if isinstance(body, str) and msg.get("properties", {}).get("body_encoding") == "base64":
            body = base64.b64decode(body)
        args = json.loads(body)[0]
        return str(args[0]) if args else None
    except (ValueError, TypeError, KeyError, IndexError, AttributeError):
        return None


def redis_pending_ids(url: str, queue_name: str) -> set[str]:
    """Analysis ids in the Redis queue list and in kombu's unacked hash (delivered, not yet acknowledged).
    Raises when Redis cannot be reached (the caller then skips the pass)."""
    import redis

    client = redis.Redis.from_url(url, socket_connect_timeout=2, socket_timeout=5)
    try:
        raws: list[Any] = list(client.lrange(queue_name, 0, -1))  # type: ignore[arg-type]
        raws += list(client.hvals("unacked"))  # type: ignore[arg-type]
    finally:
        client.close()
    return {i for i in (_message_analysis_id(r) for r in raws) if i}


class CeleryQueue:
    def __init__(self, settings: Settings) -> None:
        from celery import Celery

        self.settings = settings
        self.app = Celery("ccong-api")
        self.app.conf.update(celery_config(settings))

    def enqueue(self, analysis_id: str) -> None:
        self.app.send_task(TASK_NAME, args=[analysis_id], queue=self.settings.queue_name)

    def pending_ids(self) -> set[str] | None:
        url = self.settings.broker_url or ""
        if not url.startswith(("redis://", "rediss://", "unix://")):
            return None
        return redis_pending_ids(url, self.settings.queue_name)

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
