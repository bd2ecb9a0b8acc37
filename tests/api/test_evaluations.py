"""An agency's own plan through the API (issue 12): POST /scenarios/{id}/evaluations gives the numbers of
``ccong simulate --speed-limits`` and the share of the analysis's MPC; controllers as an analysis option."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from ccong_testkit.scenarios import jammed
from fastapi.testclient import TestClient

from ccong.controllers.plans import realizable_share
from ccong.jobs.runner import run_job
from ccong.scenario import Scenario
from ccong.settings import Settings

pytestmark = pytest.mark.service


def _csv(limits: np.ndarray) -> bytes:
    head = "# agency plan\n" + ",".join(f"seg{10 + j}" for j in range(limits.shape[1])) + "\n"
    return (head + "\n".join(",".join(f"{x:g}" for x in row) for row in limits) + "\n").encode()


def _plan(scenario: Scenario) -> np.ndarray:
    plan = np.full((scenario.steps, scenario.params.n_controlled), 150.0)
    plan[3:25, :8] = 60.0
    return plan


def _stored_scenario(client: TestClient, scenario: Scenario) -> str:
    r = client.post("/api/v1/corridors", json=json.loads(scenario.model_dump_json()))
    assert r.status_code == 201, r.text
    return str(r.json()["scenario_id"])


def test_plan_evaluation_equals_ccong_simulate_and_shares_the_mpc(
    client: TestClient, other_client: TestClient, api_settings: Settings, tmp_path: Path
) -> None:
    scenario = jammed(steps=30)
    sid = _stored_scenario(client, scenario)
    plan = _plan(scenario)
    url = f"/api/v1/scenarios/{sid}/evaluations"

    before = client.post(url, files={"file": ("plan.csv", _csv(plan), "text/csv")})
    assert before.status_code == 200, before.text
    assert before.json()["realizable_share"] is None and before.json()["analysis_id"] is None
    assert any("no succeeded analysis" in w for w in before.json()["warnings"])

    r = client.post("/api/v1/analyses", json={"scenario_id": sid, "options": {
        "np": 20, "nc": 5, "controllers": ["mtfc", "thresholds"], "posting": {"hold_steps": 5}}})
    assert r.status_code == 202, r.text
    aid = r.json()["id"]
    assert run_job(aid, api_settings.database_url, 1.0) == "succeeded"
    result = client.get(f"/api/v1/analyses/{aid}").json()["result"]
    assert set(result["controllers"]) == {"mtfc", "thresholds"}
    for c in result["controllers"].values():
        assert c["constraints"]["broken"] == {}
        assert c["realizable_share"] == pytest.approx(realizable_share(
            result["uncontrolled_delay_veh_h"], c["delay_veh_h"], result["controlled_delay_veh_h"]))

    body = client.post(url, content=_csv(plan), headers={"Content-Type": "text/csv"})
    assert body.status_code == 200, body.text
    ev = body.json()
    assert ev["analysis_id"] == aid and ev["segments"] == list(range(10, 25))

    (tmp_path / "s.json").write_text(scenario.model_dump_json())
    (tmp_path / "plan.csv").write_bytes(_csv(plan))
    proc = subprocess.run([sys.executable, "-m", "ccong.cli", "simulate", str(tmp_path / "s.json"), "--speed-limits",
                           str(tmp_path / "plan.csv"), "--json"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    cli = json.loads(proc.stdout)
    assert ev["tts_veh_h"] == pytest.approx(cli["tts_veh_h"], rel=1e-12)
    assert ev["delay_veh_h"] == pytest.approx(cli["delay_veh_h"], rel=1e-12)
    assert ev["mpc_delay_veh_h"] == pytest.approx(result["controlled_delay_veh_h"])
    assert ev["realizable_share"] == pytest.approx(realizable_share(
        ev["uncontrolled_delay_veh_h"], ev["delay_veh_h"], result["controlled_delay_veh_h"]))
    heatmaps = [t for t in ev["figure"]["data"] if t["type"] == "heatmap"]
    assert len(heatmaps) == 3  # without control | agency plan | MPC
    us = client.post(url + "?units=us", files={"file": ("plan.csv", _csv(plan), "text/csv")}).json()
    assert us["delay_veh_h"] == ev["delay_veh_h"] and us["figure"] != ev["figure"]

    # another agency sees no such scenario
    assert other_client.post(url, files={"file": ("plan.csv", _csv(plan), "text/csv")}).status_code == 404


def test_bad_plans_are_refused_naming_the_fix(client: TestClient) -> None:
    scenario = jammed(steps=30)
    sid = _stored_scenario(client, scenario)
    url = f"/api/v1/scenarios/{sid}/evaluations"
    short = client.post(url, files={"file": ("mine.csv", _csv(_plan(scenario)[:-2]), "text/csv")})
    assert short.status_code == 422
    assert "mine.csv: speed limits must be 30 rows (steps) x 15 columns" in short.json()["message"]
    assert short.json()["errors"][0]["field"] == "file"
    wrong = client.post(url, json={"limits": [[1]]})
    assert wrong.status_code == 422 and {e["field"] for e in wrong.json()["errors"]} == {"limits", "speed_limits_kmh"}
    xml = client.post(url, content=b"<plan/>", headers={"Content-Type": "application/xml"})
    assert xml.status_code == 415 and "text/csv" in xml.json()["message"] and "speed_limits_kmh" in xml.text
    # the JSON form: the same numbers as the CSV, its refusals naming speed_limits_kmh
    plan = _plan(scenario)
    as_csv = client.post(url, content=_csv(plan), headers={"Content-Type": "text/csv"})
    as_json = client.post(url, json={"speed_limits_kmh": plan.tolist()})
    assert as_csv.status_code == as_json.status_code == 200, as_json.text
    assert as_json.json()["delay_veh_h"] == as_csv.json()["delay_veh_h"]
    short_json = client.post(url, json={"speed_limits_kmh": plan[:-2].tolist()})
    assert short_json.status_code == 422 and short_json.json()["errors"][0]["field"] == "speed_limits_kmh"
    assert "speed_limits_kmh: speed limits must be 30 rows (steps) x 15 columns" in short_json.json()["message"]
    lax = client.post(url, json={"speed_limits_kmh": [["60"] * 15] * 30})
    assert lax.status_code == 422 and lax.json()["errors"][0]["field"].startswith("speed_limits_kmh[0][0]"), lax.text
    empty = client.post(url, files={"other": ("x.csv", b"1,2", "text/csv")})
    assert empty.status_code == 422 and "'file'" in empty.json()["message"]
    assert client.post("/api/v1/scenarios/nope/evaluations", content=b"1",
                       headers={"Content-Type": "text/csv"}).status_code == 404
    assert client.post(url + "?analysis_id=nope", content=_csv(_plan(scenario)),
                       headers={"Content-Type": "text/csv"}).status_code == 404
    assert client.post(url + "?colour=red", content=b"1", headers={"Content-Type": "text/csv"}).status_code == 422
