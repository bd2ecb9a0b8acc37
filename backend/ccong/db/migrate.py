"""Alembic from code: upgrade (embedded mode) and the start-up check (production); the database set-up that
the service runs at start and ``ccong migrate`` runs alone (:func:`prepare_database`)."""

from __future__ import annotations

from pathlib import Path

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy.orm import Session, sessionmaker

from ccong.db.repo import Agencies
from ccong.db.session import get_engine, get_sessionmaker
from ccong.settings import Settings


class NotMigrated(RuntimeError):
    """The database is not at the code's migration head."""


def alembic_config(database_url: str, migrations_dir: Path) -> Config:
    cfg = Config()
    cfg.set_main_option("script_location", str(migrations_dir))
    cfg.set_main_option("sqlalchemy.url", database_url.replace("%", "%%"))
    return cfg


def head_revision(migrations_dir: Path) -> str | None:
    return ScriptDirectory(str(migrations_dir)).get_current_head()


def current_revision(database_url: str) -> str | None:
    with get_engine(database_url).connect() as conn:
        return MigrationContext.configure(conn).get_current_revision()


def upgrade(database_url: str, migrations_dir: Path) -> None:
    command.upgrade(alembic_config(database_url, migrations_dir), "head")


def check(database_url: str, migrations_dir: Path) -> None:
    """Raise :class:`NotMigrated` with the command that migrates the database."""
    head = head_revision(migrations_dir)
    current = current_revision(database_url)
    if current != head:
        raise NotMigrated(
            f"the database is at migration {current or 'none (empty database)'} but this version of ccong needs "
            f"{head}. Migrate it first: CCONG_DATABASE_URL='{_hide_password(database_url)}' alembic upgrade head "
            "(run from the repository root, where alembic.ini is)"
        )


def _hide_password(url: str) -> str:
    from sqlalchemy.engine import make_url

    return make_url(url).render_as_string(hide_password=True)


def prepare_database(settings: Settings) -> str:
    """Migrate (embedded) or check the migration (production); return the local agency's id."""
    if settings.migrate_on_start:
        upgrade(settings.database_url, settings.migrations_dir)
    else:
        check(settings.database_url, settings.migrations_dir)
    sm: sessionmaker[Session] = get_sessionmaker(settings.database_url)
    with sm() as s:
        agency_id = Agencies(s).get_or_create(settings.local_agency).id
        s.commit()
    return agency_id
