"""``ccong study DAY... --out DIR``: many days of one corridor (the paper's day table, bar chart, weighted mean
CC, correlation, the pair, and a yearly figure). See docs/study.md."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ccong.cli.common import Subparsers, UsageError, add_run_options, add_units_arg, options_from_args
from ccong.cli.controllers import add_controller_args, with_controllers

if TYPE_CHECKING:
    from collections.abc import Callable

    from ccong.study.days import StationGrid


def default_cache() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "ccong" / "study"


def register(subparsers: Subparsers) -> None:
    from ccong.study.summary import PAIR_DELAY_TOLERANCE, VALUE_OF_TIME_USD_PER_VEH_H, WEEKDAYS_PER_YEAR

    p = subparsers.add_parser(
        "study", help="many days of one corridor: the day table, bar chart, weighted mean CC and the pair",
        description="Per day: calibrate (or use the params.json beside its fields), report the fit, flag a poor "
        "fit, then run the analysis (CC 0 without an MPC on an uncongested day). Days run in parallel and are "
        "cached by content, so a study with one more day computes one day (docs/study.md).")
    p.add_argument("days", nargs="+", metavar="DAY",
                   help="a fields folder or a PeMS station file (split by date; needs --meta and the grid), "
                        "optionally as DATE=PATH to give its date (YYYY-MM-DD)")
    p.add_argument("--out", required=True, help="folder for study.csv, study.json, report.html and days/")
    p.add_argument("--workers", type=int, default=2, help="days computed in parallel (processes, default 2)")
    p.add_argument("--json", action="store_true", help="print the study (table and figures) as one JSON object")
    p.add_argument("--ensemble", type=int, default=1, metavar="K",
                   help="fits per day (default 1): with K >= 2 each day is calibrated K times from different starts "
                        "and bounds, the MPC runs on every fit that meets the error goals and passes the stability "
                        "check, and the day's CC gets its range over them (a params.json beside a day is not used)")
    p.add_argument("--refine", default=None, metavar="RULE",
                   help="with --screen: screen every day, then run the full MPC again on the days RULE chooses: "
                        "top:N (the N highest screened CC; ties: the earlier date), top:P%% (that share of the "
                        "days), threshold (screened CC within the screen's stated error + 1 point of the decision "
                        "chart's 30 %% CC threshold; threshold:M for a margin of M points); docs/study.md")
    p.add_argument("--cache", default=None,
                   help=f"folder of computed days, by content key (default {default_cache()})")
    p.add_argument("--no-cache", action="store_true", help="compute every day again (the cache is not read)")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    add_units_arg(p, "display units of the report's figures")
    y = p.add_argument_group("yearly figure (an extrapolation)")
    y.add_argument("--days-per-year", type=float, default=WEEKDAYS_PER_YEAR,
                   help=f"days of the year the study's days stand for (default {WEEKDAYS_PER_YEAR}: weekdays)")
    y.add_argument("--value-of-time", type=float, default=VALUE_OF_TIME_USD_PER_VEH_H,
                   help=f"USD per veh-h (default {VALUE_OF_TIME_USD_PER_VEH_H}: USDOT 2016 guidance, local travel, "
                        "all purposes, one occupant)")
    y.add_argument("--pair-tolerance", type=float, default=PAIR_DELAY_TOLERANCE,
                   help=f"delays per vehicle within this share count as similar (default {PAIR_DELAY_TOLERANCE})")
    s = p.add_argument_group("station files (PeMS 5-minute) as days")
    s.add_argument("--meta", default=None, help="PeMS station metadata (ID, Abs_PM, Lanes, Type)")
    s.add_argument("--direction", default=None, help="direction of travel: N, S, E or W")
    s.add_argument("--from-mile", type=float, default=None, help="lower absolute postmile")
    s.add_argument("--to-mile", type=float, default=None, help="upper absolute postmile")
    s.add_argument("--cell-m", type=float, default=400.0, help="cell length, m (default 400)")
    s.add_argument("--step-s", type=float, default=10.0, help="time step, s (default 10)")
    s.add_argument("--density-from", choices=["auto", "flow-speed", "occupancy"], default="auto")
    add_run_options(p)
    add_controller_args(p)
    p.set_defaults(func=cmd_study)


def _grid(args: argparse.Namespace) -> StationGrid | None:
    from ccong.study.days import StationGrid

    if not args.meta:
        return None
    if args.direction is None or args.from_mile is None or args.to_mile is None:
        raise UsageError("station days need --meta, --direction, --from-mile and --to-mile")
    meta = Path(args.meta)
    if not meta.is_file():
        raise UsageError(f"--meta {args.meta!r}: no such file")
    return StationGrid(meta=(str(meta), meta.read_bytes()), direction=args.direction, from_mile=args.from_mile,
                       to_mile=args.to_mile, cell_m=args.cell_m, step_s=args.step_s, density_from=args.density_from)


def _progress(quiet: bool) -> Callable[[int, int, str], None]:
    def report(done: int, total: int, message: str) -> None:
        if not quiet:
            sys.stderr.write(f"ccong study: {done}/{total} days ({message})\n")
            sys.stderr.flush()

    return report


def cmd_study(args: argparse.Namespace) -> int:
    import tempfile

    from ccong.study.days import load_days
    from ccong.study.refine import parse_refine, run_refined_study
    from ccong.study.report import write_study
    from ccong.study.run import StudyOptions, run_study
    from ccong.study.summary import (
        VALUE_OF_TIME_SOURCE,
        VALUE_OF_TIME_USD_PER_VEH_H,
        ReportingPeriod,
        study_summary,
    )

    if args.workers < 1:
        raise UsageError("--workers must be at least 1")
    if args.ensemble < 1:
        raise UsageError(f"--ensemble {args.ensemble}: give the number of fits per day, 1 (one fit) or more")
    if args.days_per_year <= 0 or args.value_of_time < 0:
        raise UsageError("--days-per-year must be above 0 and --value-of-time at least 0")
    rule = None
    if args.refine is not None:
        try:
            rule = parse_refine(args.refine, "--refine")
        except ValueError as e:
            raise UsageError(str(e)) from None
        if not args.screen:
            raise UsageError(f"--refine {args.refine}: the days are screened first, then refined; add --screen")
    days = load_days(args.days, _grid(args))  # every day read and checked before anything runs
    options = StudyOptions(analysis=with_controllers(options_from_args(args), args),
                           ramp_capacity_veh_h=args.ramp_capacity, ensemble=args.ensemble)
    with tempfile.TemporaryDirectory(prefix="ccong-study-") as scratch:
        cache = Path(scratch) if args.no_cache else Path(args.cache) if args.cache else default_cache()
        source = VALUE_OF_TIME_SOURCE if args.value_of_time == VALUE_OF_TIME_USD_PER_VEH_H else "--value-of-time"
        period = ReportingPeriod(days_per_year=args.days_per_year, value_of_time_usd_per_veh_h=args.value_of_time,
                                 value_of_time_source=source)
        if rule is None:
            outcomes = run_study(days, options, cache, args.workers, _progress(args.quiet))
            study = study_summary(outcomes, period, args.pair_tolerance)
        else:
            refined = run_refined_study(days, options, rule, cache, args.workers, _progress(args.quiet))
            outcomes = refined.reported()
            study = refined.summary(period, args.pair_tolerance)
        out = write_study(Path(args.out), outcomes, study, options, args.units)
    if args.json:
        print(json.dumps({**study, "out": str(out)}, default=float))
    else:
        print(summary_lines(study, out))
    for r in study["days"]:
        if r["error"]:
            print(f"ccong study: day {r['date']} failed: {r['error']}", file=sys.stderr)
    return 0


def _fidelity_text(row: dict[str, Any]) -> str:
    """' (screen ± 0.36 points)' after a screened CC, ' (full; screen 41.2 %)' after a refined day's."""
    from ccong.analysis.screen import screen_text

    if row.get("refined"):
        return f" (full; screen {100 * row['screen_controllable_congestion']:.1f} %)"
    return screen_text(row)


