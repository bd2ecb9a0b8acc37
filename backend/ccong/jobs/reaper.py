"""Finds analyses left ``running`` by a worker that died (a heartbeat that stopped moving for
``heartbeat_stale_s``) and requeues them, or fails them with that reason once ``max_attempts`` runs were
spent; and (the reconciler) resends analyses left ``queued`` whose message the broker no longer holds
(Redis restarted without persistence, a message acknowledged by a task that crashed before its claim, the
embedded pool broke); and ends the study days whose ensemble members have all ended
(``ccong.jobs.ensemble_day``). Safe to run in several processes at once: each change is a compare-and-set."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from datetime import datetime

from ccong.db.models import AnalysisStatus
from ccong.jobs import ensemble_day, store
from ccong.jobs.queue import JobQueue
from ccong.settings import Settings

log = logging.getLogger("ccong.jobs.reaper")


class HeartbeatWatch:
    """The heartbeats one reaper has seen, timed by its own monotonic clock: an attempt is stale once its
    heartbeat has not moved for ``stale_s`` seconds of this reaper's passes. The heartbeat is never compared
    with this host's clock, so a worker host whose clock runs behind is not taken for dead. The watch starts
    again after a pass that could not read the database (:meth:`restart`: during an outage no worker can write
    its heartbeat), and when a pass comes more than half the limit after the one before (the reaper itself was
    paused or starved, a suspended VM say, and may run again before the workers' heartbeat threads do)."""

    def __init__(self) -> None:
        self._seen: dict[tuple[str, str | None], tuple[datetime | None, float]] = {}
        self._last_pass: float | None = None

    def stale(self, running: list[store.RunningAttempt], stale_s: float,
              now: float | None = None) -> list[tuple[store.RunningAttempt, float]]:
        """The attempts of ``running`` whose heartbeat has not moved for ``stale_s``, each with for how long;
        remembers the others' heartbeats (and forgets the attempts that are no longer running)."""
        now = time.monotonic() if now is None else now
        if self._last_pass is not None and now - self._last_pass > stale_s / 2:
            self._seen.clear()
        self._last_pass = now
        seen: dict[tuple[str, str | None], tuple[datetime | None, float]] = {}
        out = []
        for r in running:
            key = (r.analysis_id, r.token)
            before = self._seen.get(key)
            since = before[1] if before is not None and before[0] == r.heartbeat_at else now
            seen[key] = (r.heartbeat_at, since)
            if now - since >= stale_s:
                out.append((r, now - since))
        self._seen = seen
        return out

    def restart(self) -> None:
        self._seen.clear()
        self._last_pass = None


def reap(database_url: str, stale_s: float, requeue: Callable[[str], None],
         drop_deliveries: Callable[[str], int] | None = None,
         watch: HeartbeatWatch | None = None) -> list[tuple[str, str]]:
    """One pass; returns (analysis id, new status) for every analysis it changed. With a fresh ``watch`` (the
    default) only ``stale_s = 0`` finds anything: a reaper keeps its watch across passes. ``drop_deliveries``
    removes the lost attempt's message from the broker (``JobQueue.drop_deliveries``) before it is sent again."""
    watch = watch if watch is not None else HeartbeatWatch()
    changed: list[tuple[str, str]] = []
    for r, silent_s in watch.stale(store.running_attempts(database_url), stale_s):
        beat = r.heartbeat_at.isoformat() if r.heartbeat_at else "never"
        why = (f"its worker stopped sending heartbeats (last at {beat}, none for {silent_s:.0f} s; "
               f"limit {stale_s:g} s)")
        status, msg = store.after_lost_attempt(r, why)
        if not store.release_stale(database_url, r.analysis_id, r.token, status, msg):
            continue
        log.warning("analysis %s -> %s: %s", r.analysis_id, status, msg)
        changed.append((r.analysis_id, status))
        if drop_deliveries is not None:
            # the lost attempt's message, still delivered to the dead worker: Redis would hand it out again
            # after the visibility timeout (hours later), a second copy of the one sent below
            try:
                dropped = drop_deliveries(r.analysis_id)
                if dropped:
                    log.info("analysis %s: %d delivery of the lost attempt dropped from the broker", r.analysis_id,
                             dropped)
            except Exception:
                log.exception("could not drop the lost delivery of %s; Redis redelivers it after its visibility "
                              "timeout, and its claim then finds nothing to do", r.analysis_id)
        if status == AnalysisStatus.QUEUED:
            try:
                requeue(r.analysis_id)
            except Exception:
                log.exception("could not requeue %s; the reconciler resends it", r.analysis_id)
    return changed


def reconcile(
    database_url: str, older_than_s: float, pending: Callable[[], set[str] | None], requeue: Callable[[str], None]
) -> list[str]:
    """One pass: resend every analysis queued for more than ``older_than_s`` whose message ``pending()``
    (the ids the broker or the pool still holds; None = cannot tell, resend) does not hold. Returns the
    resent ids. A resent duplicate is harmless: a job runs only from ``queued`` (compare-and-set claim)."""
    candidates = store.queued_before(database_url, older_than_s)
    if not candidates:
        return []
    held = pending()
    resent: list[str] = []
    for analysis_id in candidates:
        if held is not None and analysis_id in held:
            continue
        if store.mark_resent(database_url, analysis_id, older_than_s):
            try:
                requeue(analysis_id)
            except Exception:
                log.exception("could not resend %s; the next pass will try again", analysis_id)
                continue
            log.warning("analysis %s was queued for over %g s but its message was lost; resent", analysis_id,
                        older_than_s)
            resent.append(analysis_id)
    return resent


class ReaperThread(threading.Thread):
    """Runs :func:`reap` every ``interval_s`` (and, given ``pending`` and ``requeue_queued_s``, :func:`reconcile`
    every ``requeue_queued_s / 4``, at least ``interval_s``: it reads the whole queue) until stopped."""

    def __init__(self, database_url: str, stale_s: float, interval_s: float, requeue: Callable[[str], None],
                 pending: Callable[[], set[str] | None] | None = None, requeue_queued_s: float | None = None,
                 drop_deliveries: Callable[[str], int] | None = None) -> None:
        super().__init__(daemon=True, name="ccong-reaper")
        self.database_url, self.stale_s, self.interval_s = database_url, stale_s, interval_s
        self.requeue, self.pending, self.requeue_queued_s = requeue, pending, requeue_queued_s
        self.drop_deliveries = drop_deliveries
        self.watch = HeartbeatWatch()
        self.stop_event = threading.Event()

    @classmethod
    def from_settings(cls, settings: Settings, queue: JobQueue) -> ReaperThread:
        """The reaper of the service and of each Celery worker: it sends lost jobs again through ``queue``."""
        return cls(settings.database_url, settings.heartbeat_stale_s, settings.reaper_interval_s, queue.enqueue,
                   pending=queue.pending_ids, requeue_queued_s=settings.requeue_queued_s,
                   drop_deliveries=queue.drop_deliveries)

    def run(self) -> None:
        reconciled = -float("inf")
        while True:
            try:
                reap(self.database_url, self.stale_s, self.requeue, self.drop_deliveries, self.watch)
            except Exception:
                self.watch.restart()  # the workers could not write either: their silence proves nothing
                log.exception("reaper pass failed")
            try:  # a study day whose last ensemble member was ended by this pass, a claim or a cancel
                ensemble_day.finish_ready_days(self.database_url)
            except Exception:
                log.exception("ending the study days whose ensemble members have all ended failed")
            if (self.pending is not None and self.requeue_queued_s
                    and time.monotonic() - reconciled >= max(self.interval_s, self.requeue_queued_s / 4)):
                reconciled = time.monotonic()
                try:
                    reconcile(self.database_url, self.requeue_queued_s, self.pending, self.requeue)
                except Exception:
                    log.exception("reconciler pass failed")
            if self.stop_event.wait(self.interval_s):
                return

    def stop(self) -> None:
        self.stop_event.set()
