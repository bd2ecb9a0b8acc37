"""A Redis server and a PostgreSQL cluster owned by one test, to restart mid-job."""

from __future__ import annotations

import glob
import os
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Any

import psycopg
import redis
from service_fixtures import Proc, free_port, wait_for
from sqlalchemy import func, select

from ccong.db.models import Analysis, AnalysisResultRow
from ccong.db.session import get_engine, session_scope


class OwnRedis:
    """``redis-server`` without persistence: a restart loses every queued message."""

    def __init__(self, log_dir: Path) -> None:
        self.port = free_port()
        self.log_dir = log_dir
        self.url = f"redis://127.0.0.1:{self.port}/0"
        self.runs = 0
        self.proc: Proc | None = None
        self.start()

    def start(self) -> None:
        self.runs += 1
        self.proc = Proc(["redis-server", "--port", str(self.port), "--bind", "127.0.0.1", "--save", "",
                          "--appendonly", "no", "--daemonize", "no"], dict(os.environ),
                         self.log_dir / f"redis-{self.runs}.log")
        wait_for(self.ping, 30, "redis-server to answer")

    def ping(self) -> bool:
        try:
            return bool(redis.Redis.from_url(self.url, socket_connect_timeout=1).ping())
        except redis.RedisError:
            return False

    def restart(self) -> None:
        assert self.proc is not None
        self.proc.kill()
        self.start()

    def llen(self, key: str) -> int:
        return int(redis.Redis.from_url(self.url).llen(key))  # type: ignore[arg-type]

    def stop(self) -> None:
        if self.proc is not None:
            self.proc.stop()


def _pg_bin(name: str) -> str:
    found = sorted(glob.glob(f"/usr/lib/postgresql/*/bin/{name}"))
    if not found:
        raise RuntimeError(f"{name} not found under /usr/lib/postgresql/*/bin")
    return found[-1]


class OwnPostgres:
    """A throwaway PostgreSQL cluster (initdb into a temporary directory, trust auth) on a free port,
    run as the ``postgres`` user when the tests run as root."""

    def __init__(self) -> None:
        self.dir = Path(tempfile.mkdtemp(prefix="ccong-pg-"))
        self.data = self.dir / "data"
        self.port = free_port()
        self.log = self.dir / "postgres.log"
        as_root = os.geteuid() == 0
        self.prefix = ["runuser", "-u", "postgres", "--"] if as_root else []
        if as_root:
            shutil.chown(self.dir, "postgres", "postgres")
        self._run(_pg_bin("initdb"), "-D", str(self.data), "-A", "trust", "-U", "postgres", "--no-sync")
        self.start()
        with psycopg.connect(self.libpq("postgres"), autocommit=True) as conn:
            conn.execute('CREATE DATABASE "ccong"')
        self.url = f"postgresql+psycopg://postgres@127.0.0.1:{self.port}/ccong"

    def _run(self, *args: str) -> None:
        subprocess.run([*self.prefix, *args], check=True, capture_output=True, timeout=120)

    def libpq(self, db: str) -> str:
        return f"postgresql://postgres@127.0.0.1:{self.port}/{db}"

    def start(self) -> None:
        self._run(_pg_bin("pg_ctl"), "-D", str(self.data), "-l", str(self.log), "-w", "-t", "60", "-o",
                  f"-p {self.port} -k {self.dir} -c listen_addresses=127.0.0.1 -c fsync=off", "start")

    def stop(self) -> None:
        self._run(_pg_bin("pg_ctl"), "-D", str(self.data), "-m", "fast", "-w", "-t", "60", "stop")

    def destroy(self) -> None:
        get_engine(self.url).dispose()
        try:
            self.stop()
        except subprocess.CalledProcessError:
            pass
        shutil.rmtree(self.dir, ignore_errors=True)


def final_states(url: str, ids: list[str]) -> dict[str, dict[str, Any]]:
    """Per analysis: its status, error, attempts and how many result rows it has."""
    out = {}
    with session_scope(url) as s:
        for aid in ids:
            a = s.get(Analysis, aid)
            assert a is not None
            n = s.scalar(select(func.count()).select_from(AnalysisResultRow).where(AnalysisResultRow.analysis_id == aid))
            out[aid] = {"status": a.status, "error": a.error, "attempts": a.attempts, "results": int(n or 0)}
    return out


def assert_nothing_lost(states: dict[str, dict[str, Any]]) -> None:
    for aid, st in states.items():
        assert st["status"] in ("succeeded", "failed"), (aid, st)
        assert st["results"] == (1 if st["status"] == "succeeded" else 0), (aid, st)
        if st["status"] == "failed":
            assert st["error"], (aid, st)
