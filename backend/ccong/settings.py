"""Settings of the web service, the workers and the embedded runner: one typed object read from the
environment (prefix ``CCONG_``, e.g. ``CCONG_DATABASE_URL``). Every field has a documented default; the
defaults give the *embedded* service: a SQLite file in the working directory, no broker (jobs run in a
local process pool), no API keys.
"""

from __future__ import annotations

from pathlib import Path

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

#: the repository root when ccong is installed from a checkout (editable install or the Docker image)
REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_DATABASE_URL = "sqlite:///./ccong.db"


class Settings(BaseSettings):
    """Service settings. ``Settings()`` reads ``CCONG_*`` environment variables (and ``.env`` if present)."""

    model_config = SettingsConfigDict(env_prefix="CCONG_", env_file=".env", extra="ignore")

    database_url: str = Field(
        default=DEFAULT_DATABASE_URL,
        description="SQLAlchemy URL. PostgreSQL in production (postgresql+psycopg://user@host/db); "
        "the default is a SQLite file ./ccong.db in the working directory",
    )
    broker_url: str | None = Field(
        default=None,
        description="Celery broker (redis://host:6379/0). None = embedded: jobs run in a local process pool",
    )
    require_keys: bool = Field(
        default=False, description="every request outside /healthz needs 'Authorization: Bearer KEY'"
    )
    auto_migrate: bool | None = Field(
        default=None,
        description="apply Alembic migrations at start-up; None = only in embedded mode (no broker). "
        "Otherwise the service refuses to start on an unmigrated database and prints the command",
    )
    heartbeat_interval_s: float = Field(default=10.0, gt=0, description="a running job writes a heartbeat this often")
    heartbeat_stale_s: float = Field(
        default=120.0, gt=0, description="a running job whose heartbeat is older than this lost its worker"
    )
    reaper_interval_s: float = Field(default=30.0, gt=0, description="how often the API looks for stale jobs")
    max_attempts: int = Field(default=3, ge=1, le=20, description="runs of one analysis before it is failed")
    visibility_timeout_s: int = Field(
        default=6 * 3600,
        ge=60,
        description="Redis visibility timeout: an unacknowledged job is redelivered after this; above the longest job",
    )
    job_soft_time_limit_s: int = Field(
        default=4 * 3600, ge=10, description="Celery soft limit of one analysis (below visibility_timeout_s)"
    )
    local_workers: int = Field(default=1, ge=1, le=64, description="processes of the embedded job pool")
    queue_name: str = Field(default="ccong", description="Celery queue of the analyses")
    frontend_dir: Path | None = Field(
        default=None, description="dashboard files served at /; default <repo>/frontend when it exists"
    )
    migrations_dir: Path = Field(default=REPO_ROOT / "migrations", description="Alembic script directory")
    max_upload_bytes: int = Field(default=20 * 1024 * 1024, ge=1024, description="largest accepted upload")
    local_agency: str = Field(default="local", description="name of the agency used when keys are not required")

    @field_validator("broker_url")
    @classmethod
    def _empty_is_none(cls, v: str | None) -> str | None:
        return v or None

    @property
    def embedded(self) -> bool:
        """No broker: the service runs the jobs itself."""
        return self.broker_url is None

    @property
    def migrate_on_start(self) -> bool:
        return self.embedded if self.auto_migrate is None else self.auto_migrate

    @property
    def static_dir(self) -> Path | None:
        d = self.frontend_dir if self.frontend_dir is not None else REPO_ROOT / "frontend"
        return d if d.is_dir() else None

    @property
    def is_sqlite(self) -> bool:
        return self.database_url.startswith("sqlite")


def get_settings() -> Settings:
    return Settings()
