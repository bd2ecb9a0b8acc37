"""The size limits of a scenario and of an analysis's options (settings in ``ccong.settings``: ``CCONG_MAX_*``).

Every refusal is a 422 naming the field and the limit. The other limits: a request body's size
(:mod:`ccong.api.http.body_limit`, 413), a CSV table's rows before parsing (:mod:`ccong.api.http.multipart_precheck`),
an agency's active analyses (:mod:`ccong.api.services.quota`, 429).
"""

from __future__ import annotations

from ccong.analysis.options import AnalysisOptions
from ccong.api.http.errors import ApiError
from ccong.checks import implausible_demand
from ccong.io.finite import first_non_finite
from ccong.scenario import Scenario
from ccong.settings import Settings


def check_segments(settings: Settings, n: int, field: str = "segments") -> None:
    check_segment_count(settings.max_segments, n, field)


def check_segment_count(max_segments: int, n: int, field: str = "segments") -> None:
    """The one refusal of too many segments, whichever way the corridor came (JSON body or file, CSV table,
    observed day): the limit is CCONG_MAX_SEGMENTS, as the schema's maxItems says, never the engine's own
    bound (a 401-segment body answered pydantic's 'List should have at most 400 items' while the limit
    was 200)."""
    if n > max_segments:
        raise ApiError(422, f"{field}: the corridor has {n} segments; the limit is {max_segments} "
                       "(CCONG_MAX_SEGMENTS): merge segments or split the corridor", field)


def check_scenario(settings: Settings, scenario: Scenario, prefix: str = "") -> None:
    """Size limits and numerically impossible demand of a scenario (its own validation has run)."""
    check_segments(settings, scenario.n_segments, f"{prefix}segments")
    if scenario.steps > settings.max_steps:
        field = f"{prefix}steps"
        raise ApiError(422, f"{field}: the scenario has {scenario.steps} steps; the limit is {settings.max_steps} "
                       "(CCONG_MAX_STEPS): analyse a shorter period or use a longer step_s", field)
    msg = implausible_demand(scenario)
    if msg is not None:
        raise ApiError(422, msg, f"{prefix}demand_veh_h")


def check_options(settings: Settings, options: AnalysisOptions, prefix: str = "options") -> AnalysisOptions:
    """Horizons and solver budgets within the limits; the total budget defaults to ``max_analysis_s``."""
    bad = first_non_finite(options.model_dump(mode="python"), prefix)
    if bad is not None:
        raise ApiError(422, f"{bad} is not a finite number; give a number (or leave it out for no bound)", bad)
    n_p, n_c = options.horizons
    hold = options.constraints.hold_steps
    np_field = f"{prefix}.np" if options.np is not None or hold is None else f"{prefix}.constraints.hold_steps"
    nc_field = f"{prefix}.nc" if options.nc is not None or hold is None else f"{prefix}.constraints.hold_steps"
    ramp_raised = options.np is None and n_p > options.paper_horizons[0]
    if ramp_raised:  # the default Np covers the temporal bound's ramp
        np_field = f"{prefix}.constraints.max_temporal_step_kmh"
    if n_p > settings.max_np:
        hint = (" (the temporal bound's ramp sets it: give a larger max_temporal_step_kmh, or np explicitly)"
                if ramp_raised else "")
        raise ApiError(422, f"{np_field}: the prediction horizon is {n_p} steps; the limit is {settings.max_np} "
                       f"(CCONG_MAX_NP){hint}", np_field)
    if n_c > settings.max_nc:
        raise ApiError(422, f"{nc_field}: the control horizon is {n_c} steps; the limit is {settings.max_nc} "
                       "(CCONG_MAX_NC)", nc_field)
    if options.max_cpu_s > settings.max_window_cpu_s:
        field = f"{prefix}.max_cpu_s"
        raise ApiError(422, f"{field} = {options.max_cpu_s:g} s per window is above the limit of "
                       f"{settings.max_window_cpu_s:g} s (CCONG_MAX_WINDOW_CPU_S)", field)
    if options.max_total_s is not None and options.max_total_s > settings.max_analysis_s:
        field = f"{prefix}.max_total_s"
        raise ApiError(422, f"{field} = {options.max_total_s:g} s is above the limit of {settings.max_analysis_s:g} s "
                       "per analysis (CCONG_MAX_ANALYSIS_S)", field)
    if options.max_total_s is None:
        options = options.model_copy(update={"max_total_s": settings.max_analysis_s})
    return options


