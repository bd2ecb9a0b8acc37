"""Settings of the web service, the workers and the embedded runner: one typed object read from the
environment (prefix ``CCONG_``, e.g. ``CCONG_DATABASE_URL``). Every field has a documented default; the
defaults give the *embedded* service: a SQLite file in the working directory, no broker (jobs run in a
local process pool), no API keys.
"""

from __future__ import annotations

import ipaddress
import math
from pathlib import Path
from typing import Annotated, Any

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

#: the repository root when ccong is installed from a checkout (editable install or the Docker image)
REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_DATABASE_URL = "sqlite:///./ccong.db"
#: the fewest heartbeats in a row a worker may miss before its job is taken from it (heartbeat_stale_s)
MISSED_BEATS = 3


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
    heartbeat_interval_s: float = Field(
        default=3.0, gt=0,
        description="a running job writes a heartbeat this often, from a thread of its own (IPOPT releases "
        "Python's lock during a solve, so a long window does not stop it)")
    heartbeat_stale_s: float = Field(
        default=15.0, gt=0,
        description="a running job whose heartbeat a reaper has seen unchanged this long (while it could read the "
        "database) lost its worker: requeued. At least 3 x heartbeat_interval_s")
    reaper_interval_s: float = Field(
        default=2.0, gt=0, description="how often the API and each worker look for jobs whose heartbeat stopped")
    gil_switch_interval_s: float = Field(
        default=0.001, gt=0, le=0.1,
        description="how long a thread of an API process may hold Python's lock while others wait for it, s "
        "(Python's default 0.005): reads are short and wait behind the long ones (an upload's encoding)")
    max_attempts: int = Field(default=3, ge=1, le=20, description="runs of one analysis before it is failed")
    visibility_timeout_s: int = Field(
        default=6 * 3600,
        ge=60,
        description="Redis visibility timeout: an unacknowledged job is redelivered after this; above the longest job",
    )
    job_soft_time_limit_s: int | None = Field(
        default=None,
        ge=10,
        description="Celery soft limit of one analysis; None = derived from max_analysis_s and max_window_cpu_s "
        "(see min_job_soft_time_limit_s). Must stay above the solver's own budget and below visibility_timeout_s",
    )
    # ---- limits ----
    max_analysis_s: float = Field(
        default=3 * 3600.0,
        gt=0,
        description="the solver's wall budget of one analysis: the default and the ceiling of options.max_total_s",
    )
    max_window_cpu_s: float = Field(
        default=600.0, gt=0, le=3600, description="ceiling of options.max_cpu_s (IPOPT CPU seconds per window)"
    )
    max_segments: int = Field(default=200, ge=1, le=400, description="most segments of a corridor")
    max_steps: int = Field(default=8640, ge=1, le=100_000, description="most steps of a scenario (8640 = 24 h at 10 s)")
    max_np: int = Field(default=200, ge=1, le=400, description="largest prediction horizon Np of an analysis, steps")
    max_nc: int = Field(default=100, ge=1, le=400, description="largest control horizon Nc of an analysis, steps")
    max_active_per_agency: int = Field(
        default=100, ge=1, description="queued + running analyses one agency may have; above: 429 with Retry-After"
    )
    retry_after_s: int = Field(default=30, ge=1, description="the Retry-After of a 429 (too many active analyses)")
    requeue_queued_s: float = Field(
        default=120.0,
        gt=0,
        description="an analysis queued this long whose message the broker (or the embedded pool) no longer "
        "holds is sent again (e.g. Redis restarted without persistence)",
    )
    db_retry_s: float = Field(
        default=60.0, ge=0, description="a job retries a write this long while the database is unreachable"
    )
    db_pool_size: int = Field(
        default=40, ge=1, le=1000,  # = ccong.db.session.DEFAULT_POOL_SIZE (this module imports no database code)
        description="PostgreSQL connections each API process keeps open (beyond them up to 10 more are opened and "
        "closed while all are in use); the default, 40, is how many requests a process runs at once. Mind the "
        "server's max_connections: API processes x this, plus 2 per worker",
    )
    local_workers: int = Field(default=1, ge=1, le=64, description="processes of the embedded job pool")
    queue_name: str = Field(default="ccong", description="Celery queue of the analyses")
    frontend_dir: Path | None = Field(
        default=None, description="dashboard files served at /; default <repo>/frontend when it exists"
    )
    migrations_dir: Path = Field(default=REPO_ROOT / "migrations", description="Alembic script directory")
    max_upload_bytes: int = Field(default=20 * 1024 * 1024, ge=1024, description="largest accepted upload")
    local_agency: str = Field(default="local", description="name of the agency used when keys are not required")
    operator_key: str | None = Field(
        default=None, min_length=16,
        description="the operator's key for the admin API (/api/v1/admin: agencies and their keys); unset = the "
        "admin API is off (403). Send it as Authorization: Bearer KEY",
    )

    webhook_allow: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description="hosts (names, as callback URLs spell them), addresses and CIDR networks that webhooks may "
        "reach although they are not globally routable, comma-separated (e.g. 127.0.0.1,hooks.internal,"
        "10.20.0.0/16); empty (the default) = only globally routable addresses. `ccong serve` says when it is set",
    )
    webhook_proxy: str | None = Field(
        default=None,
        description="send every webhook through this HTTP proxy (http://host:port); unset = direct. The "
        "environment's HTTP(S)_PROXY variables are never used for webhooks",
    )

    @field_validator("broker_url", "webhook_proxy")
    @classmethod
    def _empty_is_none(cls, v: str | None) -> str | None:
        return v or None

    @field_validator("webhook_allow", mode="before")
    @classmethod
    def _allow_list(cls, v: Any) -> list[str]:
        items = v.replace(",", " ").split() if isinstance(v, str) else [str(x).strip() for x in v or []]
        for item in items:
            try:
                ipaddress.ip_network(item.strip("[]"), strict=False)
            except ValueError:
                if not item or any(c in item for c in "/:@?#") or item.startswith(("-", ".")):
                    raise ValueError(f"CCONG_WEBHOOK_ALLOW: '{item}' is neither an address, a CIDR network nor a "
                                     "host name; give e.g. 127.0.0.1,hooks.internal,10.20.0.0/16") from None
        return [i for i in items if i]

    @property
    def min_job_soft_time_limit_s(self) -> int:
        """The solver stops an analysis at ``max_total_s`` (<= max_analysis_s) at the end of its window; a window
        runs at most one more start of ``max_cpu_s`` (<= max_window_cpu_s) after the budget passed. Twice that
        (CPU seconds are not wall seconds on a loaded host) plus a minute for the final simulation and the
        result's write is the least soft limit that never cuts a run the solver would end itself."""
        return int(math.ceil(self.max_analysis_s + 2 * self.max_window_cpu_s + 60))

    @property
    def soft_time_limit_s(self) -> int:
        """Celery's soft limit (SoftTimeLimitExceeded: the job is failed with the reason)."""
        return self.job_soft_time_limit_s if self.job_soft_time_limit_s is not None else self.min_job_soft_time_limit_s

    @property
    def hard_time_limit_s(self) -> int:
        """Celery's hard limit (the pool process is killed): a minute after the soft limit."""
        return self.soft_time_limit_s + 60

    @model_validator(mode="after")
    def _heartbeats(self) -> Settings:
        if self.heartbeat_stale_s < MISSED_BEATS * self.heartbeat_interval_s:
            raise ValueError(
                f"CCONG_HEARTBEAT_STALE_S = {self.heartbeat_stale_s:g} must be at least {MISSED_BEATS} x "
                f"CCONG_HEARTBEAT_INTERVAL_S ({MISSED_BEATS * self.heartbeat_interval_s:g} s): a job would be taken "
                "from a live worker whose heartbeat is merely late; raise the first or lower the second"
            )
        if self.reaper_interval_s > self.heartbeat_stale_s / MISSED_BEATS:
            raise ValueError(
                f"CCONG_REAPER_INTERVAL_S = {self.reaper_interval_s:g} must be at most CCONG_HEARTBEAT_STALE_S / "
                f"{MISSED_BEATS} ({self.heartbeat_stale_s / MISSED_BEATS:g} s): a reaper whose passes are half the "
                "limit apart takes itself for paused and never finds a lost worker; lower the first"
            )
        return self

    @model_validator(mode="after")
    def _time_limits(self) -> Settings:
        if self.job_soft_time_limit_s is not None and self.job_soft_time_limit_s < self.min_job_soft_time_limit_s:
            raise ValueError(
                f"CCONG_JOB_SOFT_TIME_LIMIT_S = {self.job_soft_time_limit_s} is below the solver's own budget: it "
                f"must be >= {self.min_job_soft_time_limit_s} (CCONG_MAX_ANALYSIS_S + 2 x CCONG_MAX_WINDOW_CPU_S "
                "+ 60); lower those or unset it to derive it"
            )
        if self.visibility_timeout_s <= self.hard_time_limit_s:
            raise ValueError(
                f"CCONG_VISIBILITY_TIMEOUT_S = {self.visibility_timeout_s} must exceed the hard time limit of a job "
                f"({self.hard_time_limit_s} s), or Redis redelivers running jobs; raise it or lower CCONG_MAX_ANALYSIS_S"
            )
        return self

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
