"""The window solver's profiles (issue 14): ``fast`` (the default), ``baseline`` (before that issue) and
``warm`` (the "previous" start from the previous window's shifted multipliers) reach the same window optimum
and the same controllable congestion; an unknown profile is refused by name."""

from __future__ import annotations

import numpy as np
import pytest
from ccong_testkit.scenarios import jammed

from ccong.analysis.engine import run_analysis
from ccong.analysis.options import AnalysisOptions, SolverLimits
from ccong.builtin import synthetic_bottleneck
from ccong.model import simulate
from ccong.model.metanet import SPEED_LIMIT
from ccong.optimize import casadi_backend
from ccong.optimize.casadi_backend import CasadiWindowSolver, set_blas_threads
from ccong.optimize.ipopt import DEFAULT_SOLVER_PROFILE, PROFILE_ENV, SOLVER_PROFILES, solver_profile
from ccong.optimize.window import WindowProblem, make_start, window_objective_exact


def _congested_window(steps: int = 12, t0: int = 120) -> WindowProblem:
    s = synthetic_bottleneck(5500)
    traj = simulate(s.params, s.initial_model_state, None, s.exogenous)
    return WindowProblem(s.params, traj.state(t0), s.exogenous.window(t0, steps), t0, None, AnalysisOptions())


def test_profiles_reach_the_same_window_optimum() -> None:
    problem = _congested_window()
    start = make_start(problem, "mean", {SPEED_LIMIT: np.full((problem.steps, 15), float(problem.start.v.mean()))})
    sols = {name: CasadiWindowSolver(profile=name).solve(problem, start, SolverLimits()) for name in SOLVER_PROFILES}
    for sol in sols.values():
        assert sol.converged, sol.status
    fast, base = sols["fast"], sols["baseline"]
    assert abs(fast.objective - base.objective) <= 1e-6 * abs(base.objective)
    exact = {name: window_objective_exact(problem, sol.plan) for name, sol in sols.items()}
    assert abs(exact["fast"] - exact["baseline"]) <= 1e-6 * exact["baseline"]
    assert exact["fast"] < window_objective_exact(problem, start.plan)


def test_profiles_give_the_same_controllable_congestion(monkeypatch: pytest.MonkeyPatch) -> None:
    scenario = jammed(steps=60, t0=100)  # windows in the jam: the free-flow screen leaves them to the solver
    cc = {}
    for name in SOLVER_PROFILES:
        monkeypatch.setenv(PROFILE_ENV, name)
        casadi_backend._CACHE.clear()
        summary = run_analysis(scenario, AnalysisOptions()).summary
        assert summary["windows_failed"] == 0
        cc[name] = summary["controlled_delay_veh_h"]
    assert abs(cc["fast"] - cc["baseline"]) <= 1e-4 * max(abs(cc["baseline"]), 1.0)
    assert abs(cc["warm"] - cc["fast"]) <= 1e-4 * max(abs(cc["fast"]), 1.0)


def test_the_warm_profile_starts_from_the_previous_windows_multipliers(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(PROFILE_ENV, "warm")
    casadi_backend._CACHE.clear()
    run_analysis(jammed(steps=60, t0=100), AnalysisOptions())
    (_, _, windows), = casadi_backend._CACHE.values()
    full = windows[40]  # the full-length windows carry multipliers to the next one
    assert {profile for _, _, profile in full._solvers} == {"fast", "warm"}


def test_shift_blocks_moves_each_block_by_whole_steps() -> None:
    from ccong.optimize.casadi_backend import shift_blocks

    a = np.arange(6.0).reshape((2, 3), order="F")  # 2 rows, steps 0..2: columns [0 1], [2 3], [4 5]
    b = np.array([[10.0, 11.0]])
    vec = np.concatenate([a.ravel(order="F"), b.ravel(order="F")])
    out = shift_blocks(vec, [(2, 3), (1, 2)], 1)
    assert out.tolist() == [2.0, 3.0, 4.0, 5.0, 4.0, 5.0, 11.0, 11.0]
    assert shift_blocks(vec, [(2, 3), (1, 2)], 5).tolist() == [4.0, 5.0] * 3 + [11.0, 11.0]


def test_the_profile_comes_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(PROFILE_ENV, raising=False)
    assert solver_profile() == DEFAULT_SOLVER_PROFILE
    monkeypatch.setenv(PROFILE_ENV, "baseline")
    assert CasadiWindowSolver().profile == "baseline"
    monkeypatch.setenv(PROFILE_ENV, "turbo")
    with pytest.raises(ValueError, match="CCONG_SOLVER_PROFILE = 'turbo' is unknown; use one of fast, baseline"):
        CasadiWindowSolver()


def test_blas_threads_follow_the_profile() -> None:
    set_blas_threads(1)
    lib = casadi_backend._BLAS["lib"]
    if lib is None:
        pytest.skip("this casadi wheel bundles no OpenBLAS")
    assert lib.openblas_get_num_threads() == 1
    set_blas_threads(None)
    assert lib.openblas_get_num_threads() == casadi_backend._BLAS["default"]
