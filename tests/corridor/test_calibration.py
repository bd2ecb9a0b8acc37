"""Calibration on a synthetic day made by the exact model with known parameters; the parameter file."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from ccong.calibration.fit import (
    CalibrationOptions,
    calibrate,
    fit_errors,
    identifiability,
    scenario_from_fields,
    scenario_from_observed,
    simulate_observed,
)
from ccong.cli.corridor import register
from ccong.io.observed import ObservedFields, save_observed
from ccong.io.params import load_params, save_params
from ccong.model.simulate import simulate

from .conftest import TRUE


def test_recovers_known_parameters_and_ramp_series(synthetic: tuple[ObservedFields, dict[str, np.ndarray]]) -> None:
    obs, truth = synthetic
    res = calibrate(obs, CalibrationOptions())
    assert res.solver_status in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    assert res.tts_error < 1e-3 and res.mape_speed < 1e-3 and res.mape_density < 1e-3
    for seg in res.params.segment_list(obs.n_segments):
        for name, value in TRUE.items():
            assert getattr(seg, name) == pytest.approx(value, rel=0.02), name
    assert len(res.params.on_ramps) == 1 and res.params.on_ramps[0].segment == 1
    assert np.allclose(res.params.on_ramps[0].inflow_veh_h, truth["ramp"][: obs.steps - 1], rtol=0.02)
    assert res.params.off_ramps[0].segment == 3
    assert np.allclose(res.params.off_ramps[0].split_ratio, truth["split"][: obs.steps - 1], atol=0.005)
    # the NLP's trajectory is the model's: the exact plant does not drift from it
    assert res.extra["max_density_drift_veh_km_lane"] < 0.05


def test_parameter_file_round_trip_gives_the_same_fit(
    synthetic: tuple[ObservedFields, dict[str, np.ndarray]], tmp_path: Path
) -> None:
    obs, _ = synthetic
    res = calibrate(obs, CalibrationOptions())
    path = save_params(res.params, tmp_path / "p.json")
    back = load_params(path)
    assert back.fit is not None and back.fit["tts_error"] == pytest.approx(res.tts_error)
    traj = simulate_observed(obs, back)
    assert np.allclose(traj.rho, res.simulated.rho)
    scenario, observed = scenario_from_fields(obs, back)
    assert scenario.control_zone.first_segment == 2 and scenario.steps == obs.steps - 1
    sim = simulate(scenario.params, scenario.initial_model_state, None, scenario.exogenous)
    # the scenario covers the observed rows (T - 1 steps from row 0): it is the fit
    assert np.allclose(sim.rho, traj.rho)
    assert observed["speed"].shape == (obs.steps, obs.n_segments)


def ccong(argv: list[str]) -> int:
    """``ccong calibrate ...`` as the command line runs it; its exit status."""
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    args = parser.parse_args(argv)
    return int(args.func(args))


@pytest.fixture()
def saved_day(synthetic: tuple[ObservedFields, dict[str, np.ndarray]], tmp_path: Path
              ) -> tuple[ObservedFields, Path, Path]:
    """The synthetic day saved as a directory, and where its calibrated parameters go."""
    obs, _ = synthetic
    return obs, save_observed(obs, tmp_path / "day"), tmp_path / "params.json"


def test_calibrate_cli_prints_one_json_object(
    saved_day: tuple[ObservedFields, Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    obs, d, out = saved_day
    assert ccong(["calibrate", str(d), "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    for key in ("tts_error", "mape_speed", "mape_density", "wall_s"):
        assert isinstance(summary[key], float)
    assert summary["tts_error"] < 1e-3
    assert summary["solver"] == "fast" and summary["barrier"]
    scenario, _ = scenario_from_observed(d, out)
    assert scenario.n_segments == obs.n_segments
    assert ccong(["calibrate", str(d), "--out", str(out), "--json", "--holdout", "0", "--solver", "baseline"]) == 0
    baseline = json.loads(capsys.readouterr().out)
    assert baseline["solver"] == "baseline" and baseline["barrier"] == f"adaptive/exact/{baseline['iterations']}"
    assert baseline["tts_error"] < 1e-3


def test_calibrate_cli_bounds_hold_and_bad_ones_are_refused_by_name(
    saved_day: tuple[ObservedFields, Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    from ccong.io.params import load_params

    obs, d, out = saved_day
    # the day's true v_free is 105 km/h: a range above it must bind, one on each segment
    assert ccong(["calibrate", str(d), "--out", str(out), "--json", "--holdout", "0",
                  "--bound", "v_free_kmh=110:120", "--bound", "split_ratio=0:0.3"]) == 0
    fitted = load_params(out)
    v_free = [s.v_free_kmh for s in fitted.segment_list(obs.n_segments)]
    assert min(v_free) >= 110 - 1e-6 and max(v_free) <= 120 + 1e-6
    assert max(max(o.split_ratio) for o in fitted.off_ramps) <= 0.3 + 1e-6
    capsys.readouterr()
    for bad, words in (("v_free=90:120", "NAME one of tau_s"), ("v_free_kmh=120:90", "LO below HI"),
                       ("split_ratio=0:1.5", "within 0:1"), ("alpha", "NAME=LO:HI")):
        out2 = out.parent / "bad.json"
        assert ccong(["calibrate", str(d), "--out", str(out2), "--bound", bad]) == 2
        err = capsys.readouterr().err
        assert words in err and bad in err, err
        assert not out2.exists()


def test_calibrate_cli_rejects_a_bad_directory(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert ccong(["calibrate", str(tmp_path), "--out", str(tmp_path / "p.json")]) == 2
    err = capsys.readouterr().err
    assert "q_hat" in err and "Fix:" in err
    assert not (tmp_path / "p.json").exists()


def test_fit_errors_are_fractions_on_observed_rows(synthetic: tuple[ObservedFields, dict[str, np.ndarray]]) -> None:
    obs, _ = synthetic
    cp = calibrate(obs, CalibrationOptions()).params
    traj = simulate_observed(obs, cp)
    # perturb the observation: 10 % more density everywhere -> TTS error 1/1.1 - 1 ~ 9.1 %
    worse = ObservedFields(obs.flow_veh_h, obs.density_veh_km * 1.1, obs.speed_kmh, obs.lanes, obs.on_ramp,
                           obs.off_ramp, obs.cell_km, obs.step_s)
    from ccong.io.observed_inputs import observed_params

    e = fit_errors(worse, traj, observed_params(obs, cp))
    assert e["tts_error"] == pytest.approx(1 - 1 / 1.1, rel=1e-3)
    assert e["mape_density"] == pytest.approx(1 - 1 / 1.1, rel=1e-3)


def test_a_fit_after_warm_up_rows_writes_series_counted_from_row_0(
    synthetic: tuple[ObservedFields, dict[str, np.ndarray]]
) -> None:
    obs, _ = synthetic
    res = calibrate(obs, CalibrationOptions(first_step=3))
    assert res.params.first_step == 3
    assert len(res.params.on_ramps[0].inflow_veh_h) == obs.steps - 1  # type: ignore[arg-type]
    again = simulate_observed(obs, res.params)
    assert again.rho.shape[0] == obs.steps - 3 and np.allclose(again.rho, res.simulated.rho)
    assert res.mape_speed < 0.05  # the fit itself; its series and the re-run are what this test is about
    # identifiability on the whole file: the unperturbed run is the fit's (a finite objective, its errors)
    ident = identifiability(obs, res.params, CalibrationOptions())
    assert np.isfinite(ident["objective"]) and ident["objective"] > 0
    assert ident["errors"]["mape_speed"] == pytest.approx(res.mape_speed, rel=1e-9)
    assert any(r is not None for d in ident["parameters"].values() for r in d["all"])


def test_an_off_ramp_cell_keeps_its_cfl_margin_at_its_free_speed(
        synthetic: tuple[ObservedFields, dict[str, np.ndarray]]) -> None:
    """With v_free held at 125-130 km/h an off-ramp cell may not also lose 0.15 of its flow: free-flowing
    traffic would send v_free delta / (L (1 - beta)) > 0.9 of its content a step (the exact model empties a
    cell above 1), whatever speeds the fitted day had there. The synthetic day's split is 0.15, which the
    fit took before at any v_free."""
    from dataclasses import replace

    from ccong.calibration.options import with_bounds

    obs, _ = synthetic
    opts = CalibrationOptions()
    opts = replace(opts, bounds=with_bounds(opts.bounds, ["v_free_kmh=125:130"]))
    res = calibrate(obs, opts)
    seg = res.params.off_ramps[0].segment
    v_free = res.params.segment_list(obs.n_segments)[seg].v_free_kmh
    courant = v_free * obs.step_s / 3600.0 / obs.cell_km
    split = np.asarray(res.params.off_ramps[0].split_ratio)
    assert courant / (1.0 - split.max()) <= opts.outflow_limit + 1e-6
    assert split.max() < 0.1  # the data's 0.15 does not fit beside that free speed
    scenario, _ = scenario_from_fields(obs, res.params)
    assert not [w for w in scenario.stability_warnings() if "off-ramp" in w]


def test_the_calibration_step_takes_the_speed_floor(synthetic: tuple[ObservedFields, dict[str, np.ndarray]]) -> None:
    """The calibration NLP's METANET step (``metanet.step`` on SX, parameters symbolic) floors the speeds it
    gives: a steep density rise ahead (anticipation, nu 60, kappa 10) sends the unfloored update far below 0."""
    from ccong.calibration.nlp import _step_function
    from ccong.calibration.options import CAPACITY, RHO_MAX

    obs, _ = synthetic
    n = obs.n_segments
    f = _step_function(obs, RHO_MAX, CAPACITY)
    theta = np.concatenate([np.full(n, x) for x in (20.0, 60.0, 10.0, 30.0, 100.0, 1.8)])  # PARAM_NAMES order
    rho = np.array([10.0] * (n - 1) + [170.0])
    v = np.array([100.0] * (n - 1) + [5.0])
    _, v_next, _ = f(rho, v, 0.0, theta, 4000.0, 170.0, np.zeros(n), np.zeros(n))
    dt_h, tau_h = obs.step_s / 3600.0, 20.0 / 3600.0
    unfloored = v[-2] + dt_h / tau_h * (100.0 * np.exp(-((rho[-2] / 30.0) ** 1.8) / 1.8) - v[-2]) \
        - 60.0 * dt_h / (tau_h * obs.cell_km) * (rho[-1] - rho[-2]) / (rho[-2] + 10.0)
    assert unfloored < -100.0
    assert float(np.min(np.asarray(v_next))) >= 0.0


def test_the_speed_margin_reaches_the_nlp_as_a_bound_the_fit_honours(
        synthetic: tuple[ObservedFields, dict[str, np.ndarray]]) -> None:
    """``speed_margin_kmh`` (issue 29's stability margin) is the lower bound of every speed variable of the
    calibration NLP, and the fit's own trajectory keeps it: with the margin 5 km/h above the synthetic day's
    slowest speed the fit without it goes below the margin, the fit with it does not. A hold-out's ramp-only
    re-estimation (fixed segments) keeps the plain bound, and a negative margin is refused by name."""
    from dataclasses import replace

    from ccong.calibration.nlp import V_MIN_VARIABLE, build_nlp

    obs, _ = synthetic
    margin = float(obs.speed_kmh[1:, 1:-1].min()) + 5.0
    plain, held = calibrate(obs, CalibrationOptions()), calibrate(obs, CalibrationOptions(speed_margin_kmh=margin))
    v_slice = plain.extra["problem"].layout.slices()["v"]
    assert np.all(plain.extra["problem"].lbx[v_slice] == V_MIN_VARIABLE)
    assert np.all(held.extra["problem"].lbx[v_slice] == margin)
    v_plain = plain.extra["problem"].layout.states(plain.extra["x"])[1]
    v_held = held.extra["problem"].layout.states(held.extra["x"])[1]
    assert v_plain.min() < margin - 1.0  # the bound binds on this day
    assert v_held.min() >= margin - 1e-6
    assert held.solver_status in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    fixed = replace(CalibrationOptions(speed_margin_kmh=margin), fixed_segments=plain.params.segment_list(obs.n_segments))
    assert np.all(build_nlp(obs, fixed).lbx[v_slice] == V_MIN_VARIABLE)
    with pytest.raises(ValueError, match="speed_margin_kmh"):
        build_nlp(obs, CalibrationOptions(speed_margin_kmh=-1.0))