def summary_lines(study: dict[str, Any], out: Path) -> str:
    from ccong.study.report import band_text

    lines = []
    for r in study["days"]:
        if "failed" in r["flags"]:
            lines.append(f"{r['date']} {r['weekday']}  failed: {r['error']}")
            continue
        lines.append(f"{r['date']} {r['weekday']}  TTS error {100 * r['tts_error']:4.1f} %  TTS "
                     f"{r['uncontrolled_tts_veh_h']:7.1f} -> {r['controlled_tts_veh_h']:7.1f} veh-h  delay "
                     f"{r['delay_per_vehicle_min']:5.2f} min/veh  CC {100 * r['controllable_congestion']:5.1f} %"
                     f"{band_text(r)}{_fidelity_text(r)}  "
                     f"saved {r['tt_reduced_per_vehicle_min']:4.2f} min/veh  {' '.join(r['flags'])}")
    mean, corr = study["weighted_mean_cc"], study["correlation_delay_cc"]
    lines.append(f"TTS-weighted mean CC over {study['congested_days']} congested days: "
                 + ("n/a" if mean is None else f"{100 * mean:.1f} %")
                 + "; correlation of delay per vehicle with CC: " + ("n/a" if corr is None else f"{corr:.2f}"))
    if study["pair"]:
        p = study["pair"]
        lines.append(f"pair: {p['dates'][0]} and {p['dates'][1]} (delay {p['delay_per_vehicle_min'][0]:.2f} and "
                     f"{p['delay_per_vehicle_min'][1]:.2f} min/veh, CC {100 * p['controllable_congestion'][0]:.0f} "
                     f"and {100 * p['controllable_congestion'][1]:.0f} %)")
    if study.get("refine"):
        r = study["refine"]
        lines.append(f"refined {r['refined_days']} of {r['screened_days']} screened day(s) with the full MPC by "
                     f"{r['rule']}: {r['description']}")
    if study["synthetic_days"]:
        lines.append(f"{study['synthetic_days']} day(s) are synthetic (generated, not observed)")
    lines.append(f"wrote {out}/report.html, study.csv, study.json")
    return "\n".join(lines)
