"""Pooled PostgreSQL connections: one idle past ``PING_AFTER_IDLE_S`` is tested before use, so a connection
the server dropped (a restart, an idle timeout) is replaced instead of failing the request; one back in the
pool moments ago is handed out without the round trip, and should the server have dropped it meanwhile the
request answers 503 with Retry-After."""

from __future__ import annotations

import uuid
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import Engine, make_url, text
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


def _app_of_its_own(settings: Settings, agency_key: str) -> tuple[TestClient, str, Any]:
    """The app on a pool of its own, told apart by its connections' ``application_name``, and without its
    lifespan: no reaper, refiner or webhook sender shares that pool, so the request under test is the first
    to meet the connection dropped under it (the session's app and its background passes, on the other
    pool, are left alone). Before, the test no-oped the background passes it knew of one by one, and a pass
    added later (the reaper's ensemble days) met the dropped connection first."""
    from ccong.api.app import create_app

    name = f"ccong-pool-test-{uuid.uuid4().hex[:8]}"
    url = make_url(settings.database_url).update_query_dict({"application_name": name})
    app = create_app(settings.model_copy(update={"database_url": url.render_as_string(hide_password=False)}))
    return TestClient(app, headers={"Authorization": f"Bearer {agency_key}"}), name, app


def test_a_request_that_meets_a_dropped_connection_answers_503_and_the_next_one_works(
        api_settings: Settings, agency: tuple[str, str], monkeypatch: pytest.MonkeyPatch) -> None:
    """Within the idle limit nothing pings: a request on a connection the server has just dropped answers
    503 with Retry-After (never a 500), and the request sent again is served on a new connection."""
    monkeypatch.setattr(sessions, "PING_AFTER_IDLE_S", 3600.0)
    client, name, app = _app_of_its_own(api_settings, agency[1])
    assert client.get("/api/v1/analyses").status_code == 200  # a pooled connection, used moments ago
    killer = sessions.make_engine(api_settings.database_url)
    with killer.connect() as k:
        dropped = k.execute(text("select count(pg_terminate_backend(pid)) from pg_stat_activity "
                                 "where application_name = :name"), {"name": name}).scalar_one()
    killer.dispose()
    assert dropped >= 1
    failed = client.get("/api/v1/analyses")
    assert failed.status_code == 503, failed.text
    assert failed.headers["retry-after"] == "2" and failed.json()["errors"][0]["field"] == "database"
    assert client.get("/api/v1/analyses").status_code == 200
    app.state.engine.dispose()


def _connections_and_pings(engine: Engine) -> dict[str, int]:
    """Counts the connections the engine opens and the pings (``SELECT 1`` on the driver's own cursor,
    which SQLAlchemy's statement events do not see)."""
    from sqlalchemy import event

    seen = {"connects": 0, "pings": 0}

    class CountingCursor:
        def __init__(self, cursor: Any) -> None:
            self._cursor = cursor

        def execute(self, sql: Any, *args: Any, **kw: Any) -> Any:
            if str(sql).strip().lower() == "select 1":
                seen["pings"] += 1
            return self._cursor.execute(sql, *args, **kw)

        def __getattr__(self, name: str) -> Any:
            return getattr(self._cursor, name)

    def connected(dbapi_conn: Any, _record: Any) -> None:
        seen["connects"] += 1
        cursor = dbapi_conn.cursor
        dbapi_conn.cursor = lambda *a, **kw: CountingCursor(cursor(*a, **kw))

    event.listen(engine, "connect", connected)
    return seen


def test_a_burst_of_concurrent_requests_reuses_the_connections_it_opened(pg_url: str) -> None:
    """The API's pool holds as many connections as it runs requests at once: a second burst of 15
    concurrent sessions opens none (with the former pool of 10, 5 overflow connections were closed after
    each burst and opened again for the next: a backend fork and a login on a request's path)."""
    engine = sessions.make_engine(pg_url)
    seen = _connections_and_pings(engine)
    for _ in range(2):
        held = [engine.connect() for _ in range(15)]
        for c in held:
            c.exec_driver_sql("select pg_backend_pid()")
        for c in held:
            c.close()
    assert seen["connects"] == 15
    engine.dispose()


def test_a_connection_just_opened_is_not_pinged(pg_url: str) -> None:
    """A new connection has just logged in: its first use needs no ``SELECT 1`` (it did, before: it had no
    check-in time)."""
    engine = sessions.make_engine(pg_url)
    seen = _connections_and_pings(engine)
    with engine.connect() as c:
        c.exec_driver_sql("select pg_backend_pid()")
    assert seen == {"connects": 1, "pings": 0}
    engine.dispose()


def test_the_api_pool_size_is_a_setting(api_settings: Settings, monkeypatch: pytest.MonkeyPatch) -> None:
    from ccong.api.app import create_app

    monkeypatch.setattr(sessions, "PING_AFTER_IDLE_S", 0.0)  # the tests above dropped this database's connections
    url = api_settings.database_url
    monkeypatch.setitem(sessions._POOL_SIZES, url, sessions._POOL_SIZES.get(url, sessions.DEFAULT_POOL_SIZE))
    app = create_app(api_settings.model_copy(update={"db_pool_size": 7}))
    assert app.state.engine.pool.size() == 7
    assert sessions.get_engine(url) is app.state.engine  # the process's job store and reaper share that pool
    app.state.engine.dispose()
    with pytest.raises(ValueError, match="db_pool_size"):
        Settings(database_url=api_settings.database_url, db_pool_size=0)
