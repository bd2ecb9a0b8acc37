"""``ccong simulate``: the exact model alone, without limits or under an agency's own plan."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from ccong.analysis.result import AnalysisResult
from ccong.cli.common import (
    Subparsers,
    UsageError,
    add_output_args,
    add_scenario_args,
    scenario_from_args,
    write_outputs,
)
from ccong.scenario import Scenario


def register(subparsers: Subparsers) -> None:
    sim = subparsers.add_parser("simulate", help="the exact model alone, without limits or under a plan")
    add_scenario_args(sim, required=False)
    sim.add_argument("--speed-limits", default=None, help="CSV: rows = steps, columns = controlled segments, km/h")
    sim.add_argument("--observed", default=None,
                     help="observed-fields directory: the uncontrolled model of that day (with --params) and its fit "
                          "report (TTS error, MAPE speed and density, per-segment speed error)")
    sim.add_argument("--params", default=None,
                     help="calibrated parameters (ccong-params/1 JSON, or a metanet-calibration results folder)")
    add_output_args(sim)
    sim.set_defaults(func=cmd_simulate)


def read_limits_csv(path: Path, scenario: Scenario) -> np.ndarray:
    """Rows = steps (T), columns = controlled segments (or all segments), km/h; '#' comments allowed
    (the parser the API's plan evaluations use too: ``controllers.plans.parse_speed_limits_csv``)."""
    from ccong.controllers.plans import parse_speed_limits_csv

    try:
        data = path.read_bytes()
    except OSError as exc:
        raise UsageError(f"{path}: cannot read speed limits ({exc.strerror or exc})") from None
    try:
        return parse_speed_limits_csv(data, scenario, str(path))
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def cmd_simulate(args: argparse.Namespace) -> int:
    from ccong.analysis.engine import geometry_of, metrics_of, simulate_plan, state_fields

    if args.observed:
        from ccong.cli.observed import simulate_observed_day

        return simulate_observed_day(args)
    if not args.scenario:
        raise UsageError("give a SCENARIO (a corridor file or a built-in) or --observed DIR --params P.json")
    scenario = scenario_from_args(args)
    limits = read_limits_csv(Path(args.speed_limits), scenario) if args.speed_limits else None
    started = time.perf_counter()
    uncontrolled = simulate_plan(scenario, None)
    planned = simulate_plan(scenario, limits) if limits is not None else uncontrolled
    m = metrics_of(scenario, uncontrolled, planned)
    summary: dict[str, Any] = {
        "scenario": scenario.name,
        "tts_veh_h": planned.tts_veh_h(scenario.params),
        "delay_veh_h": planned.tts_veh_h(scenario.params) - m.freeflow_tts_veh_h,
        "uncontrolled_tts_veh_h": m.uncontrolled_tts_veh_h,
        "freeflow_tts_veh_h": m.freeflow_tts_veh_h,
        "delay_per_vehicle_min": 60 * (planned.tts_veh_h(scenario.params) - m.freeflow_tts_veh_h) / m.vehicles,
        "vehicles": m.vehicles,
        "speed_limits": str(args.speed_limits) if args.speed_limits else None,
        "warnings": scenario.stability_warnings(),
        "wall_s": time.perf_counter() - started,
    }
    if args.out:
        fields = state_fields("uncontrolled", uncontrolled)
        fields.update(state_fields("controlled", planned))
        if limits is not None:
            fields["speed_limits"] = limits
        res = AnalysisResult(summary={**summary, "controllable_congestion": 0.0}, windows=[], fields=fields,
                             geometry=geometry_of(scenario))
        write_outputs(res, Path(args.out), args.units)
    if args.json:
        print(json.dumps(summary, default=float))
    else:
        print(f"{scenario.name}: TTS {summary['tts_veh_h']:.1f} veh-h, delay {summary['delay_veh_h']:.1f} veh-h, "
              f"{summary['vehicles']:.0f} vehicles")
    return 0
