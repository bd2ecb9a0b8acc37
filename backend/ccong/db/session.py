"""Engines and sessions. One engine per URL per process (the API, each worker, each pool process)."""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from functools import lru_cache
from typing import Any

from sqlalchemy import Engine, create_engine, event, inspect
from sqlalchemy.exc import DisconnectionError
from sqlalchemy.orm import Session, sessionmaker

from ccong.db.encoded import EncodedJSON, nul_path, serialize


class NulInText(ValueError):
    """Text holding a NUL character on its way into the database: PostgreSQL cannot store it (SQLite
    can), so both refuse it, naming the field."""

    def __init__(self, field: str) -> None:
        super().__init__(f"{field} contains a NUL character (\\u0000); remove it")
        self.field = field


def _refuse_nul(session: Session, _context: Any, _instances: Any) -> None:
    """before_flush: the last line of defence for text from multipart forms, file names and meta.json."""
    for obj in (*session.new, *session.dirty):
        state = inspect(obj)
        for attr in state.mapper.column_attrs:
            value = getattr(obj, attr.key, None)
            if isinstance(value, EncodedJSON):  # encoded where it was parsed, its NUL check made there
                found = None if value.nul_path is None else attr.key + value.nul_path
            else:
                found = nul_path(value, attr.key)
            if found is not None:
                raise NulInText(found)


def _sqlite_pragmas(dbapi_conn: Any, _record: Any) -> None:
    cur = dbapi_conn.cursor()
    cur.execute("PRAGMA journal_mode=WAL")  # readers do not block the job pool's writers
    cur.execute("PRAGMA busy_timeout=30000")
    cur.execute("PRAGMA foreign_keys=ON")
    cur.close()


#: connections a process keeps open (PostgreSQL): as many as the API runs sync routes at once (anyio's
#: thread limiter, 40), so that no request opens one. With 10, the load bench's API processes held 11 at
#: a time and opened and closed an overflow connection 0.66 times a second (209 in a run; a backend fork
#: and a login each, on a read's path)
DEFAULT_POOL_SIZE = 40
#: connections beyond the pool while it is exhausted, closed again on return
MAX_OVERFLOW = 10


def make_engine(url: str, pool_size: int = DEFAULT_POOL_SIZE) -> Engine:
    if url.startswith("sqlite"):
        eng = create_engine(url, connect_args={"check_same_thread": False, "timeout": 30}, json_serializer=serialize)
        event.listen(eng, "connect", _sqlite_pragmas)
        return eng
    eng = create_engine(url, pool_size=pool_size, max_overflow=MAX_OVERFLOW, json_serializer=serialize)
    event.listen(eng, "connect", _note_checkin)  # a connection just opened works: no ping on its first use
    event.listen(eng, "checkin", _note_checkin)
    event.listen(eng, "checkout", _ping_if_idle)
    return eng


#: a pooled connection unused for longer than this is tested before it is handed out
PING_AFTER_IDLE_S = 10.0


def _note_checkin(_dbapi_conn: Any, record: Any) -> None:
    if record is not None:
        record.info["checked_in_at"] = time.monotonic()


def _ping_if_idle(dbapi_conn: Any, record: Any, _proxy: Any) -> None:
    """checkout: ``pool_pre_ping`` without its round trip on every request. A connection back in the pool
    within the last ``PING_AFTER_IDLE_S`` has just worked; one idle for longer (the server may have been
    restarted or dropped it) is tested with ``SELECT 1``, and on failure the pool throws it away and opens
    another (``DisconnectionError``: SQLAlchemy's documented pessimistic check). Under load the ping was
    one of four round trips to PostgreSQL per read, each costing CPU on both sides of the loopback."""
    last = record.info.get("checked_in_at")
    if last is not None and time.monotonic() - last < PING_AFTER_IDLE_S:
        return
    try:
        cur = dbapi_conn.cursor()
        cur.execute("SELECT 1")
        cur.close()
        dbapi_conn.rollback()
    except Exception as e:  # noqa: BLE001 -- any failure means the connection is unusable
        raise DisconnectionError(f"pooled connection failed its ping: {e}") from e


#: the pool size each database URL's engine gets in this process (:func:`use_pool_size`), so that every user
#: of one URL in a process (the API's requests, its reaper and job store) shares one pool of the size set
_POOL_SIZES: dict[str, int] = {}


def use_pool_size(url: str, pool_size: int) -> None:
    """Give ``url``'s engine in this process ``pool_size`` connections (the API's ``CCONG_DB_POOL_SIZE``); call it
    before the engine is first used."""
    _POOL_SIZES[url] = pool_size


def get_engine(url: str) -> Engine:
    return _engine(url, _POOL_SIZES.get(url, DEFAULT_POOL_SIZE))


@lru_cache(maxsize=8)
def _engine(url: str, pool_size: int) -> Engine:
    return make_engine(url, pool_size)


def get_sessionmaker(url: str) -> sessionmaker[Session]:
    return _sessionmaker(get_engine(url))


@lru_cache(maxsize=8)
def _sessionmaker(engine: Engine) -> sessionmaker[Session]:
    maker = sessionmaker(bind=engine, expire_on_commit=False)
    event.listen(maker, "before_flush", _refuse_nul)
    return maker


@contextmanager
def session_scope(url: str) -> Iterator[Session]:
    """A session that commits on success and rolls back on error."""
    session = get_sessionmaker(url)()
    try:
        yield session
        session.commit()
    except BaseException:
        session.rollback()
        raise
    finally:
        session.close()
