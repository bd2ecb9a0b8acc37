"""Queued on-ramps and ramp metering: conservation, the no-metering identity, both backends, the MPC."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from ccong.analysis.candidate_plans import ROLLOUT_SUFFIX
from ccong.analysis.engine import run_analysis, simulate_plan
from ccong.analysis.options import AnalysisOptions, RampMeteringOptions, SolverLimits
from ccong.builtin import synthetic_merge
from ccong.model import EXACT, SMOOTH, simulate, vehicle_balance
from ccong.model.metanet import RAMP_RATE, SPEED_LIMIT
from ccong.optimize.casadi_backend import CasadiWindowSolver
from ccong.optimize.pyomo_backend import PyomoWindowSolver
from ccong.optimize.window import WindowProblem, make_start, window_objective_exact
from ccong.scenario import Scenario, ScenarioError


def _jammed_merge(steps: int = 40, t0: int = 90) -> Scenario:
    """synthetic-merge restarted inside its peak, from the uncontrolled state (ramp queue included)."""
    full = synthetic_merge()
    traj = simulate_plan(full, None)
    data = full.model_dump()
    data.update(steps=steps, demand_veh_h=data["demand_veh_h"][t0 : t0 + steps],
                initial_state={"density_veh_km_lane": traj.rho[t0].tolist(), "speed_kmh": traj.v[t0].tolist()})
    data["on_ramps"][0]["inflow_veh_h"] = data["on_ramps"][0]["inflow_veh_h"][t0 : t0 + steps]
    return Scenario.model_validate(data)


def test_ramp_queues_conserve_vehicles() -> None:
    s = synthetic_merge(steps=300)
    rng = np.random.default_rng(1)
    plan = {RAMP_RATE: rng.uniform(0.0, 1800.0, size=(300, 1)),
            SPEED_LIMIT: rng.uniform(40.0, 150.0, size=(300, s.params.n_controlled))}
    for ops in (EXACT, SMOOTH):
        traj = simulate(s.params, s.initial_model_state, plan, s.exogenous, ops=ops)
        assert traj.ramp_queue.max() > 50.0  # low rates really queue vehicles
        assert traj.ramp_queue.min() >= -1e-9
        assert abs(vehicle_balance(s.params, traj, s.exogenous)) < 1e-8 * traj.vehicles_present(s.params).max()


def test_metering_at_capacity_is_no_control() -> None:
    s = synthetic_merge(steps=300)
    free = simulate_plan(s, None)
    at_capacity = simulate_plan(s, {RAMP_RATE: np.full((300, 1), 1800.0)})
    assert np.array_equal(free.rho, at_capacity.rho)
    assert np.array_equal(free.ramp_queue, at_capacity.ramp_queue)
    # and a rate below the ramp's demand does hold vehicles back
    held = simulate_plan(s, {RAMP_RATE: np.full((300, 1), 300.0)})
    assert held.ramp_queue.max() > free.ramp_queue.max() + 50.0


def test_ramp_tts_counts_the_ramp_queue() -> None:
    s = synthetic_merge(steps=300)
    held = simulate_plan(s, {RAMP_RATE: np.full((300, 1), 300.0)})
    on_road = s.step_h * np.sum(held.rho[1:] @ (s.params.length_km * s.params.lanes))
    expected = on_road + s.step_h * np.sum(held.w[1:] + held.ramp_queue[1:, 0])
    assert held.tts_veh_h(s.params) == pytest.approx(expected, rel=1e-12)


def test_a_ramp_without_capacity_cannot_be_metered() -> None:
    s = synthetic_merge(steps=40)
    data = s.model_dump()
    data["on_ramps"][0].update(capacity_veh_h=None, max_queue_veh=None)
    fixed = Scenario.model_validate(data)
    with pytest.raises(ScenarioError, match="capacity_veh_h"):
        run_analysis(fixed, AnalysisOptions(np=10, nc=5, interventions=["rm"]))


@pytest.mark.parametrize("interventions", [["rm"], ["vsl", "rm"]])
def test_both_backends_reach_the_same_metering_window_optimum(interventions: list[str]) -> None:
    s = _jammed_merge(steps=12)
    problem = WindowProblem(s.params, s.initial_model_state, s.exogenous, 0, None,
                            AnalysisOptions(interventions=interventions))
    start = make_start(problem, "none", problem.no_control())
    sols = [solver.solve(problem, start, SolverLimits()) for solver in (CasadiWindowSolver(), PyomoWindowSolver())]
    assert all(sol.converged for sol in sols), [sol.status for sol in sols]
    assert abs(sols[0].objective - sols[1].objective) <= 1e-4 * sols[0].objective
    exact = window_objective_exact(problem, sols[0].plan)
    assert exact <= window_objective_exact(problem, start.plan)
    assert exact == pytest.approx(sols[0].objective, rel=1e-3)


def test_vsl_and_metering_together_do_at_least_as_well_as_either() -> None:
    """Any plan of one intervention is a plan of both: the VSL+RM analysis also runs each alone
    (candidate_plans auto) and reports the best re-simulated plan, so it is never below either."""
    s = _jammed_merge()
    both = run_analysis(s, AnalysisOptions(np=20, nc=5, interventions=["vsl", "rm"])).summary
    alone = {name: run_analysis(s, AnalysisOptions(np=20, nc=5, interventions=[name])).summary
             for name in ("vsl", "rm")}
    assert both["windows_failed"] == 0
    assert alone["rm"]["controllable_congestion"] > 0.0
    assert both["controllable_congestion"] >= max(a["controllable_congestion"] for a in alone.values()) - 1e-12
    shares = {tuple(c["interventions"]): c["controllable"]["tts"] for c in both["candidates"]}
    assert set(shares) == {("vsl", "rm"), ("vsl",), ("rm",), ()}  # () = the no-control plan, share 0
    assert shares[()] == 0.0 and not both["no_control_won"]
    for name, a in alone.items():  # the same MPC inside the analysis and on its own
        assert shares[(name,)] == pytest.approx(a["controllable_congestion"], abs=1e-9)
    assert both["controllable_congestion"] == pytest.approx(max(shares.values()), abs=1e-12)
    chosen = [c for c in both["candidates"] if c["chosen"]]
    assert len(chosen) == 1 and both["plan_from"] == chosen[0]["label"]


def test_where_the_own_mpc_loses_to_no_control_its_rollout_runs_and_never_loses() -> None:
    """With ``candidate_plans = "none"`` only the analysis's own MPC runs, beside the no-control plan. Here
    (40 steps, Np 10) the VSL+RM MPC's myopic plan re-simulates worse than no control, so the same MPC runs
    again as a rollout (a window's plan applied only where it, then no control, beats no control to the
    period's end), which by construction spends no more than no control; the result is the better of the
    two and never below zero, and says which (issue 29)."""
    s = synthetic_merge(steps=40)
    summary = run_analysis(s, AnalysisOptions(np=10, nc=5, interventions=["vsl", "rm"],
                                              candidate_plans="none")).summary
    own, rollout, none = summary["candidates"]
    assert (own["label"], rollout["label"], none["label"]) == (
        "vsl,rm / tts", f"vsl,rm / tts{ROLLOUT_SUFFIX}", "no-control")
    assert summary["congested"] and own["controllable"]["tts"] < 0.0
    assert rollout["objective_value"] <= none["objective_value"]  # the rollout's guarantee
    assert summary["controllable_congestion"] >= 0.0
    chosen = [c for c in summary["candidates"] if c["chosen"]]
    assert len(chosen) == 1 and summary["plan_from"] == chosen[0]["label"]
    if rollout["objective_value"] < none["objective_value"]:
        assert rollout["chosen"] and not summary["no_control_won"]
        assert any("ran again as a rollout" in w for w in summary["warnings"])
    else:
        assert none["chosen"] and summary["no_control_won"] and summary["controllable_congestion"] == 0.0
        assert summary["controlled_tts_veh_h"] == summary["uncontrolled_tts_veh_h"]
        assert any("no control beat every MPC" in w for w in summary["warnings"])
    assert summary["windows"] == len(range(0, 40, 5))


def test_a_maximum_ramp_queue_is_kept() -> None:
    s = _jammed_merge()
    options = AnalysisOptions(np=20, nc=5, interventions=["rm"], ramp_metering=RampMeteringOptions(max_queue_veh=15.0))
    result = run_analysis(s, options)
    assert result.fields["ramp_queue_controlled"].max() <= 15.0 + 1e-3
    free = run_analysis(s, AnalysisOptions(np=20, nc=5, interventions=["rm"]))
    assert free.fields["ramp_queue_controlled"].max() >= result.fields["ramp_queue_controlled"].max()


def test_held_rates_obey_the_hold() -> None:
    s = _jammed_merge()
    result = run_analysis(s, AnalysisOptions(np=10, nc=5, interventions=["rm"],
                                             ramp_metering=RampMeteringOptions(hold_steps=5, min_rate_veh_h=200.0)))
    rates = result.fields["ramp_rates"]
    assert rates.min() >= 200.0 - 1e-6
    for block in range(0, len(rates), 5):
        assert np.ptp(rates[block : block + 5]) < 1e-6


def test_a_time_budget_spent_after_the_own_mpc_skips_the_other_candidates(monkeypatch: pytest.MonkeyPatch) -> None:
    """The analysis's own MPC finished: when the budget runs out before the other candidates, they are
    skipped and named, and the result is the own MPC's (not a failed analysis)."""
    import time as real_time
    import types

    import ccong.optimize.mpc as mpc
    from ccong.analysis.candidate_plans import run_candidates
    from ccong.analysis.engine import make_solver

    s = synthetic_merge(steps=40)
    options = AnalysisOptions(np=10, nc=5, interventions=["vsl", "rm"])
    made: list[str] = []
    start = real_time.monotonic()

    def solver(formulation: str) -> Any:
        made.append(formulation)
        if len(made) > 2:  # the second candidate starts: the MPC's clock is past the deadline
            late = types.SimpleNamespace(monotonic=lambda: start + 1e9, perf_counter=real_time.perf_counter)
            monkeypatch.setattr(mpc, "time", late)
        return make_solver("casadi", formulation)

    best, ran, skipped = run_candidates(s, options, solver, deadline=start + 1e6)
    assert [c.spec.label for c in ran] == ["vsl,rm / tts", "no-control"]
    assert best is min(ran, key=lambda c: c.value)  # here no control (the test above)
    assert skipped == ["vsl / tts", "rm / tts"]
