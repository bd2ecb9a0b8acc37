"""Observed days uploaded through the API on real PostgreSQL: the field files (.npy, CSV) as parts or as
one zip with the calibrated parameters, to a new corridor and to an existing one; every refusal is a 422
naming the file, and writes nothing; an analysis of the observed scenario (run in-process, as a worker
would) stores the observed fields, the observed planner metrics and the observed time-space panel."""

from __future__ import annotations

import io
import json
import tempfile
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from ccong_testkit.observed import SMALL, parts, truncated_i24, zip_bytes
from fastapi.testclient import TestClient
from sqlalchemy import func, select

from ccong.analysis.result import arrays_from_npz
from ccong.calibration.fit import scenario_from_observed
from ccong.db.models import Corridor, ScenarioObserved, ScenarioRow
from ccong.db.session import session_scope
from ccong.jobs.runner import run_job
from ccong.settings import Settings

pytestmark = pytest.mark.service
#: Np = 20: on the first 40 steps of the I-24 day a 10-step horizon finds no plan the plant can follow in
#: window 3 (the engine's error), 20 steps does (8 windows, a few seconds)
OPTIONS = {"np": 20, "nc": 5}


@pytest.fixture(scope="module")
def day(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    return truncated_i24(tmp_path_factory.mktemp("i24"))


def params_part(path: Path, name: str | None = None) -> tuple[str, tuple[str, bytes, str]]:
    return ("params", (name or path.name, path.read_bytes(), "application/json"))


def counts(settings: Settings, agency_id: str) -> tuple[int, int, int]:
    with session_scope(settings.database_url) as s:
        return tuple(  # type: ignore[return-value]
            int(s.scalar(select(func.count()).select_from(m).where(m.agency_id == agency_id)) or 0)
            for m in (Corridor, ScenarioRow, ScenarioObserved))


def leftover_dirs() -> int:
    return len(list(Path(tempfile.gettempdir()).glob("ccong-observed-*")))


def stored_fields(settings: Settings, scenario_id: str) -> dict[str, np.ndarray]:
    with session_scope(settings.database_url) as s:
        row = s.scalars(select(ScenarioObserved).where(ScenarioObserved.scenario_id == scenario_id)).one()
        return arrays_from_npz(row.fields_npz)


def plotly_array(value: Any) -> np.ndarray:
    """An array of plotly's figure JSON: a list, or the typed form {dtype, bdata (base64), shape}."""
    if isinstance(value, dict):
        import base64

        arr = np.frombuffer(base64.b64decode(value["bdata"]), dtype=np.dtype(value["dtype"]))
        shape = [int(x) for x in str(value.get("shape", len(arr))).split(",")]
        return arr.reshape(shape).astype(float)
    return np.array(value, dtype=float)


def test_separate_npy_files_create_the_corridor_and_its_observed_scenario(
    client: TestClient, api_settings: Settings, day: tuple[Path, Path]
) -> None:
    fields, params = day
    r = client.post("/api/v1/corridors", files=[*parts(fields), params_part(params)], data={"name": "I-24 WB 8:00"})
    assert r.status_code == 201, r.text
    corridor = r.json()
    assert corridor["n_segments"] == 14 and corridor["scenario_id"]
    assert corridor["length_km"] == pytest.approx(14 * 0.4)
    sc = client.get(f"/api/v1/scenarios/{corridor['scenario_id']}").json()
    assert sc["source"] == "observed" and sc["corridor_id"] == corridor["id"] and sc["name"] == "I-24 WB 8:00"
    assert sc["steps"] == 39 and sc["n_segments"] == 14  # 40 observed rows
    assert sc["observed"]["files"] == sorted(p.name for p in fields.iterdir())
    assert sc["observed"]["params"] == "params.json" and sc["observed"]["steps"] == 40
    # the scenario is the one `ccong run --observed` builds, and its observed fields are stored with it
    expected, observed = scenario_from_observed(fields, params)
    assert sc["scenario"] == expected.model_dump(mode="json") | {"name": "I-24 WB 8:00"}
    stored = stored_fields(api_settings, sc["id"])
    assert set(stored) == {"speed", "density", "flow"}
    for k, v in observed.items():
        np.testing.assert_array_equal(stored[k], v)
    assert corridor["definition"]["segments"] == sc["scenario"]["segments"]


def test_csv_files_and_a_zip_add_scenarios_to_an_existing_corridor(
    client: TestClient, api_settings: Settings, day: tuple[Path, Path]
) -> None:
    # the CSV example (observed.csv + cells.csv + meta.json, params.json beside them) zipped as a folder
    small = zip_bytes(SMALL, folder="observed-small")
    r = client.post("/api/v1/corridors", files={"observed": ("observed-small.zip", small, "application/zip")})
    assert r.status_code == 201, r.text
    small_corridor = r.json()
    assert small_corridor["n_segments"] == 5 and small_corridor["name"] == "small synthetic corridor (7 cells, 5 min)"
    # ... and the same day again as separate CSV parts on that corridor: same geometry, same parameters
    csv_parts = [p for p in parts(SMALL) if p[1][0] != "params.json"]
    r = client.post(f"/api/v1/corridors/{small_corridor['id']}/scenarios",
                    files=[*csv_parts, params_part(SMALL / "params.json")])
    assert r.status_code == 201, r.text
    assert r.json()["source"] == "observed" and r.json()["steps"] == 29  # 30 observed rows
    assert not [w for w in r.json()["warnings"] if "differ" in w]

    # the I-24 day: a corridor from its files, then the zip (as field 'file', with a README) on it
    fields, params = day
    i24 = client.post("/api/v1/corridors", files=[*parts(fields), params_part(params)]).json()
    (fields.parent / "README.md").write_text("not a field file: left out of the scenario")
    archive = zip_bytes(fields, folder="i24-8am") + b""
    with zipfile.ZipFile(io.BytesIO(archive), "a") as z:
        z.writestr("i24-8am/README.md", "ignored")
    r = client.post(f"/api/v1/corridors/{i24['id']}/scenarios",
                    files=[("file", ("i24-8am.zip", archive, "application/zip")), params_part(params, "p.json")])
    assert r.status_code == 201, r.text
    sc = client.get(f"/api/v1/scenarios/{r.json()['id']}").json()
    assert sc["observed"]["archive"] == "i24-8am.zip" and "README.md" not in sc["observed"]["files"]
    assert sc["name"] == json.loads(params.read_text())["name"]  # the name in the parameter file
    listed = client.get(f"/api/v1/corridors/{i24['id']}/scenarios").json()["items"]
    assert {s["source"] for s in listed} == {"observed"} and len(listed) == 2


def refused(client: TestClient, url: str, settings: Settings, agency_id: str, **kwargs: Any) -> dict[str, Any]:
    before, dirs = counts(settings, agency_id), leftover_dirs()
    r = client.post(url, **kwargs)
    assert r.status_code == 422, r.text
    assert counts(settings, agency_id) == before, "a refused upload wrote rows"
    assert leftover_dirs() == dirs, "a refused upload left its temporary directory"
    body: dict[str, Any] = r.json()
    assert "/tmp" not in body["message"] and "ccong-observed" not in body["message"], body["message"]
    return body


def test_refused_observed_uploads_name_the_file_and_write_nothing(
    client: TestClient, api_settings: Settings, agency: tuple[str, str], day: tuple[Path, Path], tmp_path: Path
) -> None:
    fields, params = day
    agency_id = agency[0]
    new = "/api/v1/corridors"

    # no parameters
    body = refused(client, new, api_settings, agency_id, files=parts(fields))
    assert body["errors"][0]["field"] == "params" and "ccong calibrate" in body["message"]

    # parameters for 13 segments, fields of 14
    data = json.loads(params.read_text())
    data["segments"] = data["segments"][:13]
    body = refused(client, new, api_settings, agency_id,
                   files=[*parts(fields), ("params", ("i24-params.json", json.dumps(data).encode(), "application/json"))])
    assert body["errors"][0]["field"] == "params"
    assert "i24-params.json" in body["message"] and "14 entries" in body["message"]

    # a damaged matrix, as parts and inside a zip
    broken = tmp_path / "broken"
    broken.mkdir()
    for p in fields.iterdir():
        (broken / p.name).write_bytes(p.read_bytes())
    (broken / "v_hat.npy").write_bytes((fields / "v_hat.npy").read_bytes()[:300])
    body = refused(client, new, api_settings, agency_id, files=[*parts(broken), params_part(params)])
    assert body["errors"][0]["field"] == "observed" and body["message"].startswith("v_hat.npy:")
    body = refused(client, new, api_settings, agency_id,
                   files=[("observed", ("day.zip", zip_bytes(broken), "application/zip")), params_part(params)])
    assert body["message"].startswith("day.zip: v_hat.npy:") and "numpy.save" in body["message"]
    # a gap in a matrix: the step (row) and the cell (column)
    v = np.load(fields / "v_hat.npy")
    v[3, 5] = np.nan
    np.save(broken / "v_hat.npy", v)
    body = refused(client, new, api_settings, agency_id, files=[*parts(broken), params_part(params)])
    assert "v_hat.npy, row 4, column '5'" in body["message"] and "interpolate" in body["message"]

    # zip members that point outside the archive
    for evil in ("../q_hat.npy", "/etc/q_hat.npy", "day/../../q_hat.npy"):
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w") as z:
            for p in fields.iterdir():
                z.write(p, p.name)
            z.writestr(evil, b"x")
        body = refused(client, new, api_settings, agency_id,
                       files=[("observed", ("evil.zip", buf.getvalue(), "application/zip")), params_part(params)])
        assert "evil.zip" in body["message"] and evil in body["message"] and "outside the archive" in body["message"]
    assert not (Path(tempfile.gettempdir()) / "q_hat.npy").exists()

    # a file that is no field file, a zip that is not one, a zip and parts at once
    body = refused(client, new, api_settings, agency_id,
                   files=[*parts(fields), ("observed", ("speeds.npy", b"x", "application/octet-stream")),
                          params_part(params)])
    assert "'speeds.npy' is not an observed-field file" in body["message"]
    body = refused(client, new, api_settings, agency_id,
                   files=[("observed", ("day.zip", b"not a zip", "application/zip")), params_part(params)])
    assert "day.zip: not a readable zip archive" in body["message"]

    # a step the cells are too short for (CFL): the scenario the two files make is invalid
    (broken / "v_hat.npy").write_bytes((fields / "v_hat.npy").read_bytes())
    (broken / "meta.json").write_text(json.dumps({"step_s": 20}))
    body = refused(client, new, api_settings, agency_id, files=[*parts(broken), params_part(params)])
    # the importer's message names the parameter file, the CFL limit and the fix (a shorter step, or capped v_free)
    assert "params.json" in body["message"] and "CFL" in body["message"] and "step" in body["message"]

    # an existing corridor of another geometry: the segment counts and the fix
    small = client.post(new, files={"observed": ("s.zip", zip_bytes(SMALL), "application/zip")}).json()
    body = refused(client, f"/api/v1/corridors/{small['id']}/scenarios", api_settings, agency_id,
                   files=[*parts(fields), params_part(params)])
    msg = body["message"]
    assert body["errors"][0]["field"] == "observed"
    assert "14 modelled segments" in msg and "has 5" in msg and "7 cells" in msg and "POST /api/v1/corridors" in msg


def test_an_archive_that_unpacks_past_the_upload_limit_is_refused(
    client: TestClient, api_settings: Settings, agency: tuple[str, str], day: tuple[Path, Path]
) -> None:
    fields, params = day
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("q_hat.npy", b"\0" * (api_settings.max_upload_bytes + 1))
    assert len(buf.getvalue()) < api_settings.max_upload_bytes // 100
    before = counts(api_settings, agency[0])
    r = client.post("/api/v1/corridors", files=[("observed", ("bomb.zip", buf.getvalue(), "application/zip")),
                                                params_part(params)])
    assert r.status_code == 413 and "bomb.zip" in r.json()["message"] and "CCONG_MAX_UPLOAD_BYTES" in r.json()["message"]
    assert counts(api_settings, agency[0]) == before


def test_an_analysis_of_an_observed_scenario_has_the_observed_fields_and_panel(
    client: TestClient, api_settings: Settings, day: tuple[Path, Path]
) -> None:
    from ccong.analysis.engine import run_analysis
    from ccong.analysis.options import AnalysisOptions
    from ccong.analysis.planner_metrics import planner_metrics

    fields, params = day
    corridor = client.post("/api/v1/corridors", files=[*parts(fields), params_part(params)]).json()
    r = client.post("/api/v1/analyses", json={"scenario_id": corridor["scenario_id"], "options": OPTIONS})
    assert r.status_code == 202, r.text
    aid = r.json()["id"]
    assert run_job(aid, api_settings.database_url, 1.0) == "succeeded"
    a = client.get(f"/api/v1/analyses/{aid}").json()
    assert a["status"] == "succeeded", a
    scenario, observed = scenario_from_observed(fields, params)
    direct = run_analysis(scenario, AnalysisOptions(**OPTIONS), observed=observed)
    assert a["result"]["controllable_congestion"] == direct.summary["controllable_congestion"]
    metrics = a["result"]["planner_metrics"]
    assert set(metrics) == {"observed", "uncontrolled", "controlled"}
    # the observed rows 1..T-1, as the model's states 1..T-1
    assert metrics["observed"] == pytest.approx(
        planner_metrics(scenario, observed["density"], observed["speed"], observed["flow"][1:]))

    # the time-space figure: observed | without control | with control, on one colour scale
    fig = client.get(f"/api/v1/analyses/{aid}/figures/time-space").json()
    heatmaps = [t for t in fig["data"] if t["type"] == "heatmap"]
    titles = [a["text"] for a in fig["layout"]["annotations"]]
    assert len(heatmaps) == 3 and titles[:3] == ["observed", "without control", "with speed-limit control"]
    assert len({(t["zmin"], t["zmax"]) for t in heatmaps}) == 1
    z = plotly_array(heatmaps[0]["z"])
    assert z.shape == (14, 40) and np.nanmax(z) == pytest.approx(observed["speed"].max())
    us = client.get(f"/api/v1/analyses/{aid}/figures/time-space?units=us").json()
    z_us = plotly_array([t for t in us["data"] if t["type"] == "heatmap"][0]["z"])
    assert np.nanmax(z_us) == pytest.approx(observed["speed"].max() / 1.609344)


def test_migration_0003_matches_the_models_and_goes_down_and_up(pg_url: str) -> None:
    from alembic import command
    from ccong_testkit.service import migrated_database
    from sqlalchemy import inspect

    with migrated_database("ccong_mig") as (engine, cfg):
        command.downgrade(cfg, "0002")
        assert "scenario_observed" not in inspect(engine).get_table_names()
        command.upgrade(cfg, "head")
        assert "scenario_observed" in inspect(engine).get_table_names()
