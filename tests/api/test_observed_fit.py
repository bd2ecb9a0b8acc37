"""An observed scenario carries its fit report (the uncontrolled model against the uploaded day), as
`ccong simulate --observed` prints it, so a planner sees how good the model is before its result."""

from __future__ import annotations

from pathlib import Path

import pytest
from ccong_testkit.observed import parts, truncated_i24
from fastapi.testclient import TestClient

from ccong.calibration.fit import fit_report
from ccong.io.observed import load_observed
from ccong.io.params import load_params

pytestmark = pytest.mark.service


def test_the_scenario_of_an_observed_day_reports_its_fit(client: TestClient, tmp_path: Path) -> None:
    fields, params = truncated_i24(tmp_path)
    r = client.post("/api/v1/corridors", files=[*parts(fields), ("params", ("p.json", params.read_bytes(),
                                                                             "application/json"))])
    assert r.status_code == 201, r.text
    sc = client.get(f"/api/v1/scenarios/{r.json()['scenario_id']}").json()
    got = sc["observed"]["fit_report"]
    expected, _ = fit_report(load_observed(fields), load_params(params))
    for key in ("tts_error", "mape_speed", "mape_density", "tts_observed_veh_h", "tts_simulated_veh_h"):
        assert got[key] == pytest.approx(expected[key])
    assert len(got["segment_mape_speed"]) == sc["n_segments"]
    assert got["stability"]["tried"] == expected["stability"]["tried"] == 178  # 14 x 6 x 2, 5 ramps x 2
    assert got["stability"]["stable"] is expected["stability"]["stable"]


def test_a_npy_file_as_parameters_is_refused_with_the_import_command(client: TestClient, tmp_path: Path) -> None:
    fields, _ = truncated_i24(tmp_path)
    r = client.post("/api/v1/corridors", files=[*parts(fields), ("params", ("v_free.npy", b"\x93NUMPY...",
                                                                             "application/octet-stream"))])
    assert r.status_code == 422
    assert "v_free.npy" in r.text and "import-params" in r.text


def test_a_fit_on_a_stability_edge_is_flagged_in_the_scenario_s_fit_report(client: TestClient, tmp_path: Path) -> None:
    from corridor.conftest import edge_fit, synthetic_day, true_params

    from ccong.io.observed import save_observed
    from ccong.io.params import save_params

    obs, truth = synthetic_day()
    fields = save_observed(obs, tmp_path / "day")
    for name, fit, stable in (("edge", edge_fit(obs, truth), False), ("true", true_params(obs, truth), True)):
        params = save_params(fit, tmp_path / f"{name}.json")
        r = client.post("/api/v1/corridors", files=[*parts(fields), ("params", (params.name, params.read_bytes(),
                                                                                 "application/json"))])
        assert r.status_code == 201, r.text
        got = client.get(f"/api/v1/scenarios/{r.json()['scenario_id']}").json()["observed"]["fit_report"]["stability"]
        expected = fit_report(obs, load_params(params))[0]["stability"]
        assert got["stable"] is stable and got["tried"] == expected["tried"] == 64
        assert got["diverged"] == expected["diverged"] and got["worst"]["parameter"] == expected["worst"]["parameter"]
