"""The typed result of an analysis (``AnalysisOut.result``): the summary of ``ccong run --json``.

The known fields are declared with their units so that a generated client gets attributes, not a bare
object; the engine adds fields as it grows (bounds, per-measure values, ramp fields), so every model here
keeps fields it does not declare (``extra="allow"``) and every declared field may be missing or null (a
result stored by an older version, or a non-finite number stored as null).

Two delays, two definitions (both are right; they answer different questions):

- ``uncontrolled_delay_veh_h`` (and ``controlled_delay_veh_h``): the paper's delay, TTS - T_FF, where the
  free-flow time T_FF counts every vehicle of the period's **demand** (mainline and on-ramps) over the
  segments it drives at v_free. Controllable congestion is defined on it.
- ``planner_metrics.<run>.delay_veh_h``: the planner's (FHWA) delay, VHT - free-flow time of the
  vehicle-km **actually driven** within the period (sum of q x L / v_free over the cells and steps).

VHT equals TTS (both count the origin queue), so the two differ only in the free-flow time: the vehicle-km
driven in the period add the vehicles already on the corridor at the start (the initial state) and miss the
kilometres not yet driven by vehicles still on the corridor or queued at the end. A period that ends more
congested than it starts has the planner's delay above the paper's (e.g. 69.26 vs 65.04 veh-h); the synthetic
bottleneck at 5500 veh/h (720 steps, uncontrolled) has 612.76 vs 615.43 veh-h, its start holding more.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class _Open(BaseModel):
    model_config = ConfigDict(extra="allow")


Num = float | None


class PlannerMetrics(_Open):
    """Planner (FHWA-style) measures of one run's fields over the period."""

    vht_veh_h: Num = Field(default=None, description="vehicle-hours travelled, origin queue included")
    vkt_veh_km: Num = Field(default=None, description="vehicle-km travelled in the period")
    vmt_veh_mi: Num = Field(default=None, description="vehicle-miles travelled")
    free_flow_time_veh_h: Num = Field(default=None, description="free-flow time of the vehicle-km driven "
                                      "(sum q x L / v_free)")
    delay_veh_h: Num = Field(default=None, description="planner's delay: vht_veh_h - free_flow_time_veh_h, the "
                             "free-flow time of the vehicle-km actually driven in the period (not the paper's "
                             "delay, whose free-flow time counts the period's demand: see uncontrolled_delay_veh_h)")
    travel_time_index: Num = Field(default=None, description="vht / free-flow time")
    mean_speed_kmh: Num = None
    phed_threshold_kmh: Num = None
    phed_threshold_mph: Num = None
    posted_speed_limit_kmh: Num = None
    excessive_delay_veh_h: Num = Field(default=None, description="delay below the PHED threshold speed")
    phed_person_h: Num = Field(default=None, description="peak hours of excessive delay, person-h")
    vehicle_occupancy: Num = None
    period_h: Num = None


class MeasureReport(_Open):
    """One performance measure of the uncontrolled and controlled runs (``ccong.measures``)."""

    label: str | None = None
    unit: str | None = Field(default=None, description="veh-h for TTS, kg for emissions, L for fuel")
    uncontrolled: Num = None
    controlled: Num = None
    floor: Num = Field(default=None, description="J_floor: the value with every vehicle at free flow")
    controllable: Num = Field(default=None, description="1 - (controlled - floor) / (uncontrolled - floor)")


class BoundReport(_Open):
    """How good the bound is: the MPC's controllable share beside the full-horizon optimum's (issue 12)."""

    measure: str | None = Field(default=None, description="the measure the shares are of (tts = controllable congestion)")
    mpc: Num = Field(default=None, description="the MPC's controllable share")
    full_horizon: Num = Field(default=None, description="the full-horizon NLP's (null unless bound = full-horizon)")
    best: Num = Field(default=None, description="the best found")
    gap_pp: Num = Field(default=None, description="best - MPC, percentage points")
    starts: int | None = None
    limit_stopped_a_solve: bool | None = Field(default=None, description="an IPOPT iteration or time limit "
                                               "stopped a solve")
    full_horizon_wall_s: Num = None
    full_horizon_cpu_s: Num = Field(default=None, description="CPU seconds of the full-horizon solve (the wall "
                                    "time includes waiting on a busy machine)")
    full_horizon_source: str | None = None
    upper_bound: Num = Field(default=None, description="a certified upper bound, where one is known")
    upper_bound_note: str | None = None


class CandidateReport(_Open):
    """One MPC the analysis ran and chose among (``ccong.analysis.candidate_plans``), or the no-control plan (the
    last row: no interventions, label "no-control", every share 0)."""

    interventions: list[str] | None = Field(default=None, description="what this MPC controlled (none: the "
                                            "no-control plan)")
    measure: str | None = Field(default=None, description="what it minimised")
    label: str | None = None
    objective_value: Num = Field(default=None, description="the analysis's measure of its plan, re-simulated "
                                 "(the measure's unit)")
    controllable: dict[str, Num] | None = Field(default=None, description="every measure's controllable share "
                                                "of its plan (tts = controllable congestion)")
    windows_failed: int | None = None
    wall_s: Num = None
    chosen: bool | None = Field(default=None, description="its plan is the one reported")


