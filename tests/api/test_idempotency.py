"""Idempotency-Key on real PostgreSQL: a retried POST returns the first answer and creates nothing twice, in
sequence and in parallel; another body with the same key is refused; a refused request frees its key; keys are
per agency."""

from __future__ import annotations

import json
import uuid
from concurrent.futures import ThreadPoolExecutor

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select
from test_resources import corridor_body

from ccong.db.models import Analysis, Corridor
from ccong.db.session import session_scope
from ccong.settings import Settings

pytestmark = pytest.mark.service
BODY = {"builtin": "synthetic-bottleneck", "steps": 20, "options": {"np": 10, "nc": 5}}


def count(settings: Settings, model: type, agency_id: str) -> int:
    with session_scope(settings.database_url) as s:
        return int(s.scalar(select(func.count()).select_from(model).where(model.agency_id == agency_id)) or 0)


def test_a_retried_submission_returns_the_first_answer(client: TestClient, other_client: TestClient,
                                                        agency: tuple[str, str], api_settings: Settings) -> None:
    key = {"Idempotency-Key": str(uuid.uuid4())}
    first = client.post("/api/v1/analyses", json=BODY, headers=key)
    again = client.post("/api/v1/analyses", json=BODY, headers=key)
    assert first.status_code == again.status_code == 202
    assert again.json() == first.json() and again.headers["idempotent-replayed"] == "true"
    assert again.headers["location"] == first.headers["location"]
    assert count(api_settings, Analysis, agency[0]) == 1
    # another body with the same key is refused, naming the header
    r = client.post("/api/v1/analyses", json=BODY | {"label": "other"}, headers=key)
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "Idempotency-Key", r.text
    # keys are per agency
    assert other_client.post("/api/v1/analyses", json=BODY, headers=key).status_code == 202
    # a refused request frees its key
    bad = {"Idempotency-Key": str(uuid.uuid4())}
    assert client.post("/api/v1/analyses", json=BODY | {"steps": 0}, headers=bad).status_code == 422
    assert client.post("/api/v1/analyses", json=BODY, headers=bad).status_code == 202
    assert client.post("/api/v1/analyses", json=BODY, headers={"Idempotency-Key": "has space"}).status_code == 422


def test_parallel_retries_create_one_corridor(client: TestClient, agency: tuple[str, str],
                                              api_settings: Settings) -> None:
    key = {"Idempotency-Key": str(uuid.uuid4())}
    with ThreadPoolExecutor(8) as pool:
        answers = list(pool.map(lambda _: client.post("/api/v1/corridors", json=corridor_body(), headers=key),
                                range(8)))
    codes = [r.status_code for r in answers]
    assert set(codes) <= {201, 409}, [(r.status_code, r.text[:200]) for r in answers]
    ids = {r.json()["id"] for r in answers if r.status_code == 201}
    assert len(ids) == 1, ids
    for r in answers:
        if r.status_code == 409:
            assert r.headers["retry-after"] == "1"
    assert count(api_settings, Corridor, agency[0]) == 1


def test_the_same_request_in_other_bytes_is_the_same_request(client: TestClient, agency: tuple[str, str],
                                                             api_settings: Settings) -> None:
    """The fingerprint is the parsed request: the same JSON with its keys in another order and other
    whitespace is replayed (it answered 422), as is a multipart upload sent again (the client draws a new
    boundary each time); a changed value is still another request."""
    key = {"Idempotency-Key": str(uuid.uuid4())}
    body = corridor_body("reordered")
    first = client.post("/api/v1/corridors", json=body, headers=key)
    assert first.status_code == 201, first.text
    reordered = json.dumps(dict(reversed(list(body.items()))), indent=2).encode()
    again = client.post("/api/v1/corridors", content=reordered, headers=key | {"content-type": "application/json"})
    assert again.status_code == 201 and again.headers["idempotent-replayed"] == "true", again.text
    assert again.json()["id"] == first.json()["id"]
    changed = client.post("/api/v1/corridors", json=body | {"name": "another"}, headers=key)
    assert changed.status_code == 422 and changed.json()["errors"][0]["field"] == "Idempotency-Key"

    key = {"Idempotency-Key": str(uuid.uuid4())}
    files = {"file": ("corridor.json", json.dumps(body).encode(), "application/json")}
    uploads = [client.post("/api/v1/corridors", files=files, headers=key) for _ in range(2)]
    assert [r.status_code for r in uploads] == [201, 201], [r.text for r in uploads]
    assert uploads[1].headers["idempotent-replayed"] == "true" and uploads[1].json() == uploads[0].json()
    assert count(api_settings, Corridor, agency[0]) == 2
