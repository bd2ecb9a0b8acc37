"""The exact plant over a whole scenario: a plan (or none) in, the trajectory and its metrics out.

Every reported number comes from here: the engine's uncontrolled and controlled runs, the full-horizon
plan, the controllers and an agency's plan are all re-simulated by :func:`simulate_plan` and measured by
:func:`metrics_of` and :func:`measures_of`. It imports no optimizer, so the controllers can use it without
the engine.
"""

from __future__ import annotations

import numpy as np

from ccong.analysis.metrics import CongestionMetrics, freeflow_tts_veh_h, vehicles_served
from ccong.analysis.result import Geometry
from ccong.measures import MEASURES
from ccong.model.metanet import SPEED_LIMIT
from ccong.model.ops import EXACT
from ccong.model.simulate import Plan, Trajectory, simulate
from ccong.scenario import Scenario, ScenarioError


def geometry_of(scenario: Scenario) -> Geometry:
    a = scenario.arrays
    return Geometry(
        length_km=a.length_km.tolist(),
        lanes=a.lanes.tolist(),
        control_first=scenario.control_zone.first_segment,
        control_last=scenario.control_zone.last_segment,
        step_s=scenario.step_s,
        on_ramps=[r.segment for r in scenario.on_ramps],
        off_ramps=[r.segment for r in scenario.off_ramps],
    )


def simulate_plan(scenario: Scenario, plan: Plan | np.ndarray | None) -> Trajectory:
    """The exact plant over the whole period, without control or under a plan: control input -> (T, size),
    or an array of speed limits (T x n_controlled)."""
    if isinstance(plan, np.ndarray):
        plan = {SPEED_LIMIT: plan}
    with np.errstate(invalid="ignore", over="ignore"):
        traj = simulate(scenario.params, scenario.initial_model_state, plan, scenario.exogenous)
    if not traj.finite or traj.rho.min() < -1e-9:
        bad = int(np.argmax(~np.isfinite(traj.rho).all(axis=1) | (traj.rho.min(axis=1) < -1e-9)))
        hints = "; ".join(scenario.stability_warnings()) or (
            "check the parameters (nu_km2_h, kappa_veh_km_lane, tau_s) and the step against the segment length")
        raise ScenarioError(f"the METANET update diverged at step {bad} (density NaN or negative): {hints}")
    return traj


def metrics_of(scenario: Scenario, uncontrolled: Trajectory, controlled: Trajectory) -> CongestionMetrics:
    p, exo = scenario.params, scenario.exogenous
    return CongestionMetrics(
        uncontrolled_tts_veh_h=uncontrolled.tts_veh_h(p),
        controlled_tts_veh_h=controlled.tts_veh_h(p),
        freeflow_tts_veh_h=freeflow_tts_veh_h(p, exo),
        vehicles=vehicles_served(p, exo),
    )


def state_fields(tag: str, traj: Trajectory) -> dict[str, np.ndarray]:
    out = {f"density_{tag}": traj.rho, f"speed_{tag}": traj.v, f"flow_{tag}": traj.q, f"queue_{tag}": traj.w}
    if traj.ramp_queue.shape[1]:
        out[f"ramp_queue_{tag}"] = traj.ramp_queue
        out[f"ramp_flow_{tag}"] = traj.q_ramp
    return out


def measures_of(scenario: Scenario, uncontrolled: Trajectory, controlled: Trajectory) -> dict[str, dict[str, float]]:
    """Every registered measure of both runs, its floor and its controllable share."""
    p, exo = scenario.params, scenario.exogenous
    out: dict[str, dict[str, float]] = {}
    for key, m in MEASURES.items():
        unc = float(m.value(EXACT, p, uncontrolled))
        con = float(m.value(EXACT, p, controlled))
        floor = float(m.floor(p, exo))
        excess = unc - floor
        share = 1.0 - (con - floor) / excess if excess > 1e-9 * max(abs(unc), 1.0) else 0.0
        out[key] = {"label": m.label, "unit": m.unit, "uncontrolled": unc, "controlled": con, "floor": floor,  # type: ignore[dict-item]
                    "controllable": share}
    return out
