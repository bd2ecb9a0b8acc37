"""An integrator's client, generated from /openapi.json by openapi-python-client, runs the full flow against
the real app (PostgreSQL + Redis; the job runs in-process as a worker would): corridor, scenario, analysis,
result, figure, sweep, cancel, lists, errors. Every answer is checked against the schema the document
declares for its operation and status (body, and the declared headers), and the client parses errors into
the real error model."""

from __future__ import annotations

import importlib
import io
import json
import shutil
import subprocess
import sys
import uuid
import zipfile
from pathlib import Path
from typing import Any
from urllib.parse import quote

import jsonschema_rs
import pytest
from fastapi.testclient import TestClient
from test_resources import corridor_body

from ccong.jobs.runner import run_job
from ccong.settings import Settings

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "corridor"))
from test_stations import write_day  # noqa: E402  (the PeMS-layout writer of the corridor tests)

pytestmark = pytest.mark.service
GENERATOR = shutil.which("openapi-python-client") or str(Path(sys.executable).with_name("openapi-python-client"))


@pytest.fixture(scope="module")
def spec(app: Any) -> dict[str, Any]:
    return TestClient(app).get("/openapi.json").json()  # type: ignore[no-any-return]


@pytest.fixture(scope="module")
def generated(spec: dict[str, Any], tmp_path_factory: pytest.TempPathFactory) -> Any:
    if not Path(GENERATOR).exists():
        pytest.fail("openapi-python-client is a dev dependency (pip install -e '.[dev]')")
    root = tmp_path_factory.mktemp("client")
    (root / "openapi.json").write_text(json.dumps(spec))
    package = f"ccong_client_{uuid.uuid4().hex[:6]}"
    out = subprocess.run([GENERATOR, "generate", "--path", str(root / "openapi.json"), "--meta", "none",
                          "--output-path", str(root / package)], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    # every schema was understood; all it skips is the raw CSV body of /evaluations (text/csv: the generator
    # sends no raw text), whose JSON and multipart forms are generated and called below. The zip answer of
    # /stations/fields is generated (declared as binary, also application/octet-stream)
    warnings = [w for w in (out.stdout + out.stderr).split("WARNING")[1:]
                if not ("/evaluations" in w and "Unsupported content type text/csv" in w)]
    assert not warnings, out.stdout + out.stderr
    sys.path.insert(0, str(root))
    try:
        return importlib.import_module(package), package
    finally:
        sys.path.remove(str(root))


class Checked:
    """Validates every raw answer against the declared response of its operation and status."""

    def __init__(self, spec: dict[str, Any]) -> None:
        self.spec = spec
        self.seen: list[tuple[str, int]] = []

    def __call__(self, response: Any, path: str, method: str) -> Any:
        status = int(response.status_code)
        responses = self.spec["paths"][path][method]["responses"]
        assert str(status) in responses, (method, path, status, "undeclared status", response.content[:300])
        declared = responses[str(status)]
        body_schema = declared.get("content", {}).get("application/json", {}).get("schema")
        if body_schema is not None:
            pointer = "/".join(["#", "paths", path.replace("~", "~0").replace("/", "~1"), method, "responses",
                                str(status), "content", "application~1json", "schema"])
            # the whole document as the root, so that the schema's $refs (#/components/...) resolve
            validator = jsonschema_rs.Draft202012Validator({**self.spec, "$ref": quote(pointer, safe="/#~")})
            errors = list(validator.iter_errors(json.loads(response.content)))
            assert not errors, (method, path, status, [str(e) for e in errors[:3]])
        for name in declared.get("headers", {}):
            if name.startswith("RateLimit") and status not in (202, 429):
                continue
            assert name.lower() in {k.lower() for k in response.headers}, (method, path, status, name)
        self.seen.append((f"{method.upper()} {path}", status))
        return response.parsed


def test_the_generated_client_runs_the_full_flow(app: Any, agency: tuple[str, str], spec: dict[str, Any],
                                                  generated: Any, api_settings: Settings, tmp_path: Path) -> None:
    module, package = generated

    def mod(name: str) -> Any:
        return importlib.import_module(f"{package}.{name}")

    models = mod("models")
    client = module.AuthenticatedClient(base_url="http://testserver", token=agency[1])
    client.set_httpx_client(TestClient(app, base_url="http://testserver",
                                       headers={"Authorization": f"Bearer {agency[1]}"}))
    check = Checked(spec)
    api = {name: mod(f"api.{group}.{name}") for group, names in {
        "corridors": ("create_corridor", "list_corridors", "get_corridor", "create_scenario", "list_scenarios",
                      "get_scenario"),
        "analyses": ("create_analysis", "list_analyses", "get_analysis", "cancel_analysis", "get_figure"),
        "sweeps": ("create_sweep", "list_sweeps", "get_sweep", "get_sweep_figure"),
        "charts": ("get_decision_chart",), "health": ("healthz",), "evaluations": ("evaluate_plan_route",),
        "observed_days": ("station_fields",)}.items() for name in names}
    types = mod("types")

    corridor = check(api["create_corridor"].sync_detailed(client=client, body=models.CorridorIn.from_dict(
        corridor_body("generated"))), "/api/v1/corridors", "post")
    assert isinstance(corridor, models.CorridorOut) and corridor.n_segments > 0
    scenario = check(api["create_scenario"].sync_detailed(corridor.id, client=client, body=models.ScenarioIn(
        steps=20, demand_veh_h=[4500.0] * 20, name="generated am")), "/api/v1/corridors/{corridor_id}/scenarios",
        "post")
    assert isinstance(scenario, models.ScenarioOut) and scenario.steps == 20
    detail = check(api["get_scenario"].sync_detailed(scenario.id, client=client), "/api/v1/scenarios/{scenario_id}",
                   "get")
    assert detail.id == scenario.id
    options = models.AnalysisOptions.from_dict({"np": 10, "nc": 5})
    accepted = check(api["create_analysis"].sync_detailed(client=client, body=models.AnalysisCreate(
        scenario_id=scenario.id, options=options, label="via the generated client")), "/api/v1/analyses", "post")
    assert isinstance(accepted, models.AnalysisAccepted)
    assert run_job(accepted.id, api_settings.database_url, 1.0) == "succeeded"
    done = check(api["get_analysis"].sync_detailed(accepted.id, client=client), "/api/v1/analyses/{analysis_id}",
                 "get")
    assert str(done.status) == "succeeded"
    result = done.result
    assert isinstance(result, models.ResultSummary)
    assert isinstance(result.uncontrolled_delay_veh_h, float) and isinstance(result.controllable_congestion, float)
    planner = result.planner_metrics.additional_properties["uncontrolled"]
    assert isinstance(planner.delay_veh_h, float)
    figure_name = mod("models.get_figure_name").GetFigureName
    figure = check(api["get_figure"].sync_detailed(accepted.id, figure_name("time-space"), client=client),
                   "/api/v1/analyses/{analysis_id}/figures/{name}", "get")
    assert figure.additional_properties["data"]

    # an agency's plan, as JSON (PlanIn) and as a CSV file (multipart): the two forms a generated client sends;
    # the same numbers either way, against the analysis named
    rows = [[60.0 if 5 <= t < 15 else 150.0] * scenario.n_segments for t in range(20)]
    plan_csv = "\n".join(",".join(f"{x:g}" for x in row) for row in rows).encode()
    evaluations = "/api/v1/scenarios/{scenario_id}/evaluations"
    by_json = check(api["evaluate_plan_route"].sync_detailed(
        scenario.id, client=client, body=models.PlanIn(speed_limits_kmh=rows), analysis_id=accepted.id),
        evaluations, "post")
    by_file = check(api["evaluate_plan_route"].sync_detailed(
        scenario.id, client=client, analysis_id=accepted.id, body=models.EvaluatePlanRouteFilesBody(
            file=types.File(payload=io.BytesIO(plan_csv), file_name="plan.csv", mime_type="text/csv"))),
        evaluations, "post")
    assert isinstance(by_json, models.EvaluationOut) and isinstance(by_file, models.EvaluationOut)
    assert by_json.analysis_id == accepted.id and by_json.delay_veh_h == by_file.delay_veh_h
    assert by_json.realizable_share == by_file.realizable_share
    wrong = check(api["evaluate_plan_route"].sync_detailed(scenario.id, client=client, body=models.PlanIn(
        speed_limits_kmh=rows[:3])), evaluations, "post")
    assert isinstance(wrong, models.ErrorOut) and wrong.errors[0].field == "speed_limits_kmh", wrong

    # loop-detector stations -> the observed fields' zip, a binary answer the client hands back as a File
    stations, meta = write_day(tmp_path)
    fields = check(api["station_fields"].sync_detailed(client=client, body=models.StationFieldsBody(
        stations=types.File(payload=io.BytesIO(stations.read_bytes()), file_name=stations.name),
        meta=types.File(payload=io.BytesIO(meta.read_bytes()), file_name=meta.name),
        direction=models.StationFieldsBodyDirection.NORTH, from_mile=10.0, to_mile=11.0, step_s=10.0)),
        "/api/v1/stations/fields", "post")
    assert isinstance(fields, types.File), fields
    assert {"q_hat.npy", "rho_hat.npy", "v_hat.npy", "meta.json"} <= set(zipfile.ZipFile(fields.payload).namelist())

    sweep = check(api["create_sweep"].sync_detailed(client=client, body=models.SweepCreate.from_dict(
        {"builtin": "synthetic-bottleneck", "steps": 20, "values": [5000, 5200], "options": {"np": 10, "nc": 5}})),
        "/api/v1/sweeps", "post")
    assert len(sweep.analyses) == 2
    cancelled = check(api["cancel_analysis"].sync_detailed(sweep.analyses[0], client=client),
                      "/api/v1/analyses/{analysis_id}/cancel", "post")
    assert str(cancelled.status) == "cancelled"
    ended = check(api["cancel_analysis"].sync_detailed(sweep.analyses[0], client=client),
                  "/api/v1/analyses/{analysis_id}/cancel", "post")
    assert isinstance(ended, models.ErrorOut) and ended.errors[0].field == "analysis_id"
    check(api["get_sweep"].sync_detailed(sweep.id, client=client), "/api/v1/sweeps/{sweep_id}", "get")
    check(api["list_sweeps"].sync_detailed(client=client), "/api/v1/sweeps", "get")
    check(api["list_analyses"].sync_detailed(client=client), "/api/v1/analyses", "get")
    check(api["list_corridors"].sync_detailed(client=client), "/api/v1/corridors", "get")
    check(api["list_scenarios"].sync_detailed(corridor.id, client=client), "/api/v1/corridors/{corridor_id}/scenarios",
          "get")
    check(api["get_corridor"].sync_detailed(corridor.id, client=client), "/api/v1/corridors/{corridor_id}", "get")
    check(api["get_decision_chart"].sync_detailed(client=client), "/api/v1/decision-chart", "get")
    check(api["healthz"].sync_detailed(client=module.Client(base_url="http://testserver").set_httpx_client(
        TestClient(app, base_url="http://testserver"))), "/healthz", "get")

    # errors parse into the real error model, naming the field
    bad = check(api["create_analysis"].sync_detailed(client=client, body=models.AnalysisCreate.from_dict(
        {"builtin": "synthetic-bottleneck", "options": {"np": 10, "nc": 50}})), "/api/v1/analyses", "post")
    assert isinstance(bad, models.ErrorOut) and bad.errors and bad.errors[0].field, bad
    missing = check(api["get_analysis"].sync_detailed("0" * 32, client=client), "/api/v1/analyses/{analysis_id}",
                    "get")
    assert isinstance(missing, models.ErrorOut) and missing.errors[0].field == "analysis_id"
    anonymous = module.AuthenticatedClient(base_url="http://testserver", token="ccg_not-a-key")
    anonymous.set_httpx_client(TestClient(app, base_url="http://testserver",
                                          headers={"Authorization": "Bearer ccg_not-a-key"}))
    refused = check(api["list_corridors"].sync_detailed(client=anonymous), "/api/v1/corridors", "get")
    assert isinstance(refused, models.ErrorOut) and refused.errors[0].field == "Authorization"
    print(f"{len(check.seen)} answers checked against the schema:", sorted(set(check.seen)))
