"""Operational constraints (paper, "Operational Constraints"): the applied field obeys each one."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from pydantic import ValidationError

from ccong.analysis.engine import run_analysis
from ccong.analysis.options import AnalysisOptions, ConstraintOptions
from ccong.scenario import Scenario

SHORT = {"np": 20, "nc": 5}


def _limits(scenario: Scenario, **constraints: float) -> tuple[np.ndarray, dict]:
    result = run_analysis(scenario, AnalysisOptions(**SHORT, constraints=ConstraintOptions(**constraints)))
    return result.fields["speed_limits"], result.summary


def test_unconstrained_control_is_active_here(jammed_scenario: Scenario) -> None:
    """The reference for the tests below: without constraints the limits vary in time and space."""
    u, s = _limits(jammed_scenario)
    assert s["controllable_congestion"] > 0.0 and s["active_limit_share"] > 0.05
    assert u.min() < 60.0
    assert np.abs(np.diff(u, axis=1)).max() > 20 and np.abs(np.diff(u, axis=0)).max() > 10


def test_minimum_speed_limit(jammed_scenario: Scenario) -> None:
    u, s = _limits(jammed_scenario, min_speed_limit_kmh=60.0)
    assert u.min() >= 60.0 - 1e-6
    assert s["windows_failed"] == 0


def test_spatial_smoothness(jammed_scenario: Scenario) -> None:
    u, _ = _limits(jammed_scenario, max_spatial_step_kmh=5.0)
    assert np.abs(np.diff(u, axis=1)).max() <= 5.0 + 1e-4


def test_temporal_smoothness_across_window_boundaries(jammed_scenario: Scenario) -> None:
    u, _ = _limits(jammed_scenario, max_temporal_step_kmh=2.0)
    # rows 4->5, 9->10, ... are the boundaries between windows (Nc = 5)
    assert np.abs(np.diff(u, axis=0)).max() <= 2.0 + 1e-4


def test_hold_length(jammed_scenario: Scenario) -> None:
    hold = 4
    result = run_analysis(jammed_scenario, AnalysisOptions(constraints=ConstraintOptions(hold_steps=hold)))
    assert (result.summary["np"], result.summary["nc"]) == (2 * hold, hold)
    u = result.fields["speed_limits"]
    for t in range(1, len(u)):
        if t % hold:
            assert np.array_equal(u[t], u[t - 1]), t


def test_min_speed_limit_above_free_flow_leaves_nothing_to_control(jammed_scenario: Scenario) -> None:
    _, s = _limits(jammed_scenario, min_speed_limit_kmh=125.0)  # v_free = 120 km/h everywhere
    assert s["controllable_congestion"] == pytest.approx(0.0, abs=1e-9)


def test_contradictory_setting_is_rejected_before_any_solve() -> None:
    with pytest.raises(ValidationError, match="min_speed_limit_kmh"):
        ConstraintOptions(min_speed_limit_kmh=160.0)
    proc = subprocess.run(
        [sys.executable, "-m", "ccong.cli", "run", "synthetic-bottleneck", "--steps", "20", "--min-speed-limit", "160",
         "--json"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "min_speed_limit_kmh" in proc.stderr and "0..150" in proc.stderr
    assert proc.stdout == ""


def test_a_temporal_bound_raises_the_default_prediction_horizon_to_its_ramp() -> None:
    """A limit needs (150 - U_min) / S_temp steps to come down under a temporal bound; the default Np covers
    that (at most TEMPORAL_NP_MAX), an explicit np wins with a note, and a bound that ramps within 40 steps
    keeps the paper's (40, 5)."""
    from ccong.analysis.options import TEMPORAL_NP_MAX, temporal_ramp_steps

    def opts(np_: int | None = None, **c: float) -> AnalysisOptions:
        return AnalysisOptions(np=np_, constraints=ConstraintOptions(**c))

    assert temporal_ramp_steps(ConstraintOptions(max_temporal_step_kmh=2.0)) == 75
    assert temporal_ramp_steps(ConstraintOptions(max_temporal_step_kmh=2.0, min_speed_limit_kmh=30.0)) == 60
    assert temporal_ramp_steps(ConstraintOptions()) is None
    assert opts().horizons == (40, 5) and opts().horizon_notes() == []
    assert opts(max_temporal_step_kmh=5.0).horizons == (40, 5)  # 30 steps: within the paper's horizon
    raised = opts(max_temporal_step_kmh=2.0)
    assert raised.horizons == (75, 5) and raised.paper_horizons == (40, 5)
    assert "75 steps" in raised.horizon_notes()[0]
    assert opts(max_temporal_step_kmh=0.5).horizons == (TEMPORAL_NP_MAX, 5)
    assert "capped" in opts(max_temporal_step_kmh=0.5).horizon_notes()[0]
    # with a hold H the horizon stays whole hold blocks (the paper's default is 2H, H)
    assert opts(max_temporal_step_kmh=2.0, hold_steps=6).horizons == (78, 6)
    explicit = opts(40, max_temporal_step_kmh=2.0)
    assert explicit.horizons == (40, 5) and "shorter than the 75 steps" in explicit.horizon_notes()[0]


def test_a_result_says_when_a_temporal_bound_raised_its_horizon(jammed_scenario: Scenario) -> None:
    result = run_analysis(jammed_scenario, AnalysisOptions(constraints=ConstraintOptions(max_temporal_step_kmh=2.0)))
    assert result.summary["np"] == 75
    assert any("prediction horizon is 75 steps" in w for w in result.summary["warnings"])
    assert np.abs(np.diff(result.fields["speed_limits"], axis=0)).max() <= 2.0 + 1e-4


def test_a_screen_under_a_slow_temporal_bound_says_the_horizon_of_the_analysis(jammed_scenario: Scenario) -> None:
    """The screen sets its own np (at least the full MPC's): its result's note is the analysis's horizon, never
    'np = ... is shorter' about a horizon the user did not give."""
    slow = AnalysisOptions(fidelity="screen", constraints=ConstraintOptions(max_temporal_step_kmh=1.0))
    result = run_analysis(jammed_scenario, slow)
    assert result.summary["np"] == 120  # the capped ramp: 150 steps wanted
    notes = [w for w in result.summary["warnings"] if "horizon" in w or "np =" in w]
    assert len(notes) == 1 and "capped at 120" in notes[0] and "shorter than" not in notes[0], notes
