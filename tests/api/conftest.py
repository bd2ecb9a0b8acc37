"""API tests: the app in-process (TestClient) on a real PostgreSQL database and a real Redis broker.
Each test gets its own agency and API key, so tests are isolated the way tenants are."""

from __future__ import annotations

import uuid
from collections.abc import Iterator

import pytest
from ccong_testkit.egress import Guard, numeric_only
from fastapi.testclient import TestClient

from ccong.api.app import create_app
from ccong.db.repo import Agencies
from ccong.db.session import session_scope
from ccong.settings import Settings


@pytest.fixture(scope="session")
def api_settings(pg_url: str, redis_url: str) -> Settings:
    return Settings(
        database_url=pg_url,
        broker_url=redis_url,
        # the tests claim attempts by hand and reap them with reap(url, 0.0, ...): the app's own reaper must not
        # take those silent attempts meanwhile
        heartbeat_stale_s=3600.0,
        require_keys=True,
        queue_name=f"ccong-api-{uuid.uuid4().hex[:8]}",
        heartbeat_interval_s=1.0,
        webhook_allow=["127.0.0.1"],  # the tests' receivers; tests/api/test_webhook_egress.py turns it off
    )


@pytest.fixture(scope="session")
def app(api_settings: Settings) -> Iterator[object]:
    application = create_app(api_settings)
    # no DNS from the tests: a generated callback_url's name does not resolve (numeric hosts do)
    application.state.egress.resolver = numeric_only
    with TestClient(application):  # runs the lifespan: queue + reaper + webhook sender
        transport = application.state.webhooks.dispatcher.transport
        transport.inner = Guard(transport.inner)  # whatever a test submits, webhooks reach 127.0.0.1 only
        yield application


def new_agency_key(settings: Settings) -> tuple[str, str]:
    with session_scope(settings.database_url) as s:
        agency, key = Agencies(s).create(f"agency-{uuid.uuid4().hex[:10]}")
        return agency.id, key


@pytest.fixture()
def agency(api_settings: Settings) -> tuple[str, str]:
    return new_agency_key(api_settings)


@pytest.fixture()
def client(app: object, agency: tuple[str, str]) -> TestClient:
    return TestClient(app, headers={"Authorization": f"Bearer {agency[1]}"})  # type: ignore[arg-type]


@pytest.fixture()
def other_client(app: object, api_settings: Settings) -> TestClient:
    _, key = new_agency_key(api_settings)
    return TestClient(app, headers={"Authorization": f"Bearer {key}"})  # type: ignore[arg-type]


@pytest.fixture()
def anonymous(app: object) -> TestClient:
    return TestClient(app)  # type: ignore[arg-type]
