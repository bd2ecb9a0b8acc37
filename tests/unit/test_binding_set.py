"""The binding-set formulation and the relaxed start used for hold, spatial and temporal constraints."""

from __future__ import annotations

import numpy as np
import pytest

from ccong.analysis.engine import run_analysis
from ccong.analysis.options import AnalysisOptions, ConstraintOptions, SolverLimits
from ccong.builtin import synthetic_bottleneck
from ccong.model import simulate
from ccong.model.metanet import SPEED_LIMIT
from ccong.optimize.casadi_backend import CasadiWindowSolver
from ccong.optimize.constraints import violations
from ccong.optimize.feasibility import make_feasible
from ccong.optimize.formulation import next_pattern
from ccong.optimize.pyomo_backend import PyomoWindowSolver
from ccong.optimize.relaxed_start import relaxed_start
from ccong.optimize.window import WindowProblem, make_start, window_objective_exact
from ccong.scenario import Scenario

CONSTRAINED = ConstraintOptions(max_spatial_step_kmh=10.0, max_temporal_step_kmh=5.0)


def _constrained_window(c: ConstraintOptions = CONSTRAINED, steps: int = 12, t0: int = 120) -> WindowProblem:
    """A window inside the jam of the peak-5500 bottleneck with the limit applied before it at 80 km/h."""
    s = synthetic_bottleneck(5500)
    exo = s.exogenous
    traj = simulate(s.params, s.initial_model_state, None, exo)
    return WindowProblem(s.params, traj.state(t0), exo.window(t0, steps), t0,
                         {SPEED_LIMIT: np.full(s.params.n_controlled, 80.0)}, AnalysisOptions(constraints=c))


@pytest.mark.parametrize("constraints", [
    ConstraintOptions(max_spatial_step_kmh=5.0),
    ConstraintOptions(max_temporal_step_kmh=3.0),
    ConstraintOptions(max_spatial_step_kmh=10.0, max_temporal_step_kmh=2.0, min_speed_limit_kmh=30.0),
    ConstraintOptions(hold_steps=4),
    ConstraintOptions(hold_steps=3, max_spatial_step_kmh=15.0),
])
@pytest.mark.parametrize("with_past", [False, True])
def test_make_feasible_obeys_every_constraint(constraints: ConstraintOptions, with_past: bool) -> None:
    rng = np.random.default_rng(7)
    for trial in range(20):
        u = rng.uniform(10.0, 150.0, size=(10, 15))
        u[rng.random(u.shape) < 0.4] = np.nan  # limits that do not bind
        t_start = int(rng.integers(0, 30)) * (constraints.hold_steps or 1)
        past = rng.uniform(40.0, 120.0) + np.cumsum(rng.uniform(-1.0, 1.0, 15)) if with_past else None
        plan = make_feasible(constraints, u, t_start, past)
        assert np.all(np.isfinite(plan))
        if past is None:
            assert violations(constraints, plan, t_offset=t_start) == {}, trial
        else:
            field = np.vstack([past, plan])
            assert violations(constraints, field, t_offset=t_start - 1) == {}, trial


def test_make_feasible_keeps_feasible_binding_limits() -> None:
    """A plan that already obeys the constraints comes back unchanged where it binds."""
    c = ConstraintOptions(max_spatial_step_kmh=10.0, max_temporal_step_kmh=5.0)
    u = np.full((6, 5), np.nan)
    u[:, 2] = [60.0, 62.0, 64.0, 66.0, 68.0, 70.0]
    plan = make_feasible(c, u, 0, None)
    assert np.allclose(plan[:, 2], u[:, 2])
    assert np.allclose(plan[:, 1], u[:, 2] + 10.0) and np.allclose(plan[:, 0], u[:, 2] + 20.0)


def test_next_pattern_flips_only_rows_that_push() -> None:
    pattern = np.array([[1.0, 0.0, 1.0, 0.0]])
    lam = np.array([[0.5, -0.2, 1e-9, 0.0]])
    assert np.array_equal(next_pattern(pattern, lam), [[0.0, 1.0, 1.0, 0.0]])
    assert np.array_equal(next_pattern(pattern, np.zeros((1, 4))), pattern)


