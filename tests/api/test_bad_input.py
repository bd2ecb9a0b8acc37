"""Hand-made bad input on real PostgreSQL (+ Redis): each answers 4xx with the standard error body naming the
field, never a 500. Huge integers, deep nesting, oversized CSV fields, NUL characters anywhere text reaches
the database, lax types and meaningless magnitudes, and the messages that used to mislead."""

from __future__ import annotations

import json
from typing import Any

import pytest
from fastapi.testclient import TestClient
from fixtures.observed import SMALL
from test_resources import corridor_body, series_body

pytestmark = pytest.mark.service
SHORT = {"np": 10, "nc": 5}
JSON = {"content-type": "application/json"}


def refused(r: Any, status: int, field: str | None = None, words: str = "") -> dict[str, Any]:
    """The standard error body: a message, and errors naming the field."""
    assert r.status_code == status, (r.status_code, r.text[:1000])
    body = r.json()
    assert isinstance(body["message"], str) and body["message"], body
    assert body["errors"] and all(e["field"] for e in body["errors"]), body
    if field is not None:
        assert any(e["field"] == field for e in body["errors"]), (field, body)
    assert words in body["message"], (words, body["message"])
    return body  # type: ignore[no-any-return]


def test_a_5000_digit_integer_is_refused_naming_the_field(client: TestClient) -> None:
    huge = "9" * 5000
    raw = json.dumps(corridor_body()).replace('"step_s": 10.0', f'"step_s": {huge}', 1)
    assert huge in raw
    refused(client.post("/api/v1/corridors", content=raw, headers=JSON), 422, "step_s", "5000 digits")
    raw = '{"builtin": "synthetic-bottleneck", "options": {"np": ' + huge + "}}"
    refused(client.post("/api/v1/analyses", content=raw, headers=JSON), 422, "options.np", "5000 digits")
    raw = '{"builtin": "synthetic-bottleneck", "values": [' + huge + "]}"
    refused(client.post("/api/v1/sweeps", content=raw, headers=JSON), 422, "values[0]", "5000 digits")
    # the connection is still usable afterwards
    assert client.get("/api/v1/corridors").status_code == 200


def test_json_nested_100000_deep_is_refused(client: TestClient) -> None:
    deep = "[" * 100_000 + "]" * 100_000
    refused(client.post("/api/v1/corridors", content=deep, headers=JSON), 422, "body", "nested")
    refused(client.post("/api/v1/analyses", content=deep, headers=JSON), 422, "body", "nested")
    moderately = '{"builtin": "synthetic-bottleneck", "label": ' + "[" * 40 + "]" * 40 + "}"
    refused(client.post("/api/v1/analyses", content=moderately, headers=JSON), 422, None, "nested")


def test_a_params_file_nested_100000_deep_is_refused(client: TestClient) -> None:
    files = [("observed", (n, (SMALL / n).read_bytes(), "application/octet-stream"))
             for n in ("observed.csv", "cells.csv", "meta.json")]
    deep = b'{"format": ' + b"[" * 100_000 + b"]" * 100_000 + b"}"
    r = client.post("/api/v1/corridors", files=[*files, ("params", ("p.json", deep, "application/json"))])
    refused(r, 422, "params", "p.json")


def test_a_nan_in_the_params_file_is_named_as_such(client: TestClient) -> None:
    params = (SMALL / "params.json").read_text()
    assert '"tau_s": ' in params
    bad = json.loads(params)
    first = bad["segments"][0] if isinstance(bad.get("segments"), list) else None
    assert first is not None and "tau_s" in first, "examples/observed-small/params.json has segments[].tau_s"
    text = json.dumps(bad).replace(f'"tau_s": {json.dumps(first["tau_s"])}', '"tau_s": NaN', 1)
    files = [("observed", (n, (SMALL / n).read_bytes(), "application/octet-stream"))
             for n in ("observed.csv", "cells.csv", "meta.json")]
    r = client.post("/api/v1/corridors", files=[*files, ("params", ("p.json", text.encode(), "application/json"))])
    body = refused(r, 422, "params", "NaN")
    assert "tau_s" in body["message"] and "valid list" not in body["message"], body


def test_a_csv_field_above_131072_bytes_is_refused(client: TestClient) -> None:
    from pathlib import Path

    segs = (Path(__file__).resolve().parents[2] / "examples" / "corridor-segments.csv").read_text()
    lines = segs.splitlines()
    lines[-1] = lines[-1] + ',"' + "x" * 200_000 + '"'
    r = client.post("/api/v1/corridors", files={"file": ("segs.csv", "\n".join(lines).encode(), "text/csv")})
    refused(r, 422, "file")


