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
