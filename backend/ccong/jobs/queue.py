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

    def drop_deliveries(self, analysis_id: str) -> int:
        """Forget the messages of ``analysis_id`` that were delivered to a worker and not acknowledged (the
        worker died with them), so that the broker does not hand them out again; how many were dropped."""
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


#: kombu's Redis transport keeps each delivered, unacknowledged message in this hash (delivery tag ->
#: [message, exchange, routing key]) and the time of its delivery in this sorted set (delivery tag -> time);
#: a consumer moves the entries older than the visibility timeout back to the queue (``restore_visible``)
UNACKED_KEY, UNACKED_INDEX_KEY = "unacked", "unacked_index"


def _message_analysis_id(raw: bytes | str, task: str | None = None) -> str | None:
    """The analysis id of a Celery (protocol 2, JSON) message as kombu stores it in Redis; with ``task``, only
    when the message is of that task."""
    try:
        msg = json.loads(raw)
        if isinstance(msg, list):  # the unacked hash holds [message, exchange, routing_key]
            msg = msg[0]
        if task is not None and msg.get("headers", {}).get("task") != task:
            return None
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
        raws += list(client.hvals(UNACKED_KEY))  # type: ignore[arg-type]
    finally:
        client.close()
    return {i for i in (_message_analysis_id(r) for r in raws) if i}


def redis_unacked_tags(client: Any, analysis_id: str) -> list[str]:
    """The delivery tags of the unacknowledged ``ccong.run_analysis`` messages of ``analysis_id``."""
    entries: dict[bytes, bytes] = client.hgetall(UNACKED_KEY)
    return sorted(tag.decode() for tag, raw in entries.items() if _message_analysis_id(raw, TASK_NAME) == analysis_id)


def redis_drop_deliveries(url: str, analysis_id: str) -> int:
    """Remove the unacknowledged messages of ``analysis_id`` from kombu's unacked hash and its index, as kombu's
    own acknowledgement does (``QoS._remove_from_indices``); how many. Only for a job whose attempt was lost:
    the worker that held them is dead, and the job is sent again or ended, so a redelivery after the
    visibility timeout would be a second copy (harmless, since a claim runs only a queued job, but Redis would
    keep it for hours). Were that worker alive after all, its acknowledgement finds nothing to remove."""
    import redis

    client = redis.Redis.from_url(url, socket_connect_timeout=2, socket_timeout=5)
    try:
        tags = redis_unacked_tags(client, analysis_id)
        if tags:
            pipe = client.pipeline()  # MULTI/EXEC: the hash and its index change together
            pipe.zrem(UNACKED_INDEX_KEY, *tags)
            pipe.hdel(UNACKED_KEY, *tags)
            pipe.execute()
    finally:
        client.close()
    return len(tags)


def _is_redis(url: str | None) -> bool:
    return bool(url) and str(url).startswith(("redis://", "rediss://", "unix://"))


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
        if not _is_redis(url):
            return None
        return redis_pending_ids(url, self.settings.queue_name)

    def drop_deliveries(self, analysis_id: str) -> int:
        """On Redis, :func:`redis_drop_deliveries`. Other brokers (AMQP) return a dead consumer's messages
        to the queue when its connection drops, and the claim of that copy finds nothing to do."""
        url = self.settings.broker_url or ""
        return redis_drop_deliveries(url, analysis_id) if _is_redis(url) else 0

    def health(self) -> dict[str, Any]:
        url = self.settings.broker_url or ""
        try:
            if _is_redis(url):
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
