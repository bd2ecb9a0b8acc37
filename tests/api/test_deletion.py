"""DELETE and the cancel of a whole sweep on real PostgreSQL: tenant-scoped (another agency's id is 404 and
deletes nothing), dependents removed with their parent, running analyses cancelled first (409 with Retry-After
until they stop), an analysis of a sweep deleted only with its sweep; lists are {items, total, limit, offset}."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select, update
from test_resources import corridor_body, series_body

from ccong.db.models import Analysis, AnalysisFigureRow, AnalysisResultRow, ScenarioRow
from ccong.db.session import session_scope
from ccong.jobs.runner import run_job
from ccong.settings import Settings

pytestmark = pytest.mark.service
SHORT = {"np": 10, "nc": 5}


def rows(settings: Settings, model: type, agency_id: str) -> int:
    with session_scope(settings.database_url) as s:
        return int(s.scalar(select(func.count()).select_from(model).where(model.agency_id == agency_id)) or 0)


def test_delete_a_corridor_with_its_scenarios_analyses_and_results(
        client: TestClient, other_client: TestClient, agency: tuple[str, str], api_settings: Settings) -> None:
    corridor = client.post("/api/v1/corridors", json=corridor_body()).json()
    sc = client.post(f"/api/v1/corridors/{corridor['id']}/scenarios", json=series_body(20)).json()
    aid = client.post("/api/v1/analyses", json={"scenario_id": sc["id"], "options": SHORT}).json()["id"]
    assert run_job(aid, api_settings.database_url, 1.0) == "succeeded"
    assert rows(api_settings, AnalysisFigureRow, agency[0]) == 4  # the worker's figures, removed with it below
    queued = client.post("/api/v1/analyses", json={"scenario_id": sc["id"], "options": SHORT}).json()["id"]
    # another agency cannot delete it
    for path in (f"/api/v1/corridors/{corridor['id']}", f"/api/v1/scenarios/{sc['id']}", f"/api/v1/analyses/{aid}"):
        assert other_client.delete(path).status_code == 404, path
    assert client.get(f"/api/v1/analyses/{aid}").status_code == 200
    # a queued analysis is cancelled and removed with the corridor
    assert client.delete(f"/api/v1/corridors/{corridor['id']}").status_code == 204
    for path in (f"/api/v1/corridors/{corridor['id']}", f"/api/v1/scenarios/{sc['id']}", f"/api/v1/analyses/{aid}",
                 f"/api/v1/analyses/{queued}"):
        assert client.get(path).status_code == 404, path
    assert rows(api_settings, AnalysisResultRow, agency[0]) == 0
    assert rows(api_settings, AnalysisFigureRow, agency[0]) == 0
    assert client.delete(f"/api/v1/corridors/{corridor['id']}").status_code == 404


def test_a_running_analysis_is_cancelled_before_it_is_deleted(
        client: TestClient, api_settings: Settings) -> None:
    aid = client.post("/api/v1/analyses", json={"builtin": "synthetic-bottleneck", "steps": 20,
                                                "options": SHORT}).json()["id"]
    with session_scope(api_settings.database_url) as s:  # as a worker's claim leaves it
        s.execute(update(Analysis).where(Analysis.id == aid).values(status="running", run_token="t"))
    r = client.delete(f"/api/v1/analyses/{aid}")
    assert r.status_code == 409 and r.headers["retry-after"] and r.json()["errors"][0]["field"] == "analysis_id"
    a = client.get(f"/api/v1/analyses/{aid}").json()
    assert a["status"] == "running" and a["cancel_requested"] is True
    with session_scope(api_settings.database_url) as s:  # the worker stops at its next window
        s.execute(update(Analysis).where(Analysis.id == aid).values(status="cancelled"))
    assert client.delete(f"/api/v1/analyses/{aid}").status_code == 204
    assert client.get(f"/api/v1/analyses/{aid}").status_code == 404


def test_cancel_and_delete_a_whole_sweep(client: TestClient, agency: tuple[str, str],
                                         api_settings: Settings) -> None:
    sweep = client.post("/api/v1/sweeps", json={"builtin": "synthetic-bottleneck", "steps": 20,
                                                "values": [5000, 5200, 5400], "options": SHORT}).json()
    first = sweep["analyses"][0]
    r = client.delete(f"/api/v1/analyses/{first}")
    assert r.status_code == 409 and sweep["id"] in r.json()["message"]
    cancelled = client.post(f"/api/v1/sweeps/{sweep['id']}/cancel")
    assert cancelled.status_code == 200, cancelled.text
    assert cancelled.json()["counts"] == {"cancelled": 3} and cancelled.json()["status"] == "cancelled"
    again = client.post(f"/api/v1/sweeps/{sweep['id']}/cancel")
    assert again.status_code == 409 and again.json()["errors"][0]["field"] == "sweep_id"
    page = client.get("/api/v1/analyses", params={"sweep_id": sweep["id"], "limit": 2}).json()
    assert page["total"] == 3 and len(page["items"]) == 2 and page["limit"] == 2 and page["offset"] == 0
    before = rows(api_settings, ScenarioRow, agency[0])
    assert client.delete(f"/api/v1/sweeps/{sweep['id']}").status_code == 204
    assert client.get(f"/api/v1/sweeps/{sweep['id']}").status_code == 404
    assert client.get(f"/api/v1/analyses/{first}").status_code == 404
    assert rows(api_settings, ScenarioRow, agency[0]) == before - 3  # the scenarios made for its values
    assert client.get("/api/v1/sweeps").json()["total"] == 0
