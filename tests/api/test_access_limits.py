"""Access control and limits on real PostgreSQL + Redis: every route needs a key, another agency's ids
answer 404 everywhere (figures and the decision chart included), the size and solver limits answer 422 or
413 naming the field and the limit, the per-agency cap answers 429 with Retry-After, bodies forbid unknown
fields, and Celery's time limits sit above the solver's own budget."""

from __future__ import annotations

import json
import re
from typing import Any

import pytest
from fastapi.testclient import TestClient
from pydantic import ValidationError
from test_resources import corridor_body, series_body

from ccong.api.app import create_app
from ccong.jobs.queue import celery_config
from ccong.jobs.runner import run_job
from ccong.settings import Settings

pytestmark = pytest.mark.service
SHORT = {"np": 10, "nc": 5}


def builtin(steps: int = 20, **kw: Any) -> dict[str, Any]:
    return {"builtin": "synthetic-bottleneck", "steps": steps, "options": SHORT} | kw


def test_every_route_but_healthz_needs_a_valid_key(anonymous: TestClient) -> None:
    spec = anonymous.get("/openapi.json").json()
    checked = 0
    for route, ops in spec["paths"].items():
        path = re.sub(r"\{[^}]+\}", "x", route)
        for method in ops:
            if route == "/healthz":
                assert anonymous.request(method, path).status_code == 200
                continue
            for headers in ({}, {"Authorization": "Bearer ccg_not-a-key"}, {"Authorization": "Basic abc"}):
                r = anonymous.request(method, path, headers=headers, json={})
                if route.startswith("/api/v1/admin"):  # the operator's API: off here (no CCONG_OPERATOR_KEY)
                    assert r.status_code == 403 and r.json()["errors"][0]["field"] == "Authorization", r.text
                    continue
                assert r.status_code == 401, (method, path, headers, r.text)
                assert r.headers["www-authenticate"] == "Bearer"
                assert r.json()["errors"][0]["field"] == "Authorization"
            checked += 1
    assert checked >= 15


def test_another_agency_gets_404_for_figures_sweeps_and_is_not_on_the_chart(
    client: TestClient, other_client: TestClient, api_settings: Settings
) -> None:
    sweep = client.post("/api/v1/sweeps", json=builtin(values=[5000])).json()
    aid = sweep["analyses"][0]
    assert run_job(aid, api_settings.database_url, 1.0) == "succeeded"
    label = client.get(f"/api/v1/analyses/{aid}").json()["label"]
    for path in (f"/api/v1/analyses/{aid}/figures/time-space", f"/api/v1/analyses/{aid}/figures/speed-limits",
                 f"/api/v1/analyses/{aid}/figures/delay-bars", f"/api/v1/sweeps/{sweep['id']}/figures/delay-bars",
                 f"/api/v1/sweeps/{sweep['id']}", f"/api/v1/analyses/{aid}"):
        assert client.get(path).status_code == 200, path
        r = other_client.get(path)
        assert r.status_code == 404 and r.json()["errors"][0]["field"].endswith("_id"), (path, r.text)
    assert other_client.get(f"/api/v1/analyses?sweep_id={sweep['id']}").json()["items"] == []
    assert other_client.get("/api/v1/sweeps").json()["items"] == []
    mine, theirs = client.get("/api/v1/decision-chart"), other_client.get("/api/v1/decision-chart")
    assert mine.status_code == 200 and theirs.status_code == 200
    # read as JSON: plotly's text escapes "/" and "<" (veh\/h), which a JSON reader undoes
    assert aid in json.dumps(mine.json()) and label in json.dumps(mine.json())
    assert aid not in json.dumps(theirs.json())
    # another agency cannot sweep or analyse this agency's scenario either
    sc = client.get(f"/api/v1/analyses/{aid}").json()["scenario_id"]
    assert other_client.post("/api/v1/sweeps", json={"scenario_id": sc, "values": [5000]}).status_code == 404


def limited_app(api_settings: Settings, **limits: Any) -> TestClient:
    settings = api_settings.model_copy(update=limits)
    return TestClient(create_app(settings))


