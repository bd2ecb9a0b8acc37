"""REST resources on real PostgreSQL + Redis: corridors, scenarios, analyses (queued), sweeps, errors,
tenancy. No worker runs here: jobs are checked in the broker's queue."""

from __future__ import annotations

import json
from typing import Any

import pytest
import redis
from fastapi.testclient import TestClient

from ccong.api.app import create_app
from ccong.api.schemas.corridors import CORRIDOR_FIELDS
from ccong.builtin import synthetic_bottleneck
from ccong.db.migrate import NotMigrated
from ccong.settings import Settings

pytestmark = pytest.mark.service
SHORT = {"np": 10, "nc": 5}


def corridor_body(name: str = "I-test NB") -> dict[str, Any]:
    s = synthetic_bottleneck(5500, steps=40).model_dump(mode="json")
    body = {k: v for k, v in s.items() if k in CORRIDOR_FIELDS}
    body["name"] = name
    return body


def series_body(steps: int = 40, demand: float = 4500.0) -> dict[str, Any]:
    return {"name": "am peak", "steps": steps, "demand_veh_h": [demand] * steps}


def queued_ids(settings: Settings) -> list[str]:
    """Analysis ids in the broker's queue (the Celery message bodies)."""
    client = redis.Redis.from_url(settings.broker_url or "")
    ids = []
    for raw in client.lrange(settings.queue_name, 0, -1):  # type: ignore[union-attr]
        msg = json.loads(raw)
        ids.append(msg["headers"]["argsrepr"].strip("[]()',\" "))
    return ids


def test_healthz_reports_database_and_broker(anonymous: TestClient) -> None:
    r = anonymous.get("/healthz")
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["database"]["ok"] and body["database"]["dialect"] == "postgresql"
    assert body["broker"] == body["broker"] | {"ok": True, "kind": "redis"}
    assert body["mode"] == "production"


def test_requests_without_a_valid_key_are_refused(anonymous: TestClient) -> None:
    r = anonymous.get("/api/v1/corridors")
    assert r.status_code == 401
    assert "Bearer" in r.json()["message"]
    r = anonymous.get("/api/v1/corridors", headers={"Authorization": "Bearer not-a-key"})
    assert r.status_code == 401 and "unknown" in r.json()["message"]


def test_corridor_json_roundtrip(client: TestClient) -> None:
    body = corridor_body()
    r = client.post("/api/v1/corridors", json=body)
    assert r.status_code == 201, r.text
    out = r.json()
    assert out["n_segments"] == len(body["segments"])
    assert out["length_km"] == pytest.approx(sum(s["length_km"] for s in body["segments"]))
    got = client.get(f"/api/v1/corridors/{out['id']}").json()
    assert got["definition"] == out["definition"]
    assert got["definition"]["segments"] == body["segments"]
    page = client.get("/api/v1/corridors").json()
    assert out["id"] in [c["id"] for c in page["items"]] and page["total"] >= 1 and page["offset"] == 0


def test_corridor_file_upload_of_a_full_scenario(client: TestClient) -> None:
    scenario = synthetic_bottleneck(6000, steps=30)
    data = json.dumps(scenario.model_dump(mode="json")).encode()
    r = client.post("/api/v1/corridors", files={"file": ("case.json", data, "application/json")})
    assert r.status_code == 201, r.text
    out = r.json()
    assert out["scenario_id"]
    stored = client.get(f"/api/v1/scenarios/{out['scenario_id']}").json()
    assert stored["scenario"] == scenario.model_dump(mode="json")
    assert stored["corridor_id"] == out["id"]


def test_corridor_upload_as_csv_tables(client: TestClient) -> None:
    from pathlib import Path

    examples = Path(__file__).resolve().parents[2] / "examples"
    segs = (examples / "corridor-segments.csv").read_bytes()
    series = (examples / "corridor-series.csv").read_bytes()
    r = client.post("/api/v1/corridors", files={"file": ("corridor-segments.csv", segs, "text/csv"),
                                                "series": ("corridor-series.csv", series, "text/csv")})
    assert r.status_code == 201, r.text
    out = r.json()
    stored = client.get(f"/api/v1/scenarios/{out['scenario_id']}").json()["scenario"]
    assert len(stored["segments"]) == len(segs.decode().strip().splitlines()) - 2  # comment + header
    assert stored["segments"][0]["v_free_kmh"] == pytest.approx(68.35 * 1.609344)
    only_geometry = client.post("/api/v1/corridors", files={"file": ("corridor-segments.csv", segs, "text/csv")})
    assert only_geometry.status_code == 201 and only_geometry.json()["scenario_id"] is None
    bad = segs.decode().replace("0,400,3,68.35", "0,400,3,fast", 1).encode()
    r = client.post("/api/v1/corridors", files={"file": ("corridor-segments.csv", bad, "text/csv")})
    assert r.status_code == 422
    msg = r.json()["message"]
    assert "corridor-segments.csv" in msg and "row 1" in msg and "v_free_mph" in msg


