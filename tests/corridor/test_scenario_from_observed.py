"""Observed fields + a parameter file -> the scenario ccong run analyses; planner metrics on it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ccong.analysis.planner_metrics import phed_threshold_kmh, planner_metrics
from ccong.calibration.fit import scenario_from_observed
from ccong.io.errors import DataFormatError
from ccong.model.simulate import simulate
from ccong.units import KM_PER_MI

from .conftest import EXAMPLES, I24


def test_i24_scenario_with_hand_written_params() -> None:
    scenario, observed = scenario_from_observed(I24, EXAMPLES / "params-i24-handwritten.json")
    q = np.load(I24 / "q_hat.npy")
    rho = np.load(I24 / "rho_hat.npy")
    v = np.load(I24 / "v_hat.npy")
    lanes = np.load(I24 / "lane_mapping.npy")
    assert scenario.n_segments == 14 and scenario.steps == 359 and scenario.step_s == 10.0
    assert (scenario.control_zone.first_segment, scenario.control_zone.last_segment) == (2, 13)
    assert [s.lanes for s in scenario.segments] == pytest.approx(lanes[1:15].tolist())
    assert np.allclose(scenario.demand_veh_h, q[:-1, 0])  # 360 observed rows: 359 steps
    assert scenario.downstream != "free" and np.allclose(scenario.downstream, rho[:-1, 15] / lanes[15])
    assert scenario.initial_state is not None
    assert np.allclose(scenario.initial_state.density_veh_km_lane, rho[0, 1:15] / lanes[1:15])
    assert np.allclose(scenario.initial_state.speed_kmh, v[0, 1:15])
    assert sorted(r.segment for r in scenario.on_ramps) == [1, 10, 13]
    assert sorted(r.segment for r in scenario.off_ramps) == [9, 11]
    assert observed["speed"].shape == observed["density"].shape == (360, 14)
    assert np.allclose(observed["density"], rho[:, 1:15] / lanes[1:15])
    # the scenario simulates (uncontrolled) to finite states with vehicles conserved
    traj = simulate(scenario.params, scenario.initial_model_state, None, scenario.exogenous)
    assert np.all(np.isfinite(traj.rho)) and traj.rho.min() >= 0
    assert traj.tts_veh_h(scenario.params) > 0


def test_small_example_end_to_end() -> None:
    scenario, observed = scenario_from_observed(EXAMPLES / "observed-small", EXAMPLES / "observed-small" / "params.json")
    assert scenario.posted_speed_limit_kmh == 105 and scenario.n_segments == 5
    traj = simulate(scenario.params, scenario.initial_model_state, None, scenario.exogenous)
    m = planner_metrics(scenario, traj.rho, traj.v, traj.q, traj.w)
    assert m["vht_veh_h"] == pytest.approx(traj.tts_veh_h(scenario.params))
    assert m["travel_time_index"] >= 1.0 - 1e-9
    assert observed["flow"].shape == (30, 5)


def test_params_not_matching_the_fields(tmp_path: Path) -> None:
    data = json.loads((EXAMPLES / "observed-small" / "params.json").read_text())
    data["segments"] = data["segments"][:3]
    p = tmp_path / "p.json"
    p.write_text(json.dumps(data))
    with pytest.raises(DataFormatError) as e:
        scenario_from_observed(EXAMPLES / "observed-small", p)
    assert "p.json" in str(e.value) and "5 entries" in e.value.fix
    data = json.loads((EXAMPLES / "observed-small" / "params.json").read_text())
    data["on_ramps"][0]["inflow_veh_h"] = [500.0] * 7
    p.write_text(json.dumps(data))
    with pytest.raises(DataFormatError) as e:
        scenario_from_observed(EXAMPLES / "observed-small", p)
    assert e.value.column == "on_ramps[0].inflow_veh_h"


def test_planner_metrics_on_known_fields() -> None:
    scenario, _ = scenario_from_observed(EXAMPLES / "observed-small", EXAMPLES / "observed-small" / "params.json")
    n, steps = scenario.n_segments, scenario.steps
    lanes = scenario.arrays.lanes
    # uniform fields: 20 veh/km/lane at 52.5 km/h (half of v_free = 105)
    rho = np.full((steps, n), 20.0)
    v = np.full((steps, n), 52.5)
    q = rho * v * lanes
    m = planner_metrics(scenario, rho, v, q)
    hours = steps * 10 / 3600
    vht = hours * np.sum(20.0 * 0.4 * lanes)
    assert m["vht_veh_h"] == pytest.approx(vht)
    assert m["vkt_veh_km"] == pytest.approx(hours * np.sum(q[0] * 0.4))
    assert m["vmt_veh_mi"] == pytest.approx(m["vkt_veh_km"] / KM_PER_MI)
    assert m["travel_time_index"] == pytest.approx(2.0)
    assert m["delay_veh_h"] == pytest.approx(vht / 2)
    # posted 105 km/h -> threshold max(32.2, 63) = 63 km/h; at 52.5 km/h excess = VHT (1 - 52.5/63)
    assert m["phed_threshold_kmh"] == pytest.approx(63.0)
    assert m["excessive_delay_veh_h"] == pytest.approx(vht * (1 - 52.5 / 63.0))
    assert planner_metrics(scenario, rho, np.full_like(v, 70.0), rho * 70.0 * lanes)["excessive_delay_veh_h"] == 0.0
    # with T+1 state rows the first is dropped (the paper's TTS over steps 1..T)
    rho1 = np.vstack([np.full((1, n), 99.0), rho])
    assert planner_metrics(scenario, rho1, np.vstack([v[:1], v]), q)["vht_veh_h"] == pytest.approx(vht)


def test_phed_threshold_floor() -> None:
    assert phed_threshold_kmh(40.0) == pytest.approx(20 * KM_PER_MI)  # 60 % of 40 km/h is below 20 mph
    assert phed_threshold_kmh(70 * KM_PER_MI) == pytest.approx(42 * KM_PER_MI)


def test_hand_written_params_run_the_engine() -> None:
    """The hand-written parameter file through the MPC engine (skipped until the engine exists)."""
    engine = pytest.importorskip("ccong.analysis.engine")
    from ccong.analysis.options import AnalysisOptions

    scenario, observed = scenario_from_observed(EXAMPLES / "observed-small", EXAMPLES / "observed-small" / "params.json")
    result = engine.run_analysis(scenario, AnalysisOptions(np=10, nc=5), progress=lambda _p: None,
                                 should_cancel=lambda: False)
    assert result.fields["speed_controlled"].shape == (scenario.steps + 1, scenario.n_segments)
    assert np.all(np.isfinite(result.fields["density_controlled"]))
