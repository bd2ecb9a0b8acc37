"""Engines and sessions. One engine per URL per process (the API, each worker, each pool process)."""

from __future__ import annotations

import json
from collections.abc import Iterator
from contextlib import contextmanager
from functools import lru_cache
from typing import Any

from sqlalchemy import Engine, create_engine, event, inspect
from sqlalchemy.orm import Session, sessionmaker


class NulInText(ValueError):
    """Text holding a NUL character on its way into the database: PostgreSQL cannot store it (SQLite
    can), so both refuse it, naming the field."""

    def __init__(self, field: str) -> None:
        super().__init__(f"{field} contains a NUL character (\\u0000); remove it")
        self.field = field


_MAY_HOLD_TEXT = (str, dict, list, tuple)


def _nul_path(value: Any, path: str) -> str | None:
    if isinstance(value, (dict, list, tuple)):
        # the usual answer (no NUL) from one C-speed pass: JSON writes a NUL as \u0000; only a hit (or
        # that text typed literally) pays for the walk that names the path
        try:
            if "\\u0000" not in json.dumps(value, default=str):
                return None
        except (TypeError, ValueError):
            pass
    stack = [(value, path)]
    while stack:
        node, at = stack.pop()
        if isinstance(node, str):
            if "\x00" in node:
                return at
        elif isinstance(node, dict):
            for k, v in node.items():
                if isinstance(k, str) and "\x00" in k:
                    return at
                if isinstance(v, _MAY_HOLD_TEXT):
                    stack.append((v, f"{at}.{k}"))
        elif isinstance(node, (list, tuple)):
            # a scenario's series are lists of thousands of numbers: no path string is built for a number
            stack.extend((v, f"{at}[{i}]") for i, v in enumerate(node) if isinstance(v, _MAY_HOLD_TEXT))
    return None


def _refuse_nul(session: Session, _context: Any, _instances: Any) -> None:
    """before_flush: the last line of defence for text from multipart forms, file names and meta.json."""
    for obj in (*session.new, *session.dirty):
        state = inspect(obj)
        for attr in state.mapper.column_attrs:
            found = _nul_path(getattr(obj, attr.key, None), attr.key)
            if found is not None:
                raise NulInText(found)


def _sqlite_pragmas(dbapi_conn: Any, _record: Any) -> None:
    cur = dbapi_conn.cursor()
    cur.execute("PRAGMA journal_mode=WAL")  # readers do not block the job pool's writers
    cur.execute("PRAGMA busy_timeout=30000")
    cur.execute("PRAGMA foreign_keys=ON")
    cur.close()


def make_engine(url: str) -> Engine:
    if url.startswith("sqlite"):
        eng = create_engine(url, connect_args={"check_same_thread": False, "timeout": 30})
        event.listen(eng, "connect", _sqlite_pragmas)
        return eng
    return create_engine(url, pool_pre_ping=True, pool_size=10, max_overflow=20)


@lru_cache(maxsize=8)
def get_engine(url: str) -> Engine:
    return make_engine(url)


@lru_cache(maxsize=8)
def get_sessionmaker(url: str) -> sessionmaker[Session]:
    maker = sessionmaker(bind=get_engine(url), expire_on_commit=False)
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
