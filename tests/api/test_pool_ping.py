"""Pooled PostgreSQL connections: one idle past ``PING_AFTER_IDLE_S`` is tested before use, so a connection
the server dropped (a restart, an idle timeout) is replaced instead of failing the request; one back in the
pool moments ago is handed out without the round trip, and should the server have dropped it meanwhile the
request answers 503 with Retry-After."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import Engine, text
from sqlalchemy.exc import OperationalError

from ccong.db import session as sessions
from ccong.settings import Settings

pytestmark = pytest.mark.service


def _pid_and_kill(pg_url: str) -> tuple[Engine, int]:
    engine = sessions.make_engine(pg_url)
    with engine.connect() as c:
        pid = int(c.execute(text("select pg_backend_pid()")).scalar_one())
    killer = sessions.make_engine(pg_url)
    with killer.connect() as k:
        assert k.execute(text("select pg_terminate_backend(:p)"), {"p": pid}).scalar_one() is True
    killer.dispose()
    return engine, pid


def test_an_idle_connection_the_server_dropped_is_replaced(pg_url: str, monkeypatch: pytest.MonkeyPatch) -> None:
    engine, pid = _pid_and_kill(pg_url)
    monkeypatch.setattr(sessions, "PING_AFTER_IDLE_S", 0.0)  # as if it had idled past the limit
    with engine.connect() as c:
        assert int(c.execute(text("select pg_backend_pid()")).scalar_one()) != pid
    engine.dispose()


def test_a_connection_used_moments_ago_is_not_pinged(pg_url: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """The other side of the trade: no ping within the limit, so the dropped connection is what the next
    statement meets (the pool then discards it and every other one opened before)."""
    engine, _ = _pid_and_kill(pg_url)
    monkeypatch.setattr(sessions, "PING_AFTER_IDLE_S", 3600.0)
    with pytest.raises(OperationalError), engine.connect() as c:
        c.execute(text("select 1"))
    with engine.connect() as c:
        assert c.execute(text("select 1")).scalar_one() == 1
    engine.dispose()


def test_a_request_that_meets_a_dropped_connection_answers_503_and_the_next_one_works(
        client: TestClient, api_settings: Settings, monkeypatch: pytest.MonkeyPatch) -> None:
    """Within the idle limit nothing pings: a request on a connection the server has just dropped answers
    503 with Retry-After (never a 500), and the request sent again is served on a new connection."""
    monkeypatch.setattr(sessions, "PING_AFTER_IDLE_S", 3600.0)
    assert client.get("/api/v1/analyses").status_code == 200  # a pooled connection, used moments ago
    killer = sessions.make_engine(api_settings.database_url)
    with killer.connect() as k:
        dropped = k.execute(text("select count(pg_terminate_backend(pid)) from pg_stat_activity "
                                 "where datname = current_database() and pid <> pg_backend_pid()")).scalar_one()
    killer.dispose()
    assert dropped >= 1
    failed = client.get("/api/v1/analyses")
    assert failed.status_code == 503, failed.text
    assert failed.headers["retry-after"] == "2" and failed.json()["errors"][0]["field"] == "database"
    assert client.get("/api/v1/analyses").status_code == 200
