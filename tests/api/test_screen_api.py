"""The screening estimate through the API (issue 30): options.fidelity in the OpenAPI schema of an analysis and
a sweep, the result's fidelity keys declared and typed, a sweep that hands the screen to each of its
analyses, and an unknown fidelity refused naming the field. (A screen run by a Celery worker:
tests/e2e/test_workers.py; a screened study's rows: tests/api/test_studies.py.)"""

from __future__ import annotations

from typing import Any

import pytest
from fastapi.testclient import TestClient

from ccong.jobs.runner import run_job
from ccong.settings import Settings

pytestmark = pytest.mark.service
SHORT = {"np": 10, "nc": 5}


def _schema(spec: dict[str, Any], name: str) -> dict[str, Any]:
    return spec["components"]["schemas"][name]  # type: ignore[no-any-return]


def _types(prop: dict[str, Any]) -> set[str]:
    return {t.get("type") for t in prop.get("anyOf", [prop])}


def test_the_schema_declares_the_fidelity_of_the_options_and_of_the_result(client: TestClient) -> None:
    spec = client.get("/openapi.json").json()
    fidelity = _schema(spec, "AnalysisOptions")["properties"]["fidelity"]
    assert fidelity["enum"] == ["full", "screen"] and fidelity["default"] == "full"
    result = _schema(spec, "ResultSummary")["properties"]
    assert [t.get("enum") for t in result["fidelity"]["anyOf"]] == [["full", "screen"], None]
    assert _types(result["screen_error_points"]) == {"number", "null"}
    assert _types(result["screen_error_basis"]) == {"string", "null"}
    assert all(result[k]["description"] for k in ("fidelity", "screen_error_points", "screen_error_basis"))
    # an analysis and a sweep take the same options (a study's, in its form field options.analysis: its tests)
    for body in ("AnalysisCreate", "SweepCreate"):
        assert "#/components/schemas/AnalysisOptions" in str(_schema(spec, body)["properties"]["options"]), body


def test_a_sweep_hands_the_screen_to_each_analysis_and_an_unknown_fidelity_is_refused(
    client: TestClient, api_settings: Settings
) -> None:
    r = client.post("/api/v1/sweeps", json={"builtin": "synthetic-bottleneck", "steps": 40, "values": [5000, 5500],
                                            "options": {**SHORT, "fidelity": "screen"}})
    assert r.status_code == 202, r.text
    sweep = client.get(f"/api/v1/sweeps/{r.json()['id']}").json()
    assert sweep["options"]["fidelity"] == "screen" and len(sweep["analyses"]) == 2
    for row in sweep["table"]:  # not run yet: no fidelity to tell
        assert row["fidelity"] is None and row["screen_error_points"] is None, row
    for aid in sweep["analyses"]:
        assert client.get(f"/api/v1/analyses/{aid}").json()["options"]["fidelity"] == "screen"
        assert run_job(aid, api_settings.database_url, 1.0) == "succeeded"
    # each row of the sweep's table says it is a screen and its stated error, as its analysis's result does,
    # and the delay bars label each screened CC
    sweep = client.get(f"/api/v1/sweeps/{sweep['id']}").json()
    for row in sweep["table"]:
        result = client.get(f"/api/v1/analyses/{row['analysis_id']}").json()["result"]
        assert row["fidelity"] == result["fidelity"] == "screen", row
        assert row["screen_error_points"] == result["screen_error_points"] is not None
    bars = client.get(f"/api/v1/sweeps/{sweep['id']}/figures/delay-bars").json()
    texts = [t for trace in bars["data"] for t in (trace.get("text") or [])]
    assert texts and all(f"screen ±{sweep['table'][0]['screen_error_points']:g}" in t for t in texts), texts
    for path, body in (("analyses", {"builtin": "synthetic-bottleneck"}),
                       ("sweeps", {"builtin": "synthetic-bottleneck", "values": [5000]})):
        r = client.post(f"/api/v1/{path}", json={**body, "options": {"fidelity": "quick"}})
        assert r.status_code == 422, r.text
        errors = r.json()["errors"]
        assert [e["field"] for e in errors] == ["options.fidelity"], errors
        assert "screen" in r.json()["message"] or "screen" in str(errors), r.json()
