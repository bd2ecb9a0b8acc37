"""A window where no start succeeds is told apart: no solve converged, or solves converged and their
optimum re-simulated no better than the best start plan (the smoothed model's mismatch). Real solves,
on the first, free-flowing steps of the peak-5500 bottleneck (the baseline profile solves every window)."""

from __future__ import annotations

import pytest

from ccong.analysis.engine import run_analysis
from ccong.analysis.options import AnalysisOptions, SolverLimits
from ccong.builtin import synthetic_bottleneck
from ccong.optimize import mpc
from ccong.optimize.casadi_backend import CasadiWindowSolver
from ccong.optimize.window import WindowProblem

OPTIONS = AnalysisOptions(np=10, nc=5)


def _window() -> WindowProblem:
    s = synthetic_bottleneck(5500, steps=20)
    return WindowProblem(s.params, s.initial_model_state, s.exogenous.window(0, 10), 0, None, OPTIONS)


def test_a_converged_window_counts_as_a_success() -> None:
    _, record = mpc._solve_window(_window(), CasadiWindowSolver(profile="baseline"), None, 5, 1, SolverLimits(),
                                  0, None, None)
    assert record.succeeded and not record.unconverged and not record.kept_start
    assert record.kept_start_gap is None


def test_a_window_whose_solves_stop_early_is_unconverged() -> None:
    _, record = mpc._solve_window(_window(), CasadiWindowSolver(profile="baseline"), None, 5, 1,
                                  SolverLimits(max_iter=1), 0, None, None)
    assert all(a["outcome"] != "optimal" for a in record.attempts)
    assert record.unconverged and not record.kept_start and record.kept_start_gap is None


def test_a_converged_optimum_no_better_than_its_start_keeps_the_start(monkeypatch: pytest.MonkeyPatch) -> None:
    # in free flow the window's optimum is no control itself, so it re-simulates equal to that start; asking
    # a success to beat the start by 0.1 % makes every converged solve of this window a kept start
    monkeypatch.setattr(mpc, "TTS_RELATIVE_TOLERANCE", -1e-3)
    plan, record = mpc._solve_window(_window(), CasadiWindowSolver(profile="baseline"), None, 5, 1, SolverLimits(),
                                     0, None, None)
    assert all(a["outcome"] == "optimal" for a in record.attempts)
    assert record.kept_start and not record.unconverged and not record.succeeded
    assert record.kept_start_gap is not None and abs(record.kept_start_gap) < 1e-6
    assert "start plan" in record.start or "control gains" in record.start


def test_the_summary_and_its_warnings_name_both_kinds(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CCONG_SOLVER_PROFILE", "baseline")
    scenario = synthetic_bottleneck(5500, steps=20)
    stopped = run_analysis(scenario, OPTIONS.model_copy(update={"max_iter": 1})).summary
    assert stopped["windows_unconverged"] == stopped["windows_failed"] == stopped["windows"] == 4
    assert stopped["windows_kept_start"] == 0 and stopped["kept_start_gap_max"] is None
    assert any("found no converged plan" in w for w in stopped["warnings"])
    assert not any("the NLP converged" in w for w in stopped["warnings"])

    monkeypatch.setattr(mpc, "TTS_RELATIVE_TOLERANCE", -1e-3)
    kept = run_analysis(scenario, OPTIONS).summary
    assert kept["windows_kept_start"] == kept["windows_failed"] == kept["windows"] == 4
    assert kept["windows_unconverged"] == 0 and abs(kept["kept_start_gap_max"]) < 1e-6
    assert any("the NLP converged" in w for w in kept["warnings"])
    assert not any("found no converged plan" in w for w in kept["warnings"])