@pytest.mark.parametrize(
    ("limits", "path", "body", "field", "words"),
    [
        ({"max_np": 30}, "/api/v1/analyses", builtin(options={"np": 40, "nc": 5}), "options.np", "limit is 30"),
        ({"max_nc": 4}, "/api/v1/analyses", builtin(), "options.nc", "limit is 4"),
        ({"max_np": 30}, "/api/v1/analyses", builtin(options={"constraints": {"hold_steps": 20}}),
         "options.constraints.hold_steps", "limit is 30"),
        ({"max_steps": 30}, "/api/v1/analyses", builtin(steps=40), "steps", "limit is 30"),
        ({"max_segments": 10}, "/api/v1/analyses", builtin(), "segments", "limit is 10"),
        ({"max_window_cpu_s": 60}, "/api/v1/analyses", builtin(options=SHORT | {"max_cpu_s": 120}),
         "options.max_cpu_s", "limit of 60"),
        ({"max_analysis_s": 600}, "/api/v1/analyses", builtin(options=SHORT | {"max_total_s": 900}),
         "options.max_total_s", "limit of 600"),
        ({"max_steps": 30}, "/api/v1/sweeps", builtin(steps=40, values=[5000, 6000]), "values[0]", "limit is 30"),
        ({"max_nc": 4}, "/api/v1/sweeps", builtin(values=[5000]), "options.nc", "limit is 4"),
        ({"max_segments": 10}, "/api/v1/corridors", corridor_body(), "segments", "limit is 10"),
    ],
)
def test_limits_answer_422_naming_the_field_and_the_limit(
    api_settings: Settings, agency: tuple[str, str], limits: dict[str, Any], path: str, body: dict[str, Any],
    field: str, words: str,
) -> None:
    with limited_app(api_settings, **limits) as c:
        r = c.post(path, json=body, headers={"Authorization": f"Bearer {agency[1]}"})
    assert r.status_code == 422, r.text
    assert r.json()["errors"][0]["field"] == field and words in r.json()["message"], r.json()


@pytest.mark.parametrize("n", [201, 401, 1000])
def test_too_many_segments_have_one_limit_and_one_message(client: TestClient, n: int) -> None:
    """201 segments and 401 (above the engine's own bound, 400) are refused alike: the limit the schema
    states (CCONG_MAX_SEGMENTS, 200), in the same words, as a body, a file or a full scenario."""
    body = corridor_body()
    body["segments"] = [body["segments"][0]] * n
    body["control_zone"] = {"first_segment": 0, "last_segment": 1}
    spec = client.get("/openapi.json").json()
    assert spec["components"]["schemas"]["CorridorIn"]["properties"]["segments"]["maxItems"] == 200
    want = f"segments: the corridor has {n} segments; the limit is 200 (CCONG_MAX_SEGMENTS)"
    full = body | {"steps": 2, "demand_veh_h": [1000.0, 1000.0]}
    for r in (client.post("/api/v1/corridors", json=body), client.post("/api/v1/corridors", json=full),
              client.post("/api/v1/corridors", files={"file": ("c.json", json.dumps(body), "application/json")})):
        assert r.status_code == 422, r.text
        assert r.json()["message"].startswith(want) and r.json()["errors"] == [
            {"field": "segments", "message": r.json()["message"]}], r.json()
        assert "at most" not in r.text


def test_scenario_steps_limit_and_the_default_budget(api_settings: Settings, agency: tuple[str, str]) -> None:
    auth = {"Authorization": f"Bearer {agency[1]}"}
    with limited_app(api_settings, max_steps=30, max_analysis_s=900) as c:
        corridor = c.post("/api/v1/corridors", json=corridor_body(), headers=auth).json()
        r = c.post(f"/api/v1/corridors/{corridor['id']}/scenarios", json=series_body(40), headers=auth)
        assert r.status_code == 422 and r.json()["errors"][0]["field"] == "steps", r.text
        assert "limit is 30" in r.json()["message"]
        aid = c.post("/api/v1/analyses", json=builtin(), headers=auth).json()["id"]
        # an analysis without a budget gets the service's; the job enforces it
        assert c.get(f"/api/v1/analyses/{aid}", headers=auth).json()["options"]["max_total_s"] == 900


def test_uploads_above_the_limit_answer_413_with_the_limit(api_settings: Settings, agency: tuple[str, str]) -> None:
    auth = {"Authorization": f"Bearer {agency[1]}"}
    with limited_app(api_settings, max_upload_bytes=4096) as c:
        big = b'{"segments": [' + b" " * 5000 + b"]}"
        r = c.post("/api/v1/corridors", content=big, headers=auth | {"content-type": "application/json"})
        assert r.status_code == 413 and "4096" in r.json()["message"] and r.json()["errors"][0]["field"] == "body"
        r = c.post("/api/v1/corridors", files={"file": ("c.json", big, "application/json")}, headers=auth)
        assert r.status_code == 413 and "4096" in r.json()["message"]

        def chunks() -> Any:  # no Content-Length: the body streams in chunks
            for _ in range(10):
                yield b" " * 1000

        r = c.post("/api/v1/analyses", content=chunks(), headers=auth | {"content-type": "application/json"})
        assert r.status_code == 413 and "4096" in r.json()["message"]
        assert c.post("/api/v1/corridors", json=corridor_body(), headers=auth).status_code == 201


