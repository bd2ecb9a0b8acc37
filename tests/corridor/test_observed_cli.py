"""`ccong simulate --observed`, `ccong fields --stations`, `ccong import-params` end to end through the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ccong.cli import main
from ccong.io.observed import ObservedFields, load_observed, save_observed
from ccong.io.params import CalibratedParams, OffRampFit, OnRampFit, save_params
from ccong.scenario import SegmentParams

from .conftest import TRUE
from .test_params_import import write_results_folder
from .test_stations import write_day


def _true_params(obs: ObservedFields, truth: dict[str, np.ndarray]) -> CalibratedParams:
    return CalibratedParams(segments=SegmentParams(**TRUE),
                            on_ramps=[OnRampFit(segment=1, inflow_veh_h=[float(x) for x in truth["ramp"]])],
                            off_ramps=[OffRampFit(segment=3, split_ratio=[float(x) for x in truth["split"]])])


def test_simulate_observed_prints_the_fit_report_and_writes_offline_figures(
    synthetic: tuple[ObservedFields, dict[str, np.ndarray]], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    obs, truth = synthetic
    day = save_observed(obs, tmp_path / "day")
    params = save_params(_true_params(obs, truth), tmp_path / "p.json")  # T values per ramp series
    out = tmp_path / "out"
    assert main(["simulate", "--observed", str(day), "--params", str(params), "--json", "--out", str(out)]) == 0
    report = json.loads(capsys.readouterr().out)
    # the day was made by these parameters: the model reproduces it
    assert report["tts_error"] < 1e-6 and report["mape_speed"] < 1e-6 and report["mape_density"] < 1e-6
    assert len(report["segment_mape_speed"]) == obs.n_segments
    assert report["tts_observed_veh_h"] == pytest.approx(report["tts_simulated_veh_h"])
    html = (out / "time-space.html").read_text()
    assert (out / "plotly.min.js").stat().st_size > 1_000_000  # plotly.js beside the figure, no CDN
    assert 'src="plotly.min.js"' in html and "cdn.plot.ly" not in html
    assert "observed" in html and (out / "speed_observed.csv").exists()


def test_simulate_observed_refusals_name_the_file(
    synthetic: tuple[ObservedFields, dict[str, np.ndarray]], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    obs, _ = synthetic
    day = save_observed(obs, tmp_path / "day")
    assert main(["simulate", "--observed", str(day)]) == 2
    assert "--params" in capsys.readouterr().err
    assert main(["simulate", "--observed", str(day), "--params", str(day / "v_hat.npy")]) == 2
    err = capsys.readouterr().err
    assert "v_hat.npy" in err and "Fix:" in err and "Traceback" not in err


def test_import_params_writes_ccong_params_and_checks_cfl(
    synthetic: tuple[ObservedFields, dict[str, np.ndarray]], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    obs, _ = synthetic
    day = save_observed(obs, tmp_path / "day")
    folder = write_results_folder(tmp_path / "results", obs.n_segments, obs.steps, v_free=150.0)
    out = tmp_path / "p.json"
    assert main(["import-params", str(folder), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "v_free = 150.0 km/h" in err and "144.0 km/h" in err and "--cap-cfl" in err and not out.exists()
    assert main(["import-params", str(folder), "--out", str(out), "--cap-cfl", "--observed", str(day), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["on_ramps"] == [1] and summary["off_ramps"] == [3] and np.isfinite(summary["mape_speed"])
    written = json.loads(out.read_text())
    assert written["format"] == "ccong-params/1" and written["capacity_veh_h_lane"] == 2200.0
    assert max(s["v_free_kmh"] for s in written["segments"]) <= 144.0


def test_fields_from_stations_cli_writes_a_directory_the_calibration_reads(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    stations, meta = write_day(tmp_path)
    out = tmp_path / "fields"
    assert main(["fields", "--stations", str(stations), "--meta", str(meta), "--direction", "north",
                 "--from-mile", "10", "--to-mile", "11", "--step-s", "10", "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["cells"] == 4 and summary["steps"] == 180 and summary["observed_ramp_series"] == 2
    obs = load_observed(out)
    assert obs.step_s == 10.0 and obs.meta["density_from"].startswith("flow/speed")
    assert main(["fields", "--stations", str(stations), "--direction", "north", "--from-mile", "10",
                 "--to-mile", "11", "--out", str(out)]) == 2
    assert "--meta" in capsys.readouterr().err


def test_a_perturbed_i24_fit_that_diverged_is_finite_under_the_speed_floor(tmp_path: Path,
                                                                           capsys: pytest.CaptureFixture[str]) -> None:
    """rho_cr of segment 12 up 2 % (the shipped I-24 fit, ramp series held): without the speed floor a speed
    at the jam front went below zero and `ccong simulate --observed` stopped with "the model diverges"
    (segment 9 at step 88, -10.6 veh/km/lane). With the floor the first 100 steps run, speeds held at 0."""
    from ccong_testkit.observed import truncated_i24

    from ccong.calibration.observed_model import fit_report

    fields, params_path = truncated_i24(tmp_path, steps=100)
    params = json.loads(params_path.read_text())
    params["segments"][12]["rho_cr_veh_km_lane"] *= 1.02
    params_path.write_text(json.dumps(params))
    report, traj = fit_report(load_observed(fields), CalibratedParams.model_validate(params))
    assert traj.finite and traj.rho.min() >= 0.0
    assert traj.v[1:].min() == 0.0  # the floor was what held it
    assert main(["simulate", "--observed", str(fields), "--params", str(params_path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["mape_speed"] == pytest.approx(report["mape_speed"])