def test_invalid_corridor_names_the_field_and_the_fix(client: TestClient) -> None:
    body = corridor_body()
    body["segments"][3]["length_km"] = 0.1  # 0.1 km per 10 s step = 36 km/h < v_free
    r = client.post("/api/v1/corridors", json=body)
    assert r.status_code == 422
    msg = r.json()["message"]
    assert "segments[3]" in msg and "CFL" in msg and "shorter step" in msg
    body = corridor_body()
    body["lane_count"] = 4
    r = client.post("/api/v1/corridors", json=body)
    assert r.status_code == 422
    assert r.json()["errors"][0]["field"] == "lane_count"
    r = client.post("/api/v1/corridors", content=b"{not json", headers={"content-type": "application/json"})
    assert r.status_code == 400 and "JSON" in r.json()["message"]  # not JSON at all: 400 on every endpoint


def test_scenario_on_a_corridor(client: TestClient) -> None:
    corridor = client.post("/api/v1/corridors", json=corridor_body()).json()
    r = client.post(f"/api/v1/corridors/{corridor['id']}/scenarios", json=series_body())
    assert r.status_code == 201, r.text
    sc = r.json()
    assert sc["steps"] == 40 and sc["corridor_id"] == corridor["id"]
    assert sc["id"] in [s["id"] for s in client.get(f"/api/v1/corridors/{corridor['id']}/scenarios").json()["items"]]
    bad = series_body()
    bad["demand_veh_h"] = bad["demand_veh_h"][:-1]
    r = client.post(f"/api/v1/corridors/{corridor['id']}/scenarios", json=bad)
    assert r.status_code == 422
    assert "demand_veh_h" in r.json()["message"] and "one value per step" in r.json()["message"]
    r = client.post(f"/api/v1/corridors/{corridor['id']}/scenarios",
                    files={"file": ("series.json", json.dumps(series_body(20)).encode(), "application/json")})
    assert r.status_code == 201 and r.json()["steps"] == 20


def test_analysis_is_queued_and_enqueued_after_commit(client: TestClient, api_settings: Settings) -> None:
    r = client.post("/api/v1/analyses", json={"builtin": "synthetic-bottleneck", "peak_demand_veh_h": 5600,
                                              "steps": 40, "options": SHORT})
    assert r.status_code == 202, r.text
    assert r.json()["status"] == "queued"
    aid = r.json()["id"]
    assert r.headers["location"] == f"/api/v1/analyses/{aid}"
    assert aid in queued_ids(api_settings)
    a = client.get(f"/api/v1/analyses/{aid}").json()
    assert a["status"] == "queued" and a["options"]["np"] == 10 and a["result"] is None
    assert a["progress"]["windows_done"] == 0 and a["attempts"] == 0
    assert aid in [x["id"] for x in client.get("/api/v1/analyses?status=queued").json()["items"]]


def test_analysis_of_a_stored_scenario(client: TestClient, api_settings: Settings) -> None:
    corridor = client.post("/api/v1/corridors", json=corridor_body()).json()
    sc = client.post(f"/api/v1/corridors/{corridor['id']}/scenarios", json=series_body()).json()
    r = client.post("/api/v1/analyses", json={"scenario_id": sc["id"], "options": SHORT})
    assert r.status_code == 202
    assert client.get(f"/api/v1/analyses/{r.json()['id']}").json()["scenario_id"] == sc["id"]
    assert r.json()["id"] in queued_ids(api_settings)


