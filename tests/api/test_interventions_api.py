"""Ramp metering and emissions through the API (issue 13): an analysis of the built-in synthetic-merge with
interventions vsl,rm, a measure, the full-horizon bound and ramp-metering rules, run by the real job runner on
PostgreSQL; its result carries the measures, the bound and the ramps, and its figures draw them. A corridor
upload keeps the on-ramp's capacity, metering flag and queue limit."""

from __future__ import annotations

import json

import pytest
from fastapi.testclient import TestClient

from ccong.builtin import synthetic_merge
from ccong.jobs.runner import run_job
from ccong.measures import MEASURES
from ccong.settings import Settings

pytestmark = pytest.mark.service

MAX_QUEUE_VEH = 15.0


def test_vsl_and_ramp_metering_analysis_reports_measures_bound_and_ramp_figures(
    client: TestClient, api_settings: Settings
) -> None:
    r = client.post("/api/v1/analyses", json={
        "builtin": "synthetic-merge", "steps": 40, "label": "merge vsl+rm",
        "options": {"np": 8, "nc": 4, "interventions": ["vsl", "rm"], "measure": "tts", "bound": "full-horizon",
                    "ramp_metering": {"min_rate_veh_h": 200, "max_queue_veh": MAX_QUEUE_VEH}}})
    assert r.status_code == 202, r.text
    aid = r.json()["id"]
    assert run_job(aid, api_settings.database_url, 1.0) == "succeeded"
    a = client.get(f"/api/v1/analyses/{aid}").json()
    assert a["options"]["interventions"] == ["vsl", "rm"] and a["options"]["bound"] == "full-horizon"
    s = a["result"]
    assert s["interventions"] == ["vsl", "rm"] and s["measure"] == "tts"
    assert set(s["measures"]) == set(MEASURES)
    for key, m in s["measures"].items():
        assert m["unit"] == MEASURES[key].unit
        assert m["controllable"] == pytest.approx(s[MEASURES[key].controllable_key])
    bound = s["bound"]
    assert bound["mpc"] == pytest.approx(s["controllable_congestion"])
    assert bound["full_horizon"] is not None and bound["best"] >= bound["mpc"] - 1e-9
    assert isinstance(bound["limit_stopped_a_solve"], bool) and bound["upper_bound_note"]
    assert s["ramps"] == [{"segment": 18, "capacity_veh_h": 1800.0, "metered": True, "max_queue_veh": MAX_QUEUE_VEH}]

    ramp = client.get(f"/api/v1/analyses/{aid}/figures/ramp-queues")
    assert ramp.status_code == 200, ramp.text
    traces = ramp.json()["data"]
    limit = [t for t in traces if t.get("meta") == "max-queue"]
    assert len(limit) == 1 and set(limit[0]["y"]) == {MAX_QUEUE_VEH}
    assert any(t["name"].endswith("metering rate") for t in traces)
    fields = client.get(f"/api/v1/analyses/{aid}/figures/control-fields", params={"units": "us"}).json()
    assert [t["name"] for t in fields["data"]] == ["Speed limits", "Ramp metering rates"]

    # the decision chart keys its points by intervention set once the agency has more than one
    r = client.post("/api/v1/analyses", json={"builtin": "synthetic-merge", "steps": 30, "label": "merge vsl",
                                              "options": {"np": 8, "nc": 4, "interventions": ["vsl"]}})
    assert run_job(r.json()["id"], api_settings.database_url, 1.0) == "succeeded"
    chart = client.get("/api/v1/decision-chart").json()
    groups = {t["name"]: t["customdata"] for t in chart["data"] if t["name"] in ("VSL", "VSL + RM")}
    assert groups == {"VSL": [r.json()["id"]], "VSL + RM": [aid]}


def test_corridor_upload_keeps_the_on_ramp_fields(client: TestClient) -> None:
    scenario = json.loads(synthetic_merge(1200.0, 30).model_dump_json())
    scenario["on_ramps"][0].update({"metered": True, "max_queue_veh": 40.0})
    r = client.post("/api/v1/corridors", json=scenario)
    assert r.status_code == 201, r.text
    stored = client.get(f"/api/v1/scenarios/{r.json()['scenario_id']}").json()["scenario"]
    ramp = stored["on_ramps"][0]
    assert (ramp["capacity_veh_h"], ramp["metered"], ramp["max_queue_veh"]) == (1800.0, True, 40.0)


def test_unknown_intervention_and_measure_are_refused_by_name(client: TestClient) -> None:
    r = client.post("/api/v1/analyses", json={"builtin": "synthetic-merge", "steps": 20,
                                              "options": {"interventions": ["gantries"]}})
    assert r.status_code == 422 and "vsl" in r.text and "interventions" in r.text
    r = client.post("/api/v1/analyses", json={"builtin": "synthetic-merge", "steps": 20, "options": {"measure": "noise"}})
    assert r.status_code == 422 and "co2" in r.text and "measure" in r.text
    # ramp metering on a corridor without a queued ramp is refused at submission, naming the fix
    r = client.post("/api/v1/analyses", json={"builtin": "synthetic-bottleneck", "steps": 20,
                                              "options": {"interventions": ["vsl", "rm"]}})
    assert r.status_code == 422, r.text
    assert r.json()["errors"][0]["field"] == "options.interventions" and "capacity_veh_h" in r.text


def test_a_builtin_without_a_peak_takes_its_own_default_as_the_cli_does(client: TestClient) -> None:
    """synthetic-merge's default peak is its ramp's 1200 veh/h (builtin.DEFAULT_PEAK_VEH_H, the schema and
    `ccong run`), not the bottleneck's 5500 the service once used for every built-in."""
    from ccong.builtin import builtin_scenario

    for name in ("synthetic-merge", "synthetic-bottleneck"):
        r = client.post("/api/v1/analyses", json={"builtin": name, "steps": 20, "options": {"np": 8, "nc": 4}})
        assert r.status_code == 202, r.text
        scenario_id = client.get(f"/api/v1/analyses/{r.json()['id']}").json()["scenario_id"]
        stored = client.get(f"/api/v1/scenarios/{scenario_id}").json()["scenario"]
        expected = json.loads(builtin_scenario(name, None, 20).model_dump_json())
        assert stored["demand_veh_h"] == expected["demand_veh_h"], name
        assert [o["inflow_veh_h"] for o in stored["on_ramps"]] == [o["inflow_veh_h"] for o in expected["on_ramps"]]