def test_a_csv_with_too_many_rows_is_refused_before_it_is_parsed(client: TestClient) -> None:
    from pathlib import Path

    segs = (Path(__file__).resolve().parents[2] / "examples" / "corridor-segments.csv").read_text().splitlines()
    table = "\n".join(segs[:2] + [segs[-1]] * 5000).encode()
    refused(client.post("/api/v1/corridors", files={"file": ("segs.csv", table, "text/csv")}), 422, "segments",
            "limit is")


@pytest.mark.parametrize(
    ("where", "field"),
    [("name", "name"), ("segments[0] key", "segments[0]"), ("control zone value", "control_zone")],
)
def test_nul_characters_in_json_never_reach_postgresql(client: TestClient, where: str, field: str) -> None:
    body = corridor_body()
    if where == "name":
        body["name"] = "I-24\x00WB"
    elif where == "segments[0] key":
        body["segments"][0]["bad\x00key"] = 1
    else:
        body["control_zone"] = "\x00"
    r = client.post("/api/v1/corridors", json=body)
    assert r.status_code == 422, r.text
    assert r.json()["errors"][0]["field"].startswith(field), r.json()


def test_nul_characters_anywhere_else_answer_422(client: TestClient) -> None:
    refused(client.post("/api/v1/analyses", json={"builtin": "synthetic-bottleneck", "label": "a\x00b",
                                                  "options": SHORT}), 422, "label", "NUL")
    refused(client.post("/api/v1/analyses", json={"scenario_id": "ab\x00cd"}), 422, "scenario_id", "NUL")
    refused(client.post("/api/v1/sweeps", json={"scenario_id": "\x00", "values": [1.0]}), 422, "scenario_id")
    for path in ("/api/v1/corridors/ab%00cd", "/api/v1/scenarios/%00", "/api/v1/analyses/x%00y",
                 "/api/v1/analyses/x%00y/figures/time-space", "/api/v1/sweeps/%00", "/api/v1/corridors/%00/scenarios"):
        refused(client.get(path), 422, "path", "NUL")
    refused(client.post("/api/v1/analyses/a%00/cancel"), 422, "path")
    refused(client.get("/api/v1/analyses?sweep_id=a%00b"), 422, "sweep_id", "NUL")
    refused(client.get("/api/v1/analyses/x/figures/time-space?units=%00"), 422, "units")
    corridor = client.post("/api/v1/corridors", json=corridor_body()).json()
    refused(client.post(f"/api/v1/corridors/{corridor['id']}/scenarios",
                        json=series_body() | {"name": "pm\x00"}), 422, "name", "NUL")
    # multipart: the form's name, a file's name, and meta.json
    files = [("observed", (n, (SMALL / n).read_bytes(), "application/octet-stream"))
             for n in ("observed.csv", "cells.csv", "meta.json")]
    params = ("params", ("params.json", (SMALL / "params.json").read_bytes(), "application/json"))
    r = client.post("/api/v1/corridors", files=[*files, params], data={"name": "day\x00one"})
    refused(r, 422, "name", "NUL")
    meta = json.loads((SMALL / "meta.json").read_text())
    meta["note"] = "sensor\x00 7"
    files[2] = ("observed", ("meta.json", json.dumps(meta).encode(), "application/json"))
    refused(client.post("/api/v1/corridors", files=[*files, params]), 422, "observed", "NUL")
    # nothing of the above was stored, and the service still answers
    assert client.get("/api/v1/corridors").status_code == 200


