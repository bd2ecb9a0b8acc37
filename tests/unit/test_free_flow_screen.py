"""The free-flow screen (issue 14): a window that stays below critical density with no queue under no
control is not solved (fast profile); the least-control plan is applied, as the solve would have."""

from __future__ import annotations

import numpy as np
import pytest

from ccong.analysis.engine import run_analysis
from ccong.analysis.options import AnalysisOptions, ConstraintOptions, SolverLimits
from ccong.builtin import synthetic_bottleneck
from ccong.model import simulate
from ccong.model.metanet import SPEED_LIMIT
from ccong.optimize import casadi_backend
from ccong.optimize.casadi_backend import CasadiWindowSolver
from ccong.optimize.feasibility import feasible_plan
from ccong.optimize.ipopt import PROFILE_ENV
from ccong.optimize.mpc import _solve_window, free_flow_window, rules_shape_least_control, screens_free_flow
from ccong.optimize.window import WindowProblem


def _window(t0: int, options: AnalysisOptions | None = None, steps: int = 40) -> WindowProblem:
    s = synthetic_bottleneck(5500)
    traj = simulate(s.params, s.initial_model_state, None, s.exogenous)
    return WindowProblem(s.params, traj.state(t0), s.exogenous.window(t0, steps), t0, None,
                         options or AnalysisOptions())


def _solve(problem: WindowProblem, profile: str) -> tuple[dict[str, np.ndarray], object]:
    plan, record = _solve_window(problem, CasadiWindowSolver(profile=profile), None, 5, 1, SolverLimits(), 0,
                                 None, None)
    return plan, record


def test_a_free_flow_window_is_not_solved_and_gets_what_the_solve_applies() -> None:
    problem = _window(0)
    free, ratio, _ = free_flow_window(problem, feasible_plan(problem, problem.no_control()))
    assert free and ratio < 1.0
    plan, record = _solve(problem, "fast")
    assert record.iterations == 0 and record.starts_tried == 0 and record.succeeded  # type: ignore[attr-defined]
    assert "free flow" in record.start  # type: ignore[attr-defined]
    solved_plan, solved = _solve(problem, "baseline")  # the baseline profile solves it down the cascade
    assert solved.iterations > 0  # type: ignore[attr-defined]
    assert "const-150" in solved.start  # type: ignore[attr-defined]  # and applies no control as well
    np.testing.assert_allclose(plan[SPEED_LIMIT], solved_plan[SPEED_LIMIT])


def test_a_window_that_jams_under_no_control_is_solved_and_controlled() -> None:
    problem = _window(100)
    free, ratio, _ = free_flow_window(problem, feasible_plan(problem, problem.no_control()))
    assert not free and ratio > 1.0
    plan, record = _solve(problem, "fast")
    assert record.iterations > 0  # type: ignore[attr-defined]
    assert "const-150" not in record.start  # type: ignore[attr-defined]
    assert np.min(plan[SPEED_LIMIT]) < 149.0


def test_the_screen_is_off_for_an_emission_measure_and_in_the_baseline_profile() -> None:
    co2 = _window(0, AnalysisOptions(measure="co2"))  # slowing free traffic can lower an emission
    assert not screens_free_flow(CasadiWindowSolver(profile="fast"), co2)
    assert screens_free_flow(CasadiWindowSolver(profile="fast"), _window(0))
    assert not screens_free_flow(CasadiWindowSolver(profile="baseline"), _window(0))


RULES = [ConstraintOptions(max_temporal_step_kmh=10.0), ConstraintOptions(hold_steps=5),
         ConstraintOptions(max_spatial_step_kmh=5.0, max_temporal_step_kmh=25.0)]