def test_binding_set_matches_the_smooth_formulation_on_a_constrained_window() -> None:
    """Same window, same constraints, same start: the exact formulation reaches the paper's optimum,
    and its plan re-simulates on the exact model to its own objective (no smoothing gap in the cap)."""
    problem = _constrained_window()
    start, _ = relaxed_start(problem, CasadiWindowSolver("cap-inequality"),
                             make_start(problem, "mean", {SPEED_LIMIT: np.full((12, 15), 80.0)}), SolverLimits())
    assert start is not None
    sols = {f: CasadiWindowSolver(f).solve(problem, start, SolverLimits()) for f in ("binding-set", "smooth")}
    for f, sol in sols.items():
        assert sol.converged, (f, sol.status)
        field = np.vstack([problem.u_prev, sol.u])
        assert violations(problem.constraints, field, t_offset=problem.t_start - 1) == {}, f
    exact = {f: window_objective_exact(problem, s.plan) for f, s in sols.items()}
    assert exact["binding-set"] <= exact["smooth"] * (1 + 1e-4)
    assert abs(sols["binding-set"].objective - sols["smooth"].objective) <= 1e-3 * sols["smooth"].objective
    assert exact["binding-set"] == pytest.approx(sols["binding-set"].objective, rel=1e-4)
    assert exact["binding-set"] <= window_objective_exact(problem, start.plan)


def test_both_backends_reach_the_same_binding_set_optimum() -> None:
    problem = _constrained_window()
    plan = make_feasible(problem.constraints, np.full((12, 15), 70.0), problem.t_start, problem.u_prev)
    start = make_start(problem, "const-70", {SPEED_LIMIT: plan})
    sols = [s.solve(problem, start, SolverLimits())
            for s in (CasadiWindowSolver("binding-set"), PyomoWindowSolver("binding-set"))]
    assert all(s.converged for s in sols), [s.status for s in sols]
    assert abs(sols[0].objective - sols[1].objective) <= 1e-4 * sols[0].objective


def test_relaxed_start_finds_control_under_a_hold(jammed_scenario: Scenario) -> None:
    """Hold H = 5 with Np = 20: the relaxed start reaches control that pays, at least as much as the
    paper's cascade alone (which starts from plans where no limit binds and the window is flat in u)."""
    c = ConstraintOptions(hold_steps=5)
    cc = {relaxed: run_analysis(jammed_scenario, AnalysisOptions(np=20, nc=5, constraints=c, relaxed_start=relaxed))
          .summary["controllable_congestion"] for relaxed in (True, False)}
    assert cc[True] > 0.01
    assert cc[True] >= cc[False] - 0.005


def test_a_myopic_horizon_does_not_pay_for_ties_with_control() -> None:
    """Hold H = 1 ties the horizons to Np = 2, Nc = 1: within two steps almost every plan ties with no
    control, and picking the controlled side of each tie built a jam no window could see (measured on the
    full peak-5500 run: CC -383 %). Control is applied only where it pays within the horizon."""
    from conftest import jammed

    s = run_analysis(jammed(steps=120, t0=60), AnalysisOptions(constraints=ConstraintOptions(hold_steps=1))).summary
    assert (s["np"], s["nc"]) == (2, 1)
    assert s["controllable_congestion"] >= -1e-6


def test_a_relaxed_start_that_stops_traffic_stays_finite_under_the_speed_floor() -> None:
    """Peak 5500, S_spat 5, S_temp 25, from the uncontrolled state at step 150: the relaxed optimum posts
    ~0 km/h on a segment and the spatial rule spreads it (0, 0, ..., 4, 9 km/h). Without the model's speed
    floor the smoothed model's speeds went negative under that plan and the start needed a floor under its
    limits (10 km/h); with it the start is that plan itself, and its simulation finite with speeds >= 0."""
    s = synthetic_bottleneck(5500)
    traj = simulate(s.params, s.initial_model_state, None, s.exogenous)
    options = AnalysisOptions(constraints=ConstraintOptions(max_spatial_step_kmh=5.0, max_temporal_step_kmh=25.0))
    solver = CasadiWindowSolver("cap-inequality")
    t0 = 150
    problem = WindowProblem(s.params, traj.state(t0), s.exogenous.window(t0, 40), t0, None, options)
    start, record = relaxed_start(problem, solver, make_start(problem, "const-150", problem.no_control()),
                                  SolverLimits())
    assert start is not None and start.traj is not None and record["outcome"] == "optimal"
    assert start.traj.finite and start.traj.v.min() >= 0.0
    assert start.plan[SPEED_LIMIT].min() < 1.0  # the ~0 km/h limits are kept, not floored
    assert not violations(options.constraints, start.plan[SPEED_LIMIT], t_offset=t0)