class RampReport(_Open):
    """A queued on-ramp of the analysis."""

    segment: int | None = Field(default=None, description="the segment it joins")
    capacity_veh_h: Num = None
    metered: bool | None = None
    max_queue_veh: Num = Field(default=None, description="the queue limit applied (null = none)")


class ResultSummary(_Open):
    """The summary of one analysis (``ccong run --json``); more fields may be present."""

    scenario: str | None = None
    uncontrolled_tts_veh_h: Num = Field(default=None, description="total time spent without control, veh-h")
    controlled_tts_veh_h: Num = Field(default=None, description="total time spent with the MPC's limits, veh-h")
    freeflow_tts_veh_h: Num = Field(default=None, description="T_FF: the demand's vehicles at free-flow speed over "
                                    "the segments each drives, veh-h")
    uncontrolled_delay_veh_h: Num = Field(default=None, description="the paper's delay without control: "
                                          "uncontrolled_tts_veh_h - freeflow_tts_veh_h (T_FF from the demand)")
    controlled_delay_veh_h: Num = Field(default=None, description="the paper's delay with control: "
                                        "controlled_tts_veh_h - freeflow_tts_veh_h")
    controllable_congestion: Num = Field(default=None, description="1 - controlled / uncontrolled delay (0 when "
                                         "uncongested)")
    delay_per_vehicle_min: Num = Field(default=None, description="uncontrolled delay per vehicle, min")
    tt_reduced_per_vehicle_min: Num = Field(default=None, description="travel time saved per vehicle, min")
    vehicles: Num = Field(default=None, description="vehicles of the period's demand")
    congested: bool | None = None
    windows: int | None = Field(default=None, description="MPC windows solved")
    windows_failed: int | None = Field(default=None, description="windows where no start succeeded (no solve "
                                       "beat the best start plan): windows_unconverged + windows_kept_start")
    windows_unconverged: int | None = Field(default=None, description="windows where no solve converged to a "
                                            "feasible plan; the best feasible start was applied")
    windows_kept_start: int | None = Field(default=None, description="windows whose solves converged but "
                                           "re-simulated worse than the best start plan; the best feasible plan seen "
                                           "(as a rule that start) was applied")
    kept_start_gap_max: Num = Field(default=None, description="the largest relative excess of such a window's "
                                    "best converged plan over its kept start (the smoothed model's mismatch); "
                                    "null when none")
    backend: str | None = None
    formulation: str | None = None
    np: int | None = None
    nc: int | None = None
    steps: int | None = None
    step_s: Num = None
    planner_metrics: dict[str, PlannerMetrics] | None = Field(
        default=None, description="planner measures per run: uncontrolled, controlled (and observed for an "
        "observed day)")
    interventions: list[str] | None = Field(default=None, description="what was controlled: vsl, rm")
    measure: str | None = Field(default=None, description="the measure the optimizer minimised")
    measures: dict[str, MeasureReport] | None = Field(
        default=None, description="every measure (tts, co2, nox, hc, co, fuel) of both runs; "
        "controllable_<key> repeats each share at the top level")
    bound: BoundReport | None = None
    plan_from: str | None = Field(default=None, description="the candidate whose plan is reported: "
                                  "'interventions / measure', or 'no-control' where every MPC's plan "
                                  "re-simulated worse than no control (controllable shares 0)")
    no_control_won: bool | None = Field(default=None, description="the no-control plan beat every MPC's, so "
                                        "the result is no control (plan_from 'no-control', a warning says so)")
    candidates: list[CandidateReport] | None = Field(
        default=None, description="every MPC the analysis ran, in the order run (its own first), then the "
        "no-control plan")
    ramps: list[RampReport] | None = Field(default=None, description="the queued on-ramps (ramp_* fields' columns)")
    fidelity: Literal["full", "screen"] | None = Field(
        default=None, description="full: the MPC as set; screen: the screening estimate (options.fidelity, issue 30), "
        "its plan re-simulated on the exact model, so its CC is achievable, possibly lower than the full MPC's "
        "(null: a result stored before fidelity existed, a full MPC)")
    screen_error_points: Num = Field(default=None, description="a screen's stated error: the largest absolute "
                                     "difference of its CC from the full MPC's over the measured cases, percentage "
                                     "points (null for a full MPC)")
    screen_error_basis: str | None = Field(default=None, description="where screen_error_points comes from (the "
                                           "cases measured, docs/results/screen.md); null for a full MPC")
    screen_windows: Literal["condensed", "multiple-shooting"] | None = Field(
        default=None, description="how a screen solved its windows: condensed (single shooting over 100 s control "
        "blocks, L-BFGS; the delay measure) or multiple-shooting (the full MPC's window NLP; other measures); null "
        "for a full MPC")
    warnings: list[str] | None = None
    wall_s: Num = None
