"""Stopping ``ccong serve`` (embedded: SQLite + its own process pool) with SIGTERM or SIGINT, sent to the
server process alone as a service manager does: the server exits, no process of its pool outlives it, and
the analysis it was running is handed back (queued for the next start), never left running for the reaper.
A real server process, a real solver job."""

from __future__ import annotations

import signal
import time
from pathlib import Path

import httpx
import pytest
from ccong_testkit.service import alive, children, service_env, start_server, wait_for
from sqlalchemy import create_engine, text

pytestmark = pytest.mark.service


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_stop_ends_the_pool_and_hands_the_running_analysis_back(tmp_path: Path, sig: signal.Signals) -> None:
    db = f"sqlite:///{tmp_path / 'ccong.db'}"
    env = service_env(db, None, "unused", CCONG_HEARTBEAT_STALE_S="3600")  # the reaper must not be what fixes it
    server, base = start_server(env, tmp_path, cwd=tmp_path)
    try:
        # a short analysis and its figure first: the worker stored the metric figures with the result; one
        # in US units is built on request in a process of its own, which must end with the server too
        short = httpx.post(f"{base}/api/v1/analyses", json={"builtin": "synthetic-bottleneck", "steps": 20,
                                                             "options": {"np": 10, "nc": 5}}, timeout=30).json()["id"]
        wait_for(lambda: httpx.get(f"{base}/api/v1/analyses/{short}", timeout=30).json()["status"] == "succeeded",
                 120, "the short analysis to succeed")
        before = children(server.p.pid)
        assert httpx.get(f"{base}/api/v1/analyses/{short}/figures/time-space?units=us", timeout=60).status_code == 200
        assert children(server.p.pid) - before, "the figure was built in a process of its own"
        body = {"builtin": "synthetic-bottleneck", "steps": 720, "options": {"np": 40, "nc": 5}}
        aid = httpx.post(f"{base}/api/v1/analyses", json=body, timeout=30).json()["id"]

        def running() -> bool:
            a = httpx.get(f"{base}/api/v1/analyses/{aid}", timeout=30).json()
            assert a["status"] in ("queued", "running"), a
            return a["status"] == "running"

        wait_for(running, 120, "the analysis to start")
        pool = children(server.p.pid)
        assert pool, "the embedded pool has a process"
        started = time.monotonic()
        server.p.send_signal(sig)  # the server alone, not its process group
        server.p.wait(timeout=60)
        print(f"{sig.name}: server exited ({server.p.returncode}) {time.monotonic() - started:.1f} s after the signal")
        wait_for(lambda: not any(alive(p) for p in pool), 10, "the pool processes to end")
    finally:
        server.stop()
    with create_engine(db).connect() as conn:
        status, error = conn.execute(text("SELECT status, error FROM analyses WHERE id = :id"), {"id": aid}).one()
    assert status == "queued", (status, error)
    assert "service stopped" in error, error
    log = server.log()
    assert "Traceback" not in log, log
    # the pools' queues were released before the server exited (their semaphores were not left to the tracker)
    assert "leaked semaphore" not in log, log
