"""Window NLPs (both backends, both formulations), the receding-horizon driver and the metric."""

from __future__ import annotations

import numpy as np
import pytest

from ccong.analysis.engine import run_analysis, simulate_plan
from ccong.analysis.options import AnalysisOptions, ConstraintOptions, SolverLimits
from ccong.builtin import synthetic_bottleneck
from ccong.model import simulate
from ccong.model.metanet import SPEED_LIMIT
from ccong.optimize.casadi_backend import CasadiWindowSolver
from ccong.optimize.constraints import violations
from ccong.optimize.mpc import FREE_FLOW_STATUS, run_mpc
from ccong.optimize.pyomo_backend import PyomoWindowSolver
from ccong.optimize.window import WindowProblem, WindowStart, make_start, window_objective_exact
from ccong.scenario import Scenario


def _congested_window(steps: int = 12, t0: int = 120) -> WindowProblem:
    """A window inside the jam of the peak-5500 bottleneck, from the uncontrolled state."""
    s = synthetic_bottleneck(5500)
    exo = s.exogenous
    traj = simulate(s.params, s.initial_model_state, None, exo)
    return WindowProblem(s.params, traj.state(t0), exo.window(t0, steps), t0, None, AnalysisOptions())


@pytest.mark.parametrize("formulation", ["cap-inequality", "smooth"])
def test_both_backends_reach_the_same_window_optimum(formulation: str) -> None:
    problem = _congested_window()
    start = make_start(problem, "mean", {SPEED_LIMIT: np.full((problem.steps, 15), float(problem.start.v.mean()))})
    sols = [solver.solve(problem, start, SolverLimits())
            for solver in (CasadiWindowSolver(formulation), PyomoWindowSolver(formulation))]
    for sol in sols:
        assert sol.converged, sol.status
    ca_obj, py_obj = (s.objective for s in sols)
    assert abs(ca_obj - py_obj) <= 1e-4 * abs(ca_obj)
    # and the optimum is a real improvement on the plan the solver started from
    assert window_objective_exact(problem, sols[0].plan) < window_objective_exact(problem, start.plan)


def test_cap_inequality_and_smooth_formulations_agree() -> None:
    """The kink-free formulation reaches the same window optimum as the paper's sm equality."""
    problem = _congested_window()
    start = make_start(problem, "mean", {SPEED_LIMIT: np.full((problem.steps, 15), float(problem.start.v.mean()))})
    objs = [CasadiWindowSolver(f).solve(problem, start, SolverLimits()) for f in ("cap-inequality", "smooth")]
    assert all(s.converged for s in objs)
    assert abs(objs[0].objective - objs[1].objective) <= 1e-4 * objs[1].objective
    exact = [window_objective_exact(problem, s.plan) for s in objs]
    assert abs(exact[0] - exact[1]) <= 1e-4 * exact[1]


def test_uncongested_demand_gives_zero() -> None:
    s = synthetic_bottleneck(5500, steps=360)
    data = s.model_dump()
    data["demand_veh_h"] = [800.0] * 360
    density = [800.0 / (4 * 118.0)] * 20 + [800.0 / (2 * 118.0)] * 5
    data["initial_state"] = {"density_veh_km_lane": density, "speed_kmh": [118.0] * 25}
    quiet = Scenario.model_validate(data)
    summary = run_analysis(quiet, AnalysisOptions(np=10, nc=10)).summary
    assert summary["delay_per_vehicle_min"] < 0.1
    assert summary["controllable_congestion"] == 0.0


