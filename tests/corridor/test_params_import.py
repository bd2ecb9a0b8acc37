"""Parameter files: a metanet-calibration results folder imported to ccong-params/1, refusals that name the
file and the fix, one T-or-T-1 rule for ramp series, CFL and divergence messages."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ccong.calibration.fit import fit_report, scenario_from_fields, simulate_observed
from ccong.io.errors import DataFormatError
from ccong.io.metanet_calibration import clip_to_cfl, load_results_folder
from ccong.io.observed import ObservedFields
from ccong.io.params import CalibratedParams, OffRampFit, OnRampFit, load_params
from ccong.model.simulate import simulate
from ccong.scenario import SegmentParams

from .conftest import TRUE


def write_results_folder(d: Path, n: int, steps: int, v_free: float = 105.0) -> Path:
    """A results folder as metanet-calibration writes it: tau in hours, ramps as (steps, n) arrays with the
    solver's ~1e-3 residue where there is no ramp."""
    d.mkdir(parents=True, exist_ok=True)
    np.save(d / "v_free.npy", np.full(n, v_free))
    np.save(d / "rho_crit.npy", np.full(n, TRUE["rho_cr_veh_km_lane"]))
    np.save(d / "a.npy", np.full(n, TRUE["alpha"]))
    np.save(d / "tau.npy", np.full(n, TRUE["tau_s"] / 3600.0))
    np.save(d / "K.npy", np.full(n, TRUE["kappa_veh_km_lane"]))
    np.save(d / "eta_high.npy", np.full(n, TRUE["nu_km2_h"]))
    np.save(d / "num_lanes.npy", np.array([3.0] * (n - 2) + [2.0, 2.0]))
    r = np.full((steps, n), 1e-3)
    r[:, 1] = 500.0
    beta = np.full((steps, n), 1e-3)
    beta[:, 3] = 0.15
    np.save(d / "r_inflow_array.npy", r)
    np.save(d / "beta_array.npy", beta)
    np.save(d / "upstream_flow.npy", np.full(steps, 3000.0))
    np.save(d / "downstream_density.npy", np.full(steps, 50.0))
    return d


def test_results_folder_becomes_ccong_params_with_its_conventions(
    synthetic: tuple[ObservedFields, dict[str, np.ndarray]], tmp_path: Path
) -> None:
    obs, _ = synthetic
    d = write_results_folder(tmp_path / "results", obs.n_segments, obs.steps)
    cp = load_params(d)  # a folder given as parameters is imported
    seg = cp.segment_list(obs.n_segments)[0]
    assert seg.tau_s == pytest.approx(TRUE["tau_s"])  # hours -> s
    assert seg.nu_km2_h == TRUE["nu_km2_h"] and seg.kappa_veh_km_lane == TRUE["kappa_veh_km_lane"]
    assert cp.capacity_veh_h_lane == 2200.0 and cp.boundary_moving_average == 2
    assert [r.segment for r in cp.on_ramps] == [1] and [o.segment for o in cp.off_ramps] == [3]
    report, traj = fit_report(obs, cp)  # T = steps values per ramp: accepted
    assert traj.rho.shape == (obs.steps, obs.n_segments) and 0 <= report["mape_speed"] < 1
    assert len(report["segment_mape_speed"]) == obs.n_segments
    assert (cp.source or {})["format"] == "metanet-calibration"


def test_a_folder_that_is_no_results_folder_and_a_npy_file_are_refused_with_the_fix(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataFormatError) as e:
        load_params(tmp_path / "empty")
    assert "a folder, not a parameter file" in str(e.value) and "Fix:" in str(e.value)
    np.save(tmp_path / "v_free.npy", np.ones(3))
    with pytest.raises(DataFormatError) as e:
        load_params(tmp_path / "v_free.npy")
    assert "v_free.npy" in str(e.value) and "numpy .npy array" in str(e.value) and "import-params" in str(e.value)
    (tmp_path / "x.bin").write_bytes(b"\xff\xfe\x00\x93binary")
    with pytest.raises(DataFormatError) as e:
        load_params(tmp_path / "x.bin")
    assert "x.bin" in str(e.value) and "binary" in str(e.value)


def test_nan_in_a_parameter_is_named(tmp_path: Path) -> None:
    p = tmp_path / "p.json"
    p.write_text('{"segments": {"v_free_kmh": NaN, "rho_cr_veh_km_lane": 25, "alpha": 2, "tau_s": 30, '
                 '"nu_km2_h": 40, "kappa_veh_km_lane": 20}}')
    with pytest.raises(DataFormatError) as e:
        load_params(p)
    assert "segments.v_free_kmh is NaN" in str(e.value) and "p.json" in str(e.value)
    d = write_results_folder(tmp_path / "r", 4, 10)
    np.save(d / "K.npy", np.array([1.0, np.nan, 1.0, 1.0]))
    with pytest.raises(DataFormatError) as e:
        load_results_folder(d)
    assert "K.npy" in str(e.value) and "index [1]" in str(e.value)