@pytest.mark.parametrize("rules", RULES)
def test_under_rules_a_free_window_is_screened_when_no_control_is_feasible(rules: ConstraintOptions) -> None:
    """No limit before the window (or every limit at 150): the no-control plan obeys the rules, so the
    constrained window, whose feasible set is the unconstrained one's cut down, has the same optimum."""
    options = AnalysisOptions(constraints=rules)
    at_max = {SPEED_LIMIT: np.full(synthetic_bottleneck(5500).params.n_controlled, 150.0)}
    for before in (None, at_max):
        problem = _window(0, options)
        problem.previous = before
        plan, record = _solve(problem, "fast")
        assert record.iterations == 0 and "free flow" in record.start  # type: ignore[attr-defined]
        np.testing.assert_array_equal(plan[SPEED_LIMIT], 150.0)
        assert not rules_shape_least_control(problem, plan)


@pytest.mark.parametrize("rules", RULES)
def test_under_rules_a_window_whose_past_limits_still_bind_is_solved(rules: ConstraintOptions) -> None:
    """A limit of 60 km/h just before the window: the temporal bound ramps it up, and a hold block begun
    under it keeps it, so the least-control plan is shaped by the past and the window is solved."""
    options = AnalysisOptions(constraints=rules)
    problem = _window(2, options)  # step 2: inside the hold block that began at step 0
    problem.previous = {SPEED_LIMIT: np.full(problem.params.n_controlled, 60.0)}
    least = feasible_plan(problem, problem.no_control())
    assert rules_shape_least_control(problem, least)
    assert free_flow_window(problem, least)[0]  # free flow, yet not screened
    _, record = _solve(problem, "fast")
    assert record.iterations > 0 and "free flow" not in record.start  # type: ignore[attr-defined]


def test_a_run_with_the_screen_gives_the_baseline_controllable_congestion(monkeypatch: pytest.MonkeyPatch) -> None:
    """Peak 5500's first 200 steps: free flow, then the jam forms; the screened windows are the free ones."""
    scenario = synthetic_bottleneck(5500, 200)
    summaries = {}
    for name in ("fast", "baseline"):
        monkeypatch.setenv(PROFILE_ENV, name)
        casadi_backend._CACHE.clear()
        result = run_analysis(scenario, AnalysisOptions())
        summaries[name] = (result.summary, result.windows)
    fast, fast_windows = summaries["fast"]
    base, _ = summaries["baseline"]
    screened = [w for w in fast_windows if "free flow" in w["start"]]
    assert 0 < len(screened) < len(fast_windows)
    assert fast["windows_free_flow"] == len(screened) and base["windows_free_flow"] == 0
    assert all(w["iterations"] == 0 for w in screened)
    assert fast["windows_failed"] == 0 == base["windows_failed"]
    assert fast["controllable_congestion"] == pytest.approx(base["controllable_congestion"], abs=1e-4)


def test_a_constrained_run_screens_the_free_windows_and_applies_what_the_baseline_does(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The first 60 steps of peak 5500 under S_spat 5, S_temp 25: the screened windows get the limits the
    baseline's binding-set solves apply there, and the run the same CC."""
    scenario = synthetic_bottleneck(5500, 60)
    options = AnalysisOptions(constraints=ConstraintOptions(max_spatial_step_kmh=5.0, max_temporal_step_kmh=25.0))
    runs = {}
    for name in ("fast", "baseline"):
        monkeypatch.setenv(PROFILE_ENV, name)
        casadi_backend._CACHE.clear()
        runs[name] = run_analysis(scenario, options)
    fast, base = runs["fast"], runs["baseline"]
    screened = [w for w in fast.windows if "free flow" in w["start"]]
    assert screened and fast.summary["windows_free_flow"] == len(screened)
    assert base.summary["windows_free_flow"] == 0 and all(w["iterations"] > 0 for w in base.windows)
    for w in screened:
        rows = slice(w["t_start"], w["t_start"] + 5)
        np.testing.assert_allclose(fast.fields["speed_limits"][rows], base.fields["speed_limits"][rows], atol=1e-6)
    assert fast.summary["windows_failed"] == 0 == base.summary["windows_failed"]
    assert fast.summary["controllable_congestion"] == pytest.approx(base.summary["controllable_congestion"], abs=1e-6)
