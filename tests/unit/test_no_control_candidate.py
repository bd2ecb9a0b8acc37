"""No control is a candidate of every analysis, so its controllable share is never below zero (issue 29)."""

from __future__ import annotations

import numpy as np

from ccong.analysis.candidate_plans import NO_CONTROL, no_control_candidate
from ccong.analysis.engine import simulate_plan
from ccong.analysis.options import AnalysisOptions, ConstraintOptions, RampMeteringOptions
from ccong.builtin import synthetic_merge
from ccong.interventions import interventions_of
from ccong.model.metanet import SPEED_LIMIT
from ccong.optimize.constraints import violations


def test_the_no_control_plan_obeys_every_rule_and_is_the_uncontrolled_run() -> None:
    s = synthetic_merge(steps=60)
    options = AnalysisOptions(
        interventions=["vsl", "rm"],
        constraints=ConstraintOptions(hold_steps=6, min_speed_limit_kmh=30.0, max_spatial_step_kmh=10.0,
                                      max_temporal_step_kmh=5.0),
        ramp_metering=RampMeteringOptions(min_rate_veh_h=300.0, hold_steps=6))
    c = no_control_candidate(s, options)
    assert c.spec.label == NO_CONTROL and c.run is None
    assert not violations(options.constraints, c.plan[SPEED_LIMIT])
    for kind in interventions_of(options.interventions):
        lo, hi = kind.bounds(s.params, options)
        values = c.plan[kind.input]
        assert values.shape[0] == s.steps and np.all(values >= lo - 1e-9) and np.all(values <= hi + 1e-9)
        assert np.ptp(values, axis=0).max() == 0.0  # constant: every hold and difference rule holds
    # nothing posted: the plan re-simulated is the uncontrolled run (the corridor's v_free is below 150 km/h)
    uncontrolled = simulate_plan(s, None)
    assert np.array_equal(simulate_plan(s, c.plan).rho, uncontrolled.rho)
    assert np.array_equal(c.trajectory.rho, uncontrolled.rho)
    assert c.value == uncontrolled.tts_veh_h(s.params)


def test_no_control_wins_over_a_worse_plan_and_a_rollout_that_only_ties_and_the_share_is_zero() -> None:
    """The choice among candidates (``chosen_candidate``), on plans re-simulated on the exact model: the own
    MPC's candidate here posts 20 km/h on the whole control zone for the whole period (slower than no control),
    and the rollout's plan is no control itself (a rollout whose every window was refused); no control wins, its
    controllable share is exactly 0, never the worse plan's negative one."""
    from ccong.analysis.candidate_plans import Candidate, CandidateSpec, chosen_candidate
    from ccong.analysis.engine import metrics_of
    from ccong.builtin import synthetic_bottleneck
    from ccong.optimize.mpc import MpcRun

    s = synthetic_bottleneck(5500, 240)
    options = AnalysisOptions()
    uncontrolled = simulate_plan(s, None)
    nothing = no_control_candidate(s, options, uncontrolled)
    slow = {SPEED_LIMIT: np.full((s.steps, s.params.n_controlled), 20.0)}
    slow_traj = simulate_plan(s, slow)
    own = Candidate(CandidateSpec(("vsl",), "tts"), MpcRun(slow, []), slow, slow_traj, slow_traj.tts_veh_h(s.params), 0.0)
    tie = Candidate(CandidateSpec(("vsl",), "tts", rollout=True), MpcRun(dict(nothing.plan), []), dict(nothing.plan),
                    simulate_plan(s, nothing.plan), nothing.value, 0.0)
    assert own.value > nothing.value and tie.value == nothing.value
    assert metrics_of(s, uncontrolled, own.trajectory).controllable_congestion < 0  # the worse plan's share
    chosen = chosen_candidate([own, tie, nothing])
    assert chosen is nothing and chosen.run is None
    assert metrics_of(s, uncontrolled, chosen.trajectory).controllable_congestion == 0.0
    # a rollout strictly better than no control is chosen
    better = Candidate(tie.spec, tie.run, tie.plan, tie.trajectory, nothing.value - 1e-6, 0.0)
    assert chosen_candidate([own, better, nothing]) is better