def test_the_per_agency_cap_answers_429_with_retry_after(
    api_settings: Settings, agency: tuple[str, str], other_client: TestClient
) -> None:
    auth = {"Authorization": f"Bearer {agency[1]}"}
    with limited_app(api_settings, max_active_per_agency=3, retry_after_s=7) as c:
        ids = [c.post("/api/v1/analyses", json=builtin(), headers=auth).json()["id"] for _ in range(3)]
        r = c.post("/api/v1/analyses", json=builtin(), headers=auth)
        assert r.status_code == 429 and r.headers["retry-after"] == "7", r.text
        assert "limit is 3" in r.json()["message"] and r.json()["errors"][0]["field"] == "analyses"
        r = c.post("/api/v1/sweeps", json=builtin(values=[5000, 6000]), headers=auth)
        assert r.status_code == 429
        # the cap is per agency: another agency still submits
        other = {"Authorization": other_client.headers["Authorization"]}
        assert c.post("/api/v1/analyses", json=builtin(), headers=other).status_code == 202
        # an ended analysis frees its place
        assert c.post(f"/api/v1/analyses/{ids[0]}/cancel", headers=auth).status_code == 200
        assert c.post("/api/v1/analyses", json=builtin(), headers=auth).status_code == 202


def test_every_request_body_forbids_unknown_fields(anonymous: TestClient) -> None:
    spec = anonymous.get("/openapi.json").json()
    comps = spec["components"]["schemas"]
    seen: set[str] = set()

    def walk(node: Any) -> None:
        if isinstance(node, dict):
            ref = node.get("$ref")
            if isinstance(ref, str):
                name = ref.rsplit("/", 1)[-1]
                if name not in seen:
                    seen.add(name)
                    walk(comps[name])
            if node.get("type") == "object" and "properties" in node:
                assert node.get("additionalProperties") is False, node.get("title")
            for v in node.values():
                walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)

    for path in spec["paths"].values():
        for op in path.values():
            content = op.get("requestBody", {}).get("content", {})
            if "application/json" in content:
                walk(content["application/json"]["schema"])
    assert {"AnalysisCreate", "SweepCreate", "CorridorIn", "ScenarioIn", "AnalysisOptions", "SegmentIn"} <= seen


def test_celery_time_limits_sit_above_the_solver_budget(api_settings: Settings) -> None:
    for s in (Settings(), api_settings, Settings(max_analysis_s=600, max_window_cpu_s=60)):
        conf = celery_config(s)
        # the longest run the solver allows itself: the total budget, then one more start of a window
        solver_s = s.max_analysis_s + s.max_window_cpu_s
        assert conf["task_soft_time_limit"] > solver_s
        assert conf["task_time_limit"] > conf["task_soft_time_limit"]
        assert conf["broker_transport_options"]["visibility_timeout"] > conf["task_time_limit"]
    with pytest.raises(ValidationError, match="CCONG_JOB_SOFT_TIME_LIMIT_S"):
        Settings(job_soft_time_limit_s=3600, max_analysis_s=3600)
    with pytest.raises(ValidationError, match="CCONG_VISIBILITY_TIMEOUT_S"):
        Settings(max_analysis_s=7200, visibility_timeout_s=3600)
    assert Settings(job_soft_time_limit_s=20000).soft_time_limit_s == 20000


def test_non_finite_numbers_are_refused(client: TestClient) -> None:
    body = corridor_body()
    raw = json.dumps(body).replace('"length_km": 0.4', '"length_km": NaN', 1)
    r = client.post("/api/v1/corridors", content=raw, headers={"content-type": "application/json"})
    assert r.status_code == 422 and "not finite" in r.json()["message"], r.text
    raw = raw.replace("NaN", "1e999")
    assert client.post("/api/v1/corridors", content=raw, headers={"content-type": "application/json"}).status_code == 422
    r = client.post("/api/v1/sweeps", content=b'{"builtin": "synthetic-bottleneck", "values": [Infinity]}',
                    headers={"content-type": "application/json"})
    assert r.status_code == 422 and r.json()["errors"][0]["field"].startswith("values"), r.text
    r = client.post("/api/v1/analyses", content=b'{"builtin": "synthetic-bottleneck", "options": '
                    b'{"constraints": {"max_spatial_step_kmh": Infinity}}}', headers={"content-type": "application/json"})
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "options.constraints.max_spatial_step_kmh"