@pytest.mark.slow
def test_peak_5500_is_partly_controllable_and_resimulated() -> None:
    """The jam of the first 50 minutes (the peak is steps 19..198) with a shorter prediction horizon."""
    s = synthetic_bottleneck(5500, steps=300)
    result = run_analysis(s, AnalysisOptions(np=20, nc=5))
    summary = result.summary
    assert 0.0 < summary["controllable_congestion"] < 1.0
    assert summary["windows_failed"] == 0
    replay = simulate_plan(s, result.fields["speed_limits"])
    assert replay.tts_veh_h(s.params) == pytest.approx(summary["controlled_tts_veh_h"], rel=1e-12)
    assert summary["controlled_tts_veh_h"] < summary["uncontrolled_tts_veh_h"]
    assert np.array_equal(result.fields["speed_controlled"], replay.v)


def test_fallback_cascade_runs_when_the_first_start_fails() -> None:
    s = synthetic_bottleneck(5500, steps=150)

    def poison(start: WindowStart) -> WindowStart:
        assert start.traj is not None
        start.traj.rho[:] = np.nan  # IPOPT cannot evaluate the dynamics at this point
        return start

    run = run_mpc(s.params, s.initial_model_state, s.exogenous, CasadiWindowSolver(), AnalysisOptions(),
                  n_p=10, n_c=5, first_start_hook=poison)
    solved = [w for w in run.windows if w.status != FREE_FLOW_STATUS]  # the free-flow screen solves none
    assert len(solved) >= 10
    for w in solved:
        assert w.attempts[0]["outcome"] != "optimal"
        assert w.starts_tried >= 2
        assert w.succeeded
    assert run.windows_failed == 0


def test_applied_limits_stay_in_bounds() -> None:
    s = synthetic_bottleneck(5800, steps=80)
    result = run_analysis(s, AnalysisOptions(np=10, nc=5))
    assert not violations(ConstraintOptions(), result.fields["speed_limits"])
    assert result.fields["speed_limits"].shape == (80, 15)


def test_the_time_budget_stops_the_run_between_windows() -> None:
    from ccong.analysis.result import BudgetExceeded

    s = synthetic_bottleneck(5500)  # the whole peak: its jam's windows take seconds (2.3 s here), against 0.3 s
    with pytest.raises(BudgetExceeded, match="max_total_s"):
        run_analysis(s, AnalysisOptions(np=10, nc=5, max_total_s=0.3))


def test_the_full_horizon_optimum_is_never_worse_than_its_mpc_start(jammed_scenario: Scenario) -> None:
    """One NLP over the whole (short) period, warm-started from the MPC's plan: its plan re-simulates on
    the exact model to its own objective, and the bound it reports is at least the MPC's."""
    from ccong.optimize.full_horizon import full_horizon_optimum
    from ccong.optimize.window import WindowProblem, window_objective_exact

    s = jammed_scenario
    options = AnalysisOptions(np=10, nc=5, bound="full-horizon")
    result = run_analysis(s, options)
    bound = result.summary["bound"]
    assert bound["full_horizon"] >= bound["mpc"] - 1e-9
    assert bound["gap_pp"] == pytest.approx(100 * (bound["best"] - bound["mpc"]))
    assert bound["limit_stopped_a_solve"] is False
    assert bound["full_horizon_cpu_s"] > 0.0 and bound["full_horizon_wall_s"] > 0.0  # both reported
    replay = simulate_plan(s, result.fields["speed_limits_full_horizon"])
    assert np.array_equal(replay.v, result.fields["speed_full_horizon"])

    mpc_plan = {SPEED_LIMIT: result.fields["speed_limits"]}
    full = full_horizon_optimum(s.params, s.initial_model_state, s.exogenous, options, CasadiWindowSolver(), mpc_plan)
    problem = WindowProblem(s.params, s.initial_model_state, s.exogenous, 0, None, options)
    assert full.value <= window_objective_exact(problem, mpc_plan) + 1e-9
    solved = [a for a in full.attempts if a["feasible"]]
    assert solved, full.attempts
    # the NLP optimises the smoothed model: its exact re-simulation differs from its objective by the
    # smoothing only (sqrt(eps)/2 in each sm), not by a modelling gap
    for a in solved:
        assert a["value"] == pytest.approx(a["objective"], rel=1e-4), a