def _params(n: int, inflow: list[float], split: list[float]) -> CalibratedParams:
    return CalibratedParams(segments=SegmentParams(**TRUE), on_ramps=[OnRampFit(segment=1, inflow_veh_h=inflow)],
                            off_ramps=[OffRampFit(segment=3, split_ratio=split)])


def test_ramp_series_of_t_or_t_minus_1_values_are_accepted_everywhere(
    synthetic: tuple[ObservedFields, dict[str, np.ndarray]]
) -> None:
    obs, truth = synthetic
    T = obs.steps
    full = _params(obs.n_segments, list(truth["ramp"][:T]), list(truth["split"][:T]))
    short = _params(obs.n_segments, list(truth["ramp"][: T - 1]), list(truth["split"][: T - 1]))
    a, b = simulate_observed(obs, full), simulate_observed(obs, short)
    assert np.allclose(a.rho, b.rho)  # the T-th value drives no observed transition
    for cp in (full, short):
        scenario, _ = scenario_from_fields(obs, cp)
        assert scenario.steps == T - 1  # T observed rows are T - 1 transitions
        sim = simulate(scenario.params, scenario.initial_model_state, None, scenario.exogenous)
        assert np.allclose(sim.rho, a.rho)
    bad = _params(obs.n_segments, [500.0] * (T - 2), [0.1])
    with pytest.raises(DataFormatError) as e:
        simulate_observed(obs, bad)
    assert f"give {T} or {T - 1} values" in str(e.value)


def test_v_free_above_the_cfl_speed_names_segment_value_limit_and_fix(
    synthetic: tuple[ObservedFields, dict[str, np.ndarray]], tmp_path: Path
) -> None:
    obs, _ = synthetic
    d = write_results_folder(tmp_path / "results", obs.n_segments, obs.steps, v_free=150.0)
    cp = load_params(d)
    with pytest.raises(DataFormatError) as e:
        simulate_observed(obs, cp)
    msg = str(e.value)
    assert "segment 0: v_free = 150.0 km/h" in msg and "L/delta = 144.0 km/h" in msg and "--cap-cfl" in msg
    capped = clip_to_cfl(cp, obs.n_segments, obs.cell_km, obs.step_s)
    assert simulate_observed(obs, capped).rho.shape[0] == obs.steps


def test_a_diverging_parameter_set_names_the_segment_and_step(
    synthetic: tuple[ObservedFields, dict[str, np.ndarray]]
) -> None:
    obs, _ = synthetic
    wild = dict(TRUE, tau_s=2.0, nu_km2_h=400.0, kappa_veh_km_lane=1.0)  # tau below the 10 s step: unstable
    cp = CalibratedParams(segments=SegmentParams(**wild))
    with pytest.raises(DataFormatError) as e:
        simulate_observed(obs, cp)
    assert "the model diverges: segment" in str(e.value) and "Fix:" in str(e.value)
    json.dumps(str(e.value))


def test_first_step_starts_the_model_after_the_warm_up_with_series_counted_from_row_0(
    synthetic: tuple[ObservedFields, dict[str, np.ndarray]]
) -> None:
    from ccong.calibration.fit import observed_rows, warmup_rows

    obs, truth = synthetic
    T, first = obs.steps, 5
    cp = _params(obs.n_segments, list(truth["ramp"][:T]), list(truth["split"][:T]))
    late = cp.model_copy(update={"first_step": first})
    trimmed = _params(obs.n_segments, list(truth["ramp"][first:T]), list(truth["split"][first:T]))
    a, b = simulate_observed(obs, late), simulate_observed(observed_rows(obs, first, T), trimmed)
    assert np.allclose(a.rho, b.rho) and a.rho.shape[0] == T - first
    scenario, observed = scenario_from_fields(obs, late)
    assert scenario.steps == T - first - 1 and observed["speed"].shape[0] == T - first
    assert warmup_rows(obs) == 0  # the synthetic day has no warm-up
    empty = observed_rows(obs, 0, T)
    empty.density_veh_km = empty.density_veh_km.copy()
    empty.density_veh_km[:3] *= 0.3  # three rows that hold a third of the vehicles
    assert warmup_rows(empty) == 3
