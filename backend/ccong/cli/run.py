"""``ccong run``: the controllable congestion of a scenario (the receding-horizon MPC)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from ccong.cli.common import (
    ProgressBar,
    Subparsers,
    UsageError,
    add_output_args,
    add_run_options,
    add_scenario_args,
    options_from_args,
    scenario_from_args,
    write_outputs,
)
from ccong.cli.controllers import add_controller_args, with_controllers


def register(subparsers: Subparsers) -> None:
    run = subparsers.add_parser("run", help="controllable congestion of a scenario (MPC)")
    add_scenario_args(run, required=False)
    run.add_argument("--observed", default=None, help="observed-fields directory (with --params)")
    run.add_argument("--params", default=None, help="calibrated parameters JSON")
    run.add_argument("--ensemble", type=int, default=None, metavar="K",
                     help="with --observed: calibrate K members (`ccong calibrate --ensemble`), run the MPC on every "
                     "kept member and report controllable_congestion_range and spread_drivers")
    run.add_argument("--params-ensemble", default=None, metavar="DIR",
                     help="with --observed: the ensemble folder `ccong calibrate --ensemble K --out DIR` wrote")
    run.add_argument("--workers", type=int, default=1,
                     help="with an ensemble: fit and run the members in N processes (default 1)")
    add_run_options(run)
    add_controller_args(run)
    add_output_args(run)
    run.set_defaults(func=cmd_run)


def summary_line(s: dict[str, Any]) -> str:
    return (f"{s.get('scenario')}: TTS {s['uncontrolled_tts_veh_h']:.1f} -> {s['controlled_tts_veh_h']:.1f} veh-h, "
            f"delay {s['uncontrolled_delay_veh_h']:.1f} -> {s['controlled_delay_veh_h']:.1f} veh-h, "
            f"controllable congestion {100 * s['controllable_congestion']:.1f} %"
            + (f" (screen, stated error <= {s['screen_error_points']:g} points)" if s.get("fidelity") == "screen" else ""))


def cmd_run(args: argparse.Namespace) -> int:
    from ccong.analysis.engine import run_analysis

    if args.ensemble is not None or args.params_ensemble:
        return _run_ensemble(args)
    observed = None
    if args.observed:
        if not args.params:
            raise UsageError("--observed needs --params PARAMS.json (from `ccong calibrate`)")
        from ccong.calibration.fit import scenario_from_observed

        scenario, observed = scenario_from_observed(Path(args.observed), Path(args.params))
        if args.ramp_capacity is not None:
            scenario = scenario.with_ramp_capacity(args.ramp_capacity)
    elif args.scenario:
        scenario = scenario_from_args(args)
    else:
        raise UsageError("give a SCENARIO (a corridor file or synthetic-bottleneck) or --observed DIR --params P.json")
    options = with_controllers(options_from_args(args), args)
    bar = ProgressBar("ccong run", enabled=not args.quiet)
    result = run_analysis(scenario, options, progress=bar, observed=observed)
    if args.out:
        write_outputs(result, Path(args.out), args.units)
    if args.json:
        print(json.dumps(result.summary, default=float))
    else:
        print(summary_line(result.summary))
        for name, c in (result.summary.get("controllers") or {}).items():
            share = c["realizable_share"]
            print(f"  {name}: delay {c['delay_veh_h']:.1f} veh-h, controllable congestion "
                  f"{100 * c['controllable_congestion']:.1f} %, realizable share "
                  + (f"{100 * share:.1f} %" if share is not None else "n/a (the MPC removed no delay)"))
    return 0


def _run_ensemble(args: argparse.Namespace) -> int:
    """``ccong run --observed DAY --ensemble K`` or ``--params-ensemble DIR``: the MPC on every kept member."""
    from ccong.analysis.ensemble_run import range_line, run_members
    from ccong.calibration.ensemble import calibrate_ensemble, load_ensemble, member_params, save_ensemble
    from ccong.cli.common import analyses_progress
    from ccong.io.observed import load_observed

    if not args.observed:
        raise UsageError("--ensemble and --params-ensemble need --observed DIR (the day the members were fitted to)")
    if args.params or (args.ensemble is not None and args.params_ensemble):
        raise UsageError("give one of --params, --ensemble K or --params-ensemble DIR")
    if args.workers < 1 or (args.ensemble is not None and args.ensemble < 1):
        raise UsageError("--ensemble and --workers: give 1 or more")
    obs = load_observed(args.observed)
    quiet = args.quiet or args.json
    if args.params_ensemble:
        doc, params = load_ensemble(args.params_ensemble)
    else:
        report = analyses_progress("ccong run: calibrating the ensemble")
        doc = calibrate_ensemble(obs, args.ensemble, workers=args.workers, progress=None if quiet else report)
        if args.out:
            save_ensemble(doc, Path(args.out) / "ensemble")
        params = member_params(doc)
    options = with_controllers(options_from_args(args), args)
    out = run_members(obs, doc, params, options, args.workers,
                      progress=None if quiet else analyses_progress("ccong run: the kept members' MPCs"))
    if args.out:
        Path(args.out).mkdir(parents=True, exist_ok=True)
        (Path(args.out) / "ensemble-result.json").write_text(json.dumps(out, indent=1, default=float))
    if args.json:
        print(json.dumps(out, default=float))
        return 0
    print(range_line(out))
    for m in out["controllable_congestion_range"]["members"]:
        print(f"  member {m['member']} ({m['label']}): CC {100 * m['controllable_congestion']:.1f} %, fit TTS "
              f"{100 * m['tts_error']:.2f} %, speed {100 * m['mape_speed']:.1f} %, density {100 * m['mape_density']:.1f} %")
    for d in out["spread_drivers"]["top"][:5]:
        print(f"  spread: {d['parameter']} of segment {d['segment']} ({d['min']:.4g} - {d['max']:.4g}): "
              f"r = {d['r']:+.2f}, {d['cc_points_across_range']:+.1f} CC points across that range")
    return 0
