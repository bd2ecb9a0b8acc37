"""Numerically bad scenarios through the API on real PostgreSQL, the jobs run in-process (``run_job``, what
the workers call): refused with a 422 naming the field, or run to a clear end (failed with the engine's
message, or succeeded with a warning in the result); never a hang."""

from __future__ import annotations

from typing import Any

import pytest
from fastapi.testclient import TestClient
from test_resources import corridor_body

from ccong.builtin import synthetic_bottleneck
from ccong.jobs.runner import run_job
from ccong.settings import Settings

pytestmark = pytest.mark.service
SHORT = {"np": 10, "nc": 5}


def scenario_upload(client: TestClient, **change: Any) -> dict[str, Any]:
    body = synthetic_bottleneck(5500, steps=40).model_dump(mode="json")
    seg = change.pop("segment", None)
    body.update(change)
    if seg:
        for s in body["segments"]:
            s.update(seg)
    r = client.post("/api/v1/corridors", json=body)
    return {"status": r.status_code, **r.json()}


def analyse(client: TestClient, settings: Settings, scenario_id: str, **options: Any) -> dict[str, Any]:
    r = client.post("/api/v1/analyses", json={"scenario_id": scenario_id, "options": SHORT | options})
    assert r.status_code == 202, r.text
    aid = r.json()["id"]
    run_job(aid, settings.database_url, 1.0)
    out: dict[str, Any] = client.get(f"/api/v1/analyses/{aid}").json()
    return out


def test_cfl_violation_negative_and_implausible_series_are_refused(client: TestClient) -> None:
    r = scenario_upload(client, step_s=20.0)  # 0.4 km / 20 s = 72 km/h < v_free 120 km/h
    assert r["status"] == 422 and "CFL" in r["message"] and "segments[0]" in r["message"]
    r = scenario_upload(client, demand_veh_h=[-5.0] * 40)
    assert r["status"] == 422 and any(e["field"].startswith("demand_veh_h") for e in r["errors"]), r
    r = scenario_upload(client, demand_veh_h=[5000.0] * 39 + [1e6])  # veh per day typed as veh/h
    assert r["status"] == 422 and r["errors"][0]["field"] == "demand_veh_h"
    assert "demand_veh_h[39]" in r["message"] and "28800" in r["message"]
    corridor = client.post("/api/v1/corridors", json=corridor_body()).json()
    r = client.post(f"/api/v1/corridors/{corridor['id']}/scenarios",
                    json={"steps": 3, "demand_veh_h": [1000.0, 1000.0, 1000.0], "downstream": [1.0, -2.0, 1.0]})
    assert r.status_code == 422 and "downstream" in r.json()["message"]


def test_a_diverging_run_ends_failed_with_the_engines_message(client: TestClient, api_settings: Settings) -> None:
    r = scenario_upload(client, segment={"nu_km2_h": 120.0})
    assert r["status"] == 201, r
    sc = client.get(f"/api/v1/scenarios/{r['scenario_id']}").json()
    assert any("anticipation number" in w for w in sc["warnings"])  # warned at upload
    a = analyse(client, api_settings, r["scenario_id"])
    assert a["status"] == "failed" and a["result"] is None
    assert "diverged" in a["error"] and "nu_km2_h" in a["error"], a["error"]


def test_demand_the_corridor_can_never_serve_runs_with_a_warning(client: TestClient, api_settings: Settings) -> None:
    # 9000 veh/h for the whole period into a corridor whose 2-lane bottleneck passes ~4400 veh/h
    r = scenario_upload(client, demand_veh_h=[9000.0] * 40)
    assert r["status"] == 201, r
    sc = client.get(f"/api/v1/scenarios/{r['scenario_id']}").json()
    assert any("can ever pass" in w for w in sc["warnings"]), sc["warnings"]
    a = analyse(client, api_settings, r["scenario_id"])
    assert a["status"] == "succeeded", a["error"]
    assert any("can ever pass" in w and "lower bound" in w for w in a["result"]["warnings"]), a["result"]["warnings"]
    # a demand within what the corridor passes carries no such warning
    ok = scenario_upload(client, demand_veh_h=[3000.0] * 40)
    assert not any("can ever pass" in w for w in client.get(f"/api/v1/scenarios/{ok['scenario_id']}").json()["warnings"])


def test_the_total_budget_ends_a_long_run_failed_with_the_reason(client: TestClient, api_settings: Settings) -> None:
    # the whole peak (its jam's windows take seconds, 2.3 s here) against 0.3 s
    r = client.post("/api/v1/analyses", json={"builtin": "synthetic-bottleneck", "steps": 720,
                                              "options": SHORT | {"max_total_s": 0.3}})
    aid = r.json()["id"]
    assert run_job(aid, api_settings.database_url, 1.0) == "failed"
    a = client.get(f"/api/v1/analyses/{aid}").json()
    assert a["status"] == "failed" and "max_total_s = 0.3 s" in a["error"], a["error"]
    assert a["progress"]["windows_done"] < a["progress"]["windows_total"]
