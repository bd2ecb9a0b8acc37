"""The embedded runner: with no broker, the service runs the same job function (``run_job``) in a local
process pool. Jobs that were queued when the service stopped are sent again at start-up; jobs that were
running are found by the reaper (stale heartbeat) and requeued."""

from __future__ import annotations

import logging
import multiprocessing
import threading
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from ccong.jobs.runner import run_job
from ccong.settings import Settings

log = logging.getLogger("ccong.jobs.local")


class LocalQueue:
    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self.pool = self._new_pool()
        self._closed = False
        self._pending: set[str] = set()
        self._lock = threading.Lock()

    def _new_pool(self) -> ProcessPoolExecutor:
        # spawn: a fresh interpreter, never a fork of the server's threads and connections
        return ProcessPoolExecutor(
            max_workers=self.settings.local_workers, mp_context=multiprocessing.get_context("spawn")
        )

    def enqueue(self, analysis_id: str) -> None:
        args = (analysis_id, self.settings.database_url, self.settings.heartbeat_interval_s, self.settings.db_retry_s)
        try:
            fut = self.pool.submit(run_job, *args)
        except BrokenProcessPool:  # a pool process died (killed, out of memory): start a new pool
            log.warning("the embedded job pool broke; starting a new one")
            self.pool = self._new_pool()
            fut = self.pool.submit(run_job, *args)

        with self._lock:
            self._pending.add(analysis_id)

        def done(f: Future[str]) -> None:
            with self._lock:
                self._pending.discard(analysis_id)
            self._done(analysis_id, f)

        fut.add_done_callback(done)

    @staticmethod
    def _done(analysis_id: str, fut: Future[str]) -> None:
        if fut.cancelled():
            return
        exc = fut.exception()
        if exc is not None:  # run_job records engine errors itself; this is a crash of the pool process
            log.error("embedded job %s crashed: %r (the reaper will requeue it)", analysis_id, exc)
        else:
            log.info("embedded job %s: %s", analysis_id, fut.result())

    def pending_ids(self) -> set[str] | None:
        with self._lock:
            return set(self._pending)

    def health(self) -> dict[str, Any]:
        return {"ok": not self._closed, "kind": "embedded", "workers": self.settings.local_workers}

    def close(self) -> None:
        self._closed = True
        self.pool.shutdown(wait=False, cancel_futures=True)
