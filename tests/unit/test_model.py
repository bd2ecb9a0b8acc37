"""The exact METANET plant: conservation, the paper's uncontrolled delays, validation, stability."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from ccong.analysis.engine import metrics_of, simulate_plan
from ccong.builtin import synthetic_bottleneck
from ccong.model import EXACT, SMOOTH, simulate, smooth_min, vehicle_balance
from ccong.model.metanet import SPEED_LIMIT, V_MIN_KMH
from ccong.model.ops import SMOOTH_EPS, smooth_max
from ccong.scenario import Scenario, ScenarioError


def _with(scenario: Scenario, **segment_fields: float) -> Scenario:
    data = scenario.model_dump()
    for seg in data["segments"]:
        seg.update(segment_fields)
    return Scenario.model_validate(data)


def _corridor_with_ramps() -> Scenario:
    s = synthetic_bottleneck(5000, steps=200)
    data = s.model_dump()
    data["on_ramps"] = [{"segment": 6, "inflow_veh_h": [300.0 + 2 * t for t in range(200)]}]
    data["off_ramps"] = [{"segment": 12, "split_ratio": [0.1] * 200}, {"segment": 24, "split_ratio": [0.05] * 200}]
    data["downstream"] = [20.0] * 200
    data["initial_state"] = {"density_veh_km_lane": [15.0] * 25, "speed_kmh": [95.0] * 25, "queue_veh": 12.0}
    return Scenario.model_validate(data)


@pytest.mark.parametrize("scenario", [synthetic_bottleneck(6250), _corridor_with_ramps()], ids=["bottleneck", "ramps"])
def test_vehicles_are_conserved(scenario: Scenario) -> None:
    rng = np.random.default_rng(0)
    limits = rng.uniform(30, 150, size=(scenario.steps, scenario.params.n_controlled))
    for plan in (None, limits):
        for ops in (EXACT, SMOOTH):
            traj = simulate(scenario.params, scenario.initial_model_state, None if plan is None else {SPEED_LIMIT: plan},
                            scenario.exogenous, ops=ops)
            present = traj.vehicles_present(scenario.params)
            assert abs(vehicle_balance(scenario.params, traj, scenario.exogenous)) < 1e-8 * present.max()


def test_uncontrolled_delays_match_the_paper() -> None:
    """Paper, Case Study I: 616 veh-h at peak 5500 and 1298 at 6250, without control."""
    for peak, paper in ((5500, 616), (6250, 1298)):
        s = synthetic_bottleneck(peak)
        traj = simulate_plan(s, None)
        delay = metrics_of(s, traj, traj).uncontrolled_delay_veh_h
        assert abs(delay - paper) < 1.0, (peak, delay)


def test_speed_limits_slow_the_plant_down() -> None:
    s = synthetic_bottleneck(4000, steps=120)
    free = simulate_plan(s, None)
    slow = simulate_plan(s, np.full((120, 15), 60.0))
    inner = slice(12, 24)  # the zone's first and last segments feel the free traffic next to them
    assert slow.v[60:, inner].mean() < 62.0 < 80.0 < free.v[60:, inner].min()


@settings(max_examples=300, deadline=None)
@given(st.floats(-1e4, 1e4), st.floats(-1e4, 1e4))
def test_smooth_min_error_is_bounded(a: float, b: float) -> None:
    err = min(a, b) - smooth_min(a, b)
    assert -1e-9 <= err <= np.sqrt(SMOOTH_EPS) / 2 + 1e-9


def test_cfl_violation_names_the_field_and_the_fix() -> None:
    data = synthetic_bottleneck(5500, steps=10).model_dump()
    data["segments"][3]["length_km"] = 0.2
    with pytest.raises(ValidationError) as err:
        Scenario.model_validate(data)
    msg = str(err.value)
    assert "segments[3]" in msg and "CFL" in msg and "shorter step" in msg


@pytest.mark.parametrize(
    ("path", "value", "needle"),
    [
        (("segments", 0, "length_km"), -0.4, "length_km"),
        (("segments", 2, "lanes"), 0.5, "lanes"),
        (("demand_veh_h",), [4000.0] * 9, "steps = 10"),
        (("control_zone", "last_segment"), 30, "outside the corridor"),
        (("segments", 1, "alpha"), 0.0, "alpha"),
        (("demand_veh_h",), [4000.0] * 9 + [float("nan")], "NaN"),
        (("demand_veh_h",), [4000.0] * 9 + [-1.0], ">= 0"),
    ],
)
def test_validation_errors_name_the_field(path: tuple, value: object, needle: str) -> None:
    data = synthetic_bottleneck(5500, steps=10).model_dump()
    target = data
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value
    with pytest.raises(ValidationError) as err:
        Scenario.model_validate(data)
    assert needle in str(err.value)


def test_unstable_parameters_warn_and_diverging_runs_are_refused() -> None:
    assert synthetic_bottleneck(5500).stability_warnings() == []
    wobbly = _with(synthetic_bottleneck(5500), nu_km2_h=60.0)
    assert any("anticipation" in w for w in wobbly.stability_warnings())
    # the speed floor keeps nu = 60 finite (without it speeds went negative and the run to NaN); at nu = 80
    # speeds above the CFL speed empty cells, which no speed floor prevents, and that run is refused
    assert simulate_plan(wobbly, None).finite
    with pytest.raises(ScenarioError, match="diverged"):
        simulate_plan(_with(synthetic_bottleneck(5500), nu_km2_h=80.0), None)


def test_freeflow_time_counts_the_segments_each_vehicle_drives() -> None:
    from ccong.analysis.metrics import freeflow_tts_veh_h, vehicles_served

    plain = synthetic_bottleneck(5500)
    p, exo = plain.params, plain.exogenous
    assert freeflow_tts_veh_h(p, exo) == pytest.approx(vehicles_served(p, exo) * float(np.sum(p.length_km / p.v_free_kmh)))
    ramps = _corridor_with_ramps()  # on-ramp at 6, off-ramps at 12 (10 %) and 24
    p, exo = ramps.params, ramps.exogenous
    per_seg = p.length_km / p.v_free_kmh
    d, r = exo.demand, exo.ramp_inflow[:, 6]
    expected = p.step_h * np.sum(
        d * per_seg[:6].sum() + (d + r) * per_seg[6:13].sum() + 0.9 * (d + r) * per_seg[13:].sum()
    )
    assert freeflow_tts_veh_h(p, exo) == pytest.approx(float(expected), rel=1e-12)


def test_an_off_ramp_that_breaks_the_cfl_condition_at_free_speed_is_warned_of() -> None:
    """At an off-ramp a step sends q / (1 - beta) out of the cell: with 400 m, 10 s and v_free 120 km/h a
    split above 0.17 lets free-flowing traffic empty the cell (negative density in the exact model)."""
    s = synthetic_bottleneck(5000, steps=60)
    data = s.model_dump()
    data["off_ramps"] = [{"segment": 12, "split_ratio": [0.1] * 60}]
    assert Scenario.model_validate(data).stability_warnings() == []
    data["off_ramps"] = [{"segment": 12, "split_ratio": [0.1] * 59 + [0.3]}]
    (warning,) = Scenario.model_validate(data).stability_warnings()
    assert "segments[12]" in warning and "0.30" in warning and "1.19" in warning and "below 0.17" in warning


@settings(max_examples=300, deadline=None)
@given(st.floats(-1e4, 1e4), st.floats(-1e4, 1e4))
def test_smooth_max_error_is_bounded(a: float, b: float) -> None:
    err = smooth_max(a, b) - max(a, b)
    assert -1e-9 <= err <= np.sqrt(SMOOTH_EPS) / 2 + 1e-9


def _stopping_plan(steps: int = 200) -> tuple[Scenario, dict[str, np.ndarray]]:
    """Peak 5500 with every limit of the zone at 0 km/h: the jam front's anticipation term drove the paper's
    METANET (no speed floor) below zero speed, and the run to +-1e4 veh/km/lane."""
    s = synthetic_bottleneck(5500, steps=steps)
    return s, {SPEED_LIMIT: np.zeros((steps, s.params.n_controlled))}


def test_the_speed_floor_keeps_a_run_that_diverged_finite_and_conserving() -> None:
    s, plan = _stopping_plan()
    p = s.params
    assert p.v_min_kmh == V_MIN_KMH
    with np.errstate(all="ignore"):
        paper = simulate(p.replace(v_min_kmh=None), s.initial_model_state, plan, s.exogenous)
    assert not paper.finite or paper.v.min() < -1.0
    for ops in (EXACT, SMOOTH):
        traj = simulate(p, s.initial_model_state, plan, s.exogenous, ops=ops)
        assert traj.finite
        assert traj.v[1:].min() >= V_MIN_KMH - 1e-12
        assert 0.0 <= traj.rho.min() and traj.rho.max() <= p.rho_max
        assert abs(vehicle_balance(p, traj, s.exogenous)) < 1e-8 * traj.vehicles_present(p).max()
    # a run whose speeds stay above the floor is the paper's model bit for bit
    free = simulate(p, s.initial_model_state, None, s.exogenous)
    assert np.array_equal(free.v, simulate(p.replace(v_min_kmh=None), s.initial_model_state, None, s.exogenous).v)


def test_every_symbolic_engine_takes_the_floor_as_the_smoothed_plant_does() -> None:
    """The CasADi and Pyomo expressions of one step (the window NLPs' and the calibration's) evaluate to the
    smoothed numeric step, at a state where the step without a floor gives negative speeds."""
    import casadi as ca
    import pyomo.environ as pyo

    from ccong.model.metanet import State, step
    from ccong.model.ops import as_objects, casadi_ops, pyomo_ops

    s, plan = _stopping_plan()
    p = s.params
    traj = simulate(p, s.initial_model_state, plan, s.exogenous, ops=SMOOTH)
    unfloored = p.replace(v_min_kmh=None)
    k = next(k for k in range(s.steps) if (step(SMOOTH, unfloored, traj.state(k), {SPEED_LIMIT: plan[SPEED_LIMIT][k]},
                                                 s.exogenous.at(k))[0].v < 0).any())
    state, u, exo = traj.state(k), plan[SPEED_LIMIT][k], s.exogenous.at(k)
    want = step(SMOOTH, p, state, {SPEED_LIMIT: u}, exo)[0].v
    assert want.min() >= 0.0

    rho, v, lim = ca.SX.sym("rho", p.n), ca.SX.sym("v", p.n), ca.SX.sym("u", p.n_controlled)
    objs = [as_objects(ca.vertsplit(x)) for x in (rho, v, lim)]
    nxt = step(casadi_ops(), p, State(objs[0], objs[1], state.w), {SPEED_LIMIT: objs[2]}, exo)[0]
    f = ca.Function("f", [rho, v, lim], [ca.vertcat(*nxt.v)])
    assert np.allclose(np.asarray(f(state.rho, state.v, u)).ravel(), want, atol=1e-9)

    m = pyo.ConcreteModel()
    m.rho = pyo.Var(range(p.n), initialize=dict(enumerate(state.rho)))
    m.v = pyo.Var(range(p.n), initialize=dict(enumerate(state.v)))
    m.u = pyo.Var(range(p.n_controlled), initialize=dict(enumerate(u)))
    nxt = step(pyomo_ops(), p, State(as_objects(m.rho[i] for i in range(p.n)), as_objects(m.v[i] for i in range(p.n)),
                                     state.w), {SPEED_LIMIT: as_objects(m.u[j] for j in range(p.n_controlled))}, exo)[0]
    assert np.allclose([pyo.value(e) for e in nxt.v], want, atol=1e-9)