def test_a_nul_inside_a_csv_cell_is_refused_naming_the_row_and_column(client: TestClient) -> None:
    """A NUL in a cell no importer reads (the segment table's 'segment' column, the series' comment) was
    stored (201); it is refused like a NUL anywhere else, naming the row and the column."""
    from pathlib import Path

    examples = Path(__file__).resolve().parents[2] / "examples"
    segs = (examples / "corridor-segments.csv").read_text()
    series = (examples / "corridor-series.csv").read_text()
    lines = segs.splitlines()
    lines[3] = lines[3].replace("1,", "1\x00,", 1)  # segment 1's id: the third line of data after the header
    bad = "\n".join(lines).encode()
    for files in ({"file": ("segs.csv", bad, "text/csv")},
                  {"file": ("segs.csv", bad, "text/csv"), "series": ("series.csv", series.encode(), "text/csv")}):
        body = refused(client.post("/api/v1/corridors", files=files), 422, "file", "NUL")
        assert "segs.csv, row 2, column 'segment'" in body["message"], body["message"]
    commented = series.replace("# one row per step", "# one row\x00 per step", 1).encode()
    r = client.post("/api/v1/corridors", files={"file": ("segs.csv", segs.encode(), "text/csv"),
                                                "series": ("series.csv", commented, "text/csv")})
    assert "line 1, a comment" in refused(r, 422, "series", "NUL")["message"]
    sc = json.loads(client.post("/api/v1/corridors", files={"file": ("segs.csv", segs.encode(), "text/csv"),
                                                             "series": ("series.csv", series.encode(), "text/csv")}
                                ).text)["scenario_id"]
    plan = b"150,150\n150,1\x0050\n"
    body = refused(client.post(f"/api/v1/scenarios/{sc}/evaluations", content=plan,
                               headers={"content-type": "text/csv"}), 422, "file", "NUL")
    assert "line 2, column 2" in body["message"], body["message"]
    assert client.get("/api/v1/corridors").json()["total"] == 1  # only the good upload was stored


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"v_free_kmh": 5e-324}, "segments[0].v_free_kmh"),
        ({"tau_s": 1e-300}, "segments[0].tau_s"),
        ({"lanes": "3"}, "segments[0].lanes"),
        ({"lanes": True}, "segments[0].lanes"),
        ({"length_km": 1e-9}, "segments[0].length_km"),
    ],
)
def test_segment_values_need_the_right_type_and_a_physical_range(
        client: TestClient, change: dict[str, Any], field: str) -> None:
    body = corridor_body()
    body["segments"][0].update(change)
    refused(client.post("/api/v1/corridors", json=body), 422, field)


def test_other_lax_types_are_refused(client: TestClient) -> None:
    body = corridor_body()
    body["control_zone"]["last_segment"] = False
    refused(client.post("/api/v1/corridors", json=body), 422, "control_zone.last_segment")
    full = corridor_body() | {"steps": 2, "demand_veh_h": [False, 1000.0]}
    refused(client.post("/api/v1/corridors", json=full), 422, "demand_veh_h[0]")
    corridor = client.post("/api/v1/corridors", json=corridor_body()).json()
    r = client.post(f"/api/v1/corridors/{corridor['id']}/scenarios", json={"steps": "3", "demand_veh_h": [1, 2, 3]})
    refused(r, 422, "steps")
    refused(client.post("/api/v1/analyses", json={"builtin": "synthetic-bottleneck", "options": {"np": True}}),
            422, "options.np")
    refused(client.post("/api/v1/analyses", json={"builtin": "synthetic-bottleneck", "steps": "20"}), 422, "steps")
    refused(client.post("/api/v1/sweeps", json={"builtin": "synthetic-bottleneck", "values": [True]}), 422,
            "values[0]")


def test_1e400_says_it_overflows(client: TestClient) -> None:
    r = client.post("/api/v1/analyses", content=b'{"builtin": "synthetic-bottleneck", "peak_demand_veh_h": 1e400}',
                    headers=JSON)
    body = refused(r, 422, "peak_demand_veh_h", "overflows")
    assert "less than or equal" not in body["message"]


def test_json_syntax_errors_answer_400_everywhere(client: TestClient) -> None:
    corridor = client.post("/api/v1/corridors", json=corridor_body()).json()
    for path in ("/api/v1/corridors", "/api/v1/analyses", "/api/v1/sweeps", f"/api/v1/corridors/{corridor['id']}/scenarios"):
        refused(client.post(path, content=b'{"builtin": ', headers=JSON), 400, "body", "not valid JSON")


def test_options_and_405_name_the_methods_a_path_has(client: TestClient) -> None:
    r = client.options("/api/v1/sweeps")
    assert r.status_code == 204 and {"GET", "POST"} <= set(r.headers["allow"].replace(" ", "").split(",")), r.headers
    for path, methods in [("/api/v1/corridors", {"GET", "POST"}), ("/api/v1/analyses", {"GET", "POST"}),
                          ("/api/v1/corridors/x/scenarios", {"GET", "POST"}), ("/api/v1/analyses/x/cancel", {"POST"})]:
        allow = set(client.options(path).headers["allow"].replace(" ", "").split(","))
        assert methods <= allow, (path, allow)
        r = client.put(path, json={})
        assert r.status_code == 405 and methods <= set(r.headers["allow"].replace(" ", "").split(",")), (path, r.text)
        refused(r, 405, "method")


def test_unknown_query_parameters_are_refused(client: TestClient) -> None:
    refused(client.get("/api/v1/analyses?statu=queued"), 422, "statu", "unknown query parameter")
    refused(client.get("/api/v1/corridors?limit=5&ofset=2"), 422, "ofset")
    assert client.get("/api/v1/corridors?limit=5&offset=0").status_code == 200


