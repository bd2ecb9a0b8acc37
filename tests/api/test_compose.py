"""The production topology file: `docker compose config` accepts it (where a compose client exists)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def compose_command() -> list[str] | None:
    docker = shutil.which("docker")
    if docker and subprocess.run([docker, "compose", "version"], capture_output=True).returncode == 0:
        return [docker, "compose"]
    legacy = shutil.which("docker-compose")
    return [legacy] if legacy else None


COMPOSE = compose_command()
#: needs a compose client, not the test database or Redis; scripts/test.sh runs it where one exists
pytestmark = [pytest.mark.compose,
              pytest.mark.skipif(COMPOSE is None, reason="needs docker compose: no compose client (docker compose "
                                 "or docker-compose) on this machine")]


def test_docker_compose_config_is_valid() -> None:
    cmd = COMPOSE
    assert cmd is not None
    check = subprocess.run([*cmd, "-f", str(REPO / "docker-compose.yml"), "config", "-q"], capture_output=True,
                           text=True, cwd=REPO)
    assert check.returncode == 0, check.stderr
    services = subprocess.run([*cmd, "-f", str(REPO / "docker-compose.yml"), "config", "--services"],
                              capture_output=True, text=True, cwd=REPO)
    assert set(services.stdout.split()) == {"postgres", "redis", "api", "worker"}
    full = subprocess.run([*cmd, "-f", str(REPO / "docker-compose.yml"), "config"], capture_output=True, text=True,
                          cwd=REPO).stdout
    assert "alembic upgrade head" in full
    assert "worker.celery_app" in full and "stop_grace_period" in full
    # two API processes, and the solvers below the API in CPU weight (nice does not reach across containers)
    assert "--workers" in full and "cpu_shares: 256" in full
    assert full.count("healthcheck") >= 4
