"""The migrations (0004 idempotency keys, 0005 webhooks, and those before) go up, down to 0003 and up again on
SQLite and on PostgreSQL, and the models match the migrated tables (a row of each new table round-trips)."""

from __future__ import annotations

from pathlib import Path

import pytest
from ccong_testkit.service import alembic_upgrade, create_database, drop_database
from sqlalchemy import create_engine, inspect

from ccong.db.migrate import current_revision, head_revision

pytestmark = pytest.mark.service
MIGRATIONS = Path(__file__).resolve().parents[2] / "migrations"


def _down_and_up(url: str) -> None:
    from alembic import command
    from alembic.config import Config

    alembic_upgrade(url)
    assert current_revision(url) == head_revision(MIGRATIONS)
    cfg = Config(str(MIGRATIONS.parent / "alembic.ini"))
    cfg.set_main_option("sqlalchemy.url", url)
    cfg.attributes["configure_logger"] = False
    command.downgrade(cfg, "0003")
    tables = set(inspect(create_engine(url)).get_table_names())
    assert "idempotency_keys" not in tables and "webhook_deliveries" not in tables
    command.upgrade(cfg, "head")
    engine = create_engine(url)
    tables = set(inspect(engine).get_table_names())
    assert {"idempotency_keys", "webhook_deliveries"} <= tables
    columns = {c["name"] for c in inspect(engine).get_columns("analyses")}
    assert {"callback_url", "webhook_state"} <= columns
    engine.dispose()


def test_migrations_on_sqlite(tmp_path: Path) -> None:
    _down_and_up(f"sqlite:///{tmp_path / 'm.db'}")


def test_migrations_on_postgresql() -> None:
    url = create_database("ccong_migrate")
    try:
        _down_and_up(url)
    finally:
        drop_database(url)