@pytest.mark.parametrize(
    ("body", "field", "words"),
    [
        ({"builtin": "synthetic-bottleneck", "options": {"np": 3, "nc": 5}}, "options", "control horizon"),
        ({"builtin": "synthetic-bottleneck", "options": {"solver": "x"}}, "options.solver", "unknown field"),
        ({"builtin": "nope"}, "builtin", "synthetic-bottleneck"),
        ({"options": SHORT}, "body", "exactly one of scenario_id"),
        ({"scenario_id": "abc", "peak_demand_veh_h": 5000}, "body", "builtin scenario only"),
        ({"builtin": "synthetic-bottleneck", "peak_demand_veh_h": -1}, "peak_demand_veh_h", "greater than"),
    ],
)
def test_bad_analysis_bodies_name_the_field(client: TestClient, body: dict[str, Any], field: str, words: str) -> None:
    r = client.post("/api/v1/analyses", json=body)
    assert r.status_code == 422, r.text
    errs = r.json()["errors"]
    assert any(e["field"] == field and words in e["message"] for e in errs), errs


def test_unknown_ids_answer_404(client: TestClient) -> None:
    for path in ("/api/v1/analyses/nope", "/api/v1/corridors/nope", "/api/v1/sweeps/nope", "/api/v1/scenarios/nope",
                 "/api/v1/analyses/nope/figures/time-space", "/api/v1/sweeps/nope/figures/delay-bars"):
        r = client.get(path)
        assert r.status_code == 404, path
        assert "nope" in r.json()["message"]
    assert client.post("/api/v1/analyses/nope/cancel").status_code == 404
    assert client.post("/api/v1/corridors/nope/scenarios", json=series_body()).status_code == 404
    r = client.post("/api/v1/analyses", json={"scenario_id": "nope", "options": SHORT})
    assert r.status_code == 404 and r.json()["errors"][0]["field"] == "scenario_id"


def test_a_mistyped_path_names_itself_and_the_resources(client: TestClient) -> None:
    for path in ("/api/v1/", "/api/v1/analysis", "/api/v2/analyses"):
        r = client.get(path)
        assert r.status_code == 404, path
        body = r.json()
        assert body["errors"][0]["field"] == "path"
        assert path in body["message"] and "/api/v1/analyses" in body["message"] and "/docs" in body["message"]


def test_another_agency_sees_nothing(client: TestClient, other_client: TestClient) -> None:
    corridor = client.post("/api/v1/corridors", json=corridor_body()).json()
    sc = client.post(f"/api/v1/corridors/{corridor['id']}/scenarios", json=series_body()).json()
    aid = client.post("/api/v1/analyses", json={"scenario_id": sc["id"], "options": SHORT}).json()["id"]
    sweep = client.post("/api/v1/sweeps", json={"builtin": "synthetic-bottleneck", "steps": 40,
                                                "values": [5000], "options": SHORT}).json()
    for path in (f"/api/v1/corridors/{corridor['id']}", f"/api/v1/scenarios/{sc['id']}",
                 f"/api/v1/analyses/{aid}", f"/api/v1/sweeps/{sweep['id']}",
                 f"/api/v1/corridors/{corridor['id']}/scenarios"):
        assert other_client.get(path).status_code == 404, path
        assert client.get(path).status_code == 200, path
    assert other_client.post(f"/api/v1/analyses/{aid}/cancel").status_code == 404
    r = other_client.post("/api/v1/analyses", json={"scenario_id": sc["id"], "options": SHORT})
    assert r.status_code == 404
    assert other_client.get("/api/v1/corridors").json() == {"items": [], "total": 0, "limit": 100, "offset": 0}
    assert other_client.get("/api/v1/analyses").json()["items"] == []
    assert client.get(f"/api/v1/analyses/{aid}").json()["status"] == "queued"


def test_cancel_a_queued_analysis(client: TestClient) -> None:
    aid = client.post("/api/v1/analyses", json={"builtin": "synthetic-bottleneck", "steps": 40,
                                                "options": SHORT}).json()["id"]
    r = client.post(f"/api/v1/analyses/{aid}/cancel")
    assert r.status_code == 200 and r.json()["status"] == "cancelled"
    assert client.get(f"/api/v1/analyses/{aid}").json()["status"] == "cancelled"
    r = client.post(f"/api/v1/analyses/{aid}/cancel")
    assert r.status_code == 409 and "already ended" in r.json()["message"]