def test_a_cancelled_analysis_figure_does_not_say_to_wait(client: TestClient) -> None:
    aid = client.post("/api/v1/analyses", json={"builtin": "synthetic-bottleneck", "steps": 20,
                                                "options": SHORT}).json()["id"]
    queued = refused(client.get(f"/api/v1/analyses/{aid}/figures/time-space"), 409, "analysis_id", "poll")
    assert "queued" in queued["message"]
    assert client.post(f"/api/v1/analyses/{aid}/cancel").status_code == 200
    body = refused(client.get(f"/api/v1/analyses/{aid}/figures/time-space"), 409, "analysis_id", "cancelled")
    assert "poll" not in body["message"] and "submit it again" in body["message"]


def test_large_uploads_parsed_in_the_parsing_process_are_refused_the_same_way(client: TestClient) -> None:
    from ccong.api.http.offload import PROCESS_BYTES

    body = corridor_body() | {"steps": 8000, "demand_veh_h": [3000.5] * 8000}
    body["segments"][0]["lanes"] = "3"
    padded = json.dumps(body | {"on_ramps": [{"segment": 1, "inflow_veh_h": [100.25] * 8000}] * 4}).encode()
    assert len(padded) >= PROCESS_BYTES
    refused(client.post("/api/v1/corridors", content=padded, headers=JSON), 422, "segments[0].lanes")
    body["segments"][0]["lanes"] = 3
    ok = json.dumps(body | {"on_ramps": [{"segment": 1, "inflow_veh_h": [100.25] * 8000}] * 4}).encode()
    r = client.post("/api/v1/corridors", content=ok, headers=JSON)
    assert r.status_code == 201 and r.json()["scenario_id"], r.text[:500]
    scenario = client.get(f"/api/v1/scenarios/{r.json()['scenario_id']}").json()
    assert scenario["steps"] == 8000 and scenario["n_segments"] == len(body["segments"])
    assert scenario["scenario"]["on_ramps"][0]["inflow_veh_h"] == [100.25] * 8000  # the text the process encoded


def test_a_large_json_bodys_strict_parse_refuses_from_the_upload_process(client: TestClient) -> None:
    """Bodies of 64 kB and more are checked strictly in the upload process (ccong.api.http.offload): its
    refusals cross back with their status, message and field, as the in-process check gives them."""
    from ccong.api.http.offload import PROCESS_BYTES

    body = corridor_body() | {"steps": 8000, "demand_veh_h": [3000.5] * 8000}
    text = json.dumps(body)
    assert len(text) >= PROCESS_BYTES
    refused(client.post("/api/v1/corridors", content=text[:-1].encode(), headers=JSON), 400, "body")
    huge = text.replace("3000.5", "1e999", 1)  # a number no float holds: 422 naming where it is
    refused(client.post("/api/v1/corridors", content=huge.encode(), headers=JSON), 422, "demand_veh_h[0]")
    nul = json.dumps(body | {"name": "wide\x00day"})
    refused(client.post("/api/v1/corridors", content=nul.encode(), headers=JSON), 422, "name", "NUL")


def test_a_large_scenario_on_a_corridor_is_stored_from_the_upload_process(client: TestClient) -> None:
    """A scenario JSON of 64 kB and more on an existing corridor: validated, checked, warned about and
    encoded in the upload process; the answer and the stored scenario are what a small one gives."""
    from ccong.api.http.offload import PROCESS_BYTES

    corridor = client.post("/api/v1/corridors", json=corridor_body()).json()
    series = {"steps": 8600, "demand_veh_h": [3000.25] * 8600, "name": "long day"}
    assert len(json.dumps(series)) >= PROCESS_BYTES
    r = client.post(f"/api/v1/corridors/{corridor['id']}/scenarios", json=series)
    assert r.status_code == 201, r.text[:500]
    out = r.json()
    stored = client.get(f"/api/v1/scenarios/{out['id']}").json()
    assert (out["steps"], out["name"], out["n_segments"]) == (8600, "long day", stored["n_segments"])
    assert out["warnings"] == stored["warnings"] and out["created_at"] == stored["created_at"]
    assert stored["scenario"]["demand_veh_h"] == [3000.25] * 8600
    small = client.post(f"/api/v1/corridors/{corridor['id']}/scenarios",
                        json=series | {"steps": 80, "demand_veh_h": [3000.5] * 80}).json()
    assert small.keys() == out.keys()
    refused(client.post(f"/api/v1/corridors/{corridor['id']}/scenarios",
                        json=series | {"steps": 100_000, "demand_veh_h": [3000.5] * 100_000}), 422, "steps", "limit")
