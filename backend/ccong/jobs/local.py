"""The embedded runner: with no broker, the service runs the same job function (``run_job``) in a local
process pool. Jobs that were queued when the service stopped are sent again at start-up.

Stopping the service (SIGTERM, SIGINT) stops its jobs too: :meth:`LocalQueue.close` ends the pool's
processes and hands each running analysis back (``queued`` for a retry at the next start, ``cancelled``
when a cancel was requested), so no pool process outlives the server and no analysis is left ``running``
for the reaper. Pool processes ignore SIGINT (a Ctrl-C reaches the whole terminal group; the server decides),
run at a lower CPU priority than the API (solver work must not slow the answers), and end themselves
when the server process disappears without closing them (SIGKILL)."""

from __future__ import annotations

import logging
import multiprocessing
import os
import signal
import socket
import threading
import time
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from ccong.jobs import store
from ccong.jobs.priority import SOLVER_NICENESS
from ccong.jobs.runner import run_job
from ccong.settings import Settings

log = logging.getLogger("ccong.jobs.local")
#: the embedded pool shares the API's session, so it is lowered by nice alone (not its autogroup: that
#: would lower the API with it; ccong.jobs.priority)
POOL_NICENESS = SOLVER_NICENESS
#: how long a pool process may take to end after SIGTERM before it is killed
STOP_GRACE_S = 5.0
#: how long a stop waits for a pool's manager thread once its processes have ended
MANAGER_JOIN_S = 5.0


def _pool_process_init(server_pid: int, niceness: int = POOL_NICENESS) -> None:
    """In each pool process: ignore SIGINT, lower the CPU priority by ``niceness``, and exit if the server
    dies."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        if niceness:
            os.nice(niceness)
    except OSError:  # not permitted here: run at the same priority
        pass

    def watch() -> None:
        while True:
            time.sleep(1.0)
            if os.getppid() != server_pid:  # re-parented: the server is gone
                os._exit(1)

    threading.Thread(target=watch, name="ccong-parent-watch", daemon=True).start()


def stop_pool(pool: ProcessPoolExecutor, grace_s: float) -> list[Any]:
    """Cancel what has not started, end the pool's processes (SIGTERM, SIGKILL after ``grace_s``) and wait
    for the pool's manager thread: its queues hold semaphores, and a server that exits before the thread
    has released them leaves them to the resource tracker, which warns of "leaked semaphore objects".
    Returns the processes it ended."""
    processes = list((getattr(pool, "_processes", None) or {}).values())
    manager = getattr(pool, "_executor_manager_thread", None)  # shutdown(wait=False) drops the pool's reference
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in processes:
        if proc.is_alive():
            proc.terminate()
    deadline = time.monotonic() + grace_s
    for proc in processes:
        proc.join(max(0.0, deadline - time.monotonic()))
        if proc.is_alive():
            proc.kill()
            proc.join(5.0)
    if manager is not None:
        manager.join(MANAGER_JOIN_S)
    return processes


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
            max_workers=self.settings.local_workers, mp_context=multiprocessing.get_context("spawn"),
            initializer=_pool_process_init, initargs=(os.getpid(),),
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

    def drop_deliveries(self, analysis_id: str) -> int:
        """Nothing to drop: a pool process that dies takes its job with it (no broker holds a copy)."""
        return 0

    def health(self) -> dict[str, Any]:
        return {"ok": not self._closed, "kind": "embedded", "workers": self.settings.local_workers}

    def close(self) -> None:
        """Stop the pool and hand back what it ran: nothing outlives the server, nothing stays running."""
        self._closed = True
        with self._lock:  # before the pool breaks: its futures' callbacks then empty the set
            running = set(self._pending)
        processes = stop_pool(self.pool, STOP_GRACE_S)  # jobs not started stay queued in the database
        workers = {f"{socket.gethostname()}:{proc.pid}" for proc in processes}
        for analysis_id in sorted(running):
            try:
                self._hand_back(analysis_id, workers)
            except Exception:  # the database is down: the reaper of the next start finds it
                log.exception("could not hand back analysis %s at stop", analysis_id)

    def _hand_back(self, analysis_id: str, workers: set[str]) -> None:
        """A running attempt of a pool process that was just stopped: queued again (it runs at the next
        start, as an attempt of its max_attempts), or cancelled when a cancel was requested."""
        url = self.settings.database_url
        attempt = store.running_attempt(url, analysis_id)
        if attempt is None:
            return  # it ended (or never started) before the stop
        if attempt.worker not in workers:
            return  # another process's attempt: not ours to change
        status, msg = store.after_lost_attempt(attempt, "the service stopped while it ran", may_fail=False)
        if store.release_stale(url, analysis_id, attempt.token, status, msg):
            log.warning("analysis %s -> %s at stop: %s", analysis_id, status, msg)