def test_peak_sweep_makes_one_analysis_per_value(client: TestClient, api_settings: Settings) -> None:
    peaks = [5100.0, 5600.0, 6100.0]
    r = client.post("/api/v1/sweeps", json={"builtin": "synthetic-bottleneck", "steps": 40, "values": peaks,
                                            "options": SHORT})
    assert r.status_code == 202, r.text
    sweep = r.json()
    assert sweep["status"] == "queued" and sweep["parameter"] == "peak_demand_veh_h"
    assert [row["peak_demand_veh_h"] for row in sweep["table"]] == peaks
    assert set(sweep["analyses"]) <= set(queued_ids(api_settings))
    for row in sweep["table"]:
        a = client.get(f"/api/v1/analyses/{row['analysis_id']}").json()
        sc = client.get(f"/api/v1/scenarios/{a['scenario_id']}").json()["scenario"]
        assert max(sc["demand_veh_h"]) == row["value"] and a["sweep_id"] == sweep["id"]
    assert client.get(f"/api/v1/sweeps/{sweep['id']}").json()["table"] == sweep["table"]
    assert sweep["id"] in [s["id"] for s in client.get("/api/v1/sweeps").json()["items"]]


def test_constraint_sweep_sets_the_constraint(client: TestClient) -> None:
    corridor = client.post("/api/v1/corridors", json=corridor_body()).json()
    sc = client.post(f"/api/v1/corridors/{corridor['id']}/scenarios", json=series_body()).json()
    r = client.post("/api/v1/sweeps", json={"scenario_id": sc["id"], "parameter": "min_speed_limit_kmh",
                                            "values": [20, 40], "options": SHORT})
    assert r.status_code == 202, r.text
    for row in r.json()["table"]:
        a = client.get(f"/api/v1/analyses/{row['analysis_id']}").json()
        assert a["options"]["constraints"]["min_speed_limit_kmh"] == row["value"]
        assert a["scenario_id"] == sc["id"]
    r = client.post("/api/v1/sweeps", json={"builtin": "synthetic-bottleneck", "parameter": "min_speed_limit_kmh",
                                            "values": [20, 400], "options": SHORT})
    assert r.status_code == 422
    assert r.json()["errors"][0]["field"] == "values[1]" and "150" in r.json()["message"]
    r = client.post("/api/v1/sweeps", json={"builtin": "synthetic-bottleneck", "parameter": "hold_steps",
                                            "values": [2.5], "options": SHORT})
    assert r.status_code == 422 and "whole numbers" in r.json()["message"]


def test_production_refuses_an_unmigrated_database(redis_url: str) -> None:
    from fixtures.service import create_database, drop_database

    url = create_database("ccong_unmigrated")
    try:
        with pytest.raises(NotMigrated, match="alembic upgrade head"):
            create_app(Settings(database_url=url, broker_url=redis_url))
    finally:
        drop_database(url)


def test_openapi_documents_the_upload_bodies(anonymous: TestClient) -> None:
    spec = anonymous.get("/openapi.json").json()
    body = spec["paths"]["/api/v1/corridors"]["post"]["requestBody"]["content"]
    assert set(body) == {"application/json", "multipart/form-data"}
    assert "CorridorIn" in spec["components"]["schemas"] and "SegmentIn" in spec["components"]["schemas"]
    assert "/api/v1/decision-chart" in spec["paths"]


def test_peak_sweep_of_a_stored_scenario_scales_its_demand(client: TestClient) -> None:
    corridor = client.post("/api/v1/corridors", json=corridor_body()).json()
    series = series_body()
    series["demand_veh_h"] = [3000.0] * 10 + [5000.0] * 20 + [3000.0] * 10
    sc = client.post(f"/api/v1/corridors/{corridor['id']}/scenarios", json=series).json()
    r = client.post("/api/v1/sweeps", json={"scenario_id": sc["id"], "values": [5500, 6000], "options": SHORT})
    assert r.status_code == 202, r.text
    for row in r.json()["table"]:
        a = client.get(f"/api/v1/analyses/{row['analysis_id']}").json()
        demand = client.get(f"/api/v1/scenarios/{a['scenario_id']}").json()["scenario"]["demand_veh_h"]
        assert max(demand) == pytest.approx(row["value"])
        assert demand[0] / max(demand) == pytest.approx(3000.0 / 5000.0)
