"""An ensemble over the API (issue 29): the observed day uploaded once per kept member's parameters, one
analysis per member as a separate job, and the sweep's controllable_congestion_range over them."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from ccong_testkit.observed import parts, truncated_i24
from fastapi.testclient import TestClient

from ccong.jobs.runner import run_job
from ccong.settings import Settings

pytestmark = pytest.mark.service
SHORT = {"np": 10, "nc": 5}


def _upload(client: TestClient, fields: Path, params: dict[str, object], name: str) -> str:
    r = client.post("/api/v1/corridors", files=[*parts(fields), ("params", (f"{name}.json", json.dumps(params).encode(),
                                                                             "application/json"))])
    assert r.status_code == 201, r.text
    return str(r.json()["scenario_id"])


def test_an_ensemble_sweep_runs_each_member_and_reports_the_range(
        client: TestClient, api_settings: Settings, tmp_path: Path) -> None:
    fields, params_path = truncated_i24(tmp_path)
    shipped = json.loads(params_path.read_text())
    # a second member: the same fit with every critical density 3 % lower (a congested model of the same day)
    other = {**shipped, "segments": [{**s, "rho_cr_veh_km_lane": 0.97 * s["rho_cr_veh_km_lane"]}
                                     for s in shipped["segments"]]}
    ids = [_upload(client, fields, shipped, "member-00"), _upload(client, fields, other, "member-03")]
    r = client.post("/api/v1/sweeps", json={"parameter": "ensemble_member", "scenario_ids": ids, "values": [0, 3],
                                            "options": SHORT})
    assert r.status_code == 202, r.text
    sweep = r.json()
    assert sweep["controllable_congestion_range"] is None  # nothing has run yet
    assert run_job(sweep["analyses"][0], api_settings.database_url, 1.0) == "succeeded"
    half = client.get(f"/api/v1/sweeps/{sweep['id']}").json()["controllable_congestion_range"]
    assert half["complete"] is False and len(half["members"]) == 1 and half["width"] == 0
    assert run_job(sweep["analyses"][1], api_settings.database_url, 1.0) == "succeeded"
    done = client.get(f"/api/v1/sweeps/{sweep['id']}").json()
    cc = done["controllable_congestion_range"]
    results = [client.get(f"/api/v1/analyses/{a}").json() for a in sweep["analyses"]]
    values = [a["result"]["controllable_congestion"] for a in results]
    assert [a["scenario_id"] for a in results] == ids  # each member on its own scenario
    assert cc["complete"] is True and [m["member"] for m in cc["members"]] == [0, 3]
    assert [m["controllable_congestion"] for m in cc["members"]] == values
    assert cc["min"] == min(values) and cc["max"] == max(values) and cc["median"] == pytest.approx(np.median(values))
    assert cc["width"] == pytest.approx(max(values) - min(values))
    # the members' scenarios are the planner's uploads: deleting the sweep keeps them
    assert client.delete(f"/api/v1/sweeps/{sweep['id']}").status_code == 204
    assert all(client.get(f"/api/v1/scenarios/{i}").status_code == 200 for i in ids)


def test_an_ensemble_sweep_is_refused_without_its_members(client: TestClient, tmp_path: Path) -> None:
    for body, words in (
            ({"parameter": "ensemble_member", "values": [0]}, "scenario_ids"),
            ({"parameter": "ensemble_member", "scenario_ids": ["a", "b"], "values": [0]}, "one member number"),
            ({"parameter": "ensemble_member", "builtin": "synthetic-bottleneck", "scenario_ids": ["a"], "values": [0]},
             "not on scenario_id or builtin"),
            ({"parameter": "ensemble_member", "scenario_ids": ["a"], "values": [0.5]}, "whole numbers"),
            ({"builtin": "synthetic-bottleneck", "scenario_ids": ["a"], "values": [5000]}, "ensemble_member only")):
        r = client.post("/api/v1/sweeps", json=body)
        assert r.status_code == 422 and words in r.text, (body, r.text)
    r = client.post("/api/v1/sweeps", json={"parameter": "ensemble_member", "scenario_ids": ["0" * 32], "values": [0]})
    assert r.status_code == 404 and "scenario_ids[0]" in r.text
