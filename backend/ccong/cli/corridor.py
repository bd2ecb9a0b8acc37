"""``ccong fields`` and ``ccong calibrate``: from observed traffic to a calibrated corridor.

- ``ccong fields TRAJECTORIES.json --direction west --from-mile 58.8 --to-mile 62.8 --cell-m 400
  --step-s 10 --start ISO --end ISO --out DIR [--lanes 4,4,5,... --on-ramp-cells 2,11 --off-ramp-cells 0]``:
  Edie fields (q_hat, rho_hat, v_hat .npy + meta.json; the mappings when lanes are given) from I-24
  MOTION trajectories.
- ``ccong calibrate OBSERVED_DIR --out PARAMS.json [--json]``: fit one day; ``--json`` prints one
  object with ``tts_error``, ``mape_speed``, ``mape_density`` (fractions) and ``wall_s``.

Each subcommand sets ``func`` (``args -> exit code``) on its parser; errors in the inputs print one
line naming the file, row/column and fix, and exit with code 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from ccong.cli.common import Subparsers
from ccong.io.errors import DataFormatError


def _ints(text: str) -> list[int]:
    return [int(x) for x in text.split(",") if x.strip()]


def _floats(text: str) -> list[float]:
    return [float(x) for x in text.split(",") if x.strip()]


def register(subparsers: Subparsers) -> None:
    fields = subparsers.add_parser(
        "fields", help="trajectories (I-24 MOTION JSON) -> Edie speed/density/flow fields",
        description="Stream an I-24 MOTION trajectory file, keep one direction and a mile-marker range, and "
        "write flow (veh/h), density (veh/km, all lanes) and speed (km/h) per cell and step computed with "
        "Edie's generalized definitions (docs/formats.md).",
    )
    fields.add_argument("trajectories", nargs="?", default=None,
                        help="trajectory JSON (an array of records); or give --stations and --meta")
    fields.add_argument("--direction", required=True, choices=["west", "east", "north", "south"])
    fields.add_argument("--from-mile", type=float, required=True, help="lower mile marker of the range")
    fields.add_argument("--to-mile", type=float, required=True, help="upper mile marker of the range")
    fields.add_argument("--cell-m", type=float, default=400.0, help="cell length, m (default 400)")
    fields.add_argument("--step-s", type=float, default=10.0, help="time step, s (default 10)")
    fields.add_argument("--start", default=None,
                        help="ISO 8601 start, e.g. 2022-11-30T08:00:00-06:00 (no offset = UTC); trajectories only")
    fields.add_argument("--end", default=None, help="ISO 8601 end; trajectories only")
    fields.add_argument("--out", required=True, help="output directory")
    fields.add_argument("--lanes", type=_floats, default=None,
                        help="lanes per cell, comma-separated (or one value for all); writes the mappings")
    fields.add_argument("--on-ramp-cells", type=_ints, default=None, help="cells with an on-ramp, e.g. 2,11,14")
    fields.add_argument("--off-ramp-cells", type=_ints, default=None, help="cells with an off-ramp")
    fields.add_argument("--json", action="store_true", help="print a JSON summary")
    fields.set_defaults(func=cmd_fields)
    from ccong.cli.data_imports import add_station_args, register_import

    add_station_args(fields)
    register_import(subparsers)

    cal = subparsers.add_parser(
        "calibrate", help="fit METANET parameters and ramp series to one observed day",
        description="Calibrate per-segment tau, nu, kappa, rho_cr, v_free, alpha and the ramp series (one NLP, "
        "IPOPT) to observed fields; the fit is checked on the exact model (docs/formats.md).",
    )
    cal.add_argument("observed", help="directory of observed fields (q_hat/rho_hat/v_hat + mappings, or observed.csv)")
    cal.add_argument("--out", required=True, help="calibrated-parameter JSON to write")
    cal.add_argument("--json", action="store_true", help="print one JSON object with the fit errors")
    cal.add_argument("--max-wall-s", type=float, default=540.0, help="IPOPT wall-time limit, s (default 540)")
    cal.add_argument("--weight-speed", type=float, default=1.0, help="weight of the speed error (default 1)")
    cal.add_argument("--weight-density", type=float, default=1.0, help="weight of the density error (default 1)")
    cal.add_argument("--weight-tts", type=float, default=10.0,
                     help="weight of the squared relative TTS error (default 10; 0 = pure speed/density fit)")
    cal.add_argument("--error-scale", choices=["observed", "max"], default=None,
                     help="speed/density errors relative to each observed value (a smooth MAPE) or to the maximum")
    cal.add_argument("--ramp-block-steps", type=int, default=None,
                     help="ramp series piecewise constant over this many steps (1 = one value per step)")
    cal.add_argument("--boundary-average", type=int, default=None, help="moving-average window of both boundaries")
    cal.add_argument("--first-step", default=None,
                     help="observed rows to skip as the data's warm-up: auto (default) or a number")
    cal.add_argument("--holdout", type=float, default=2 / 3,
                     help="out of sample: fit the segment parameters on this share of the day and report the errors "
                          "on the rest (ramp series re-estimated there); 0 = no hold-out (default 2/3)")
    cal.add_argument("--bound", action="append", default=[], metavar="NAME=LO:HI",
                     help="a parameter's or ramp series' bounds, e.g. v_free_kmh=90:120 or split_ratio=0:0.3 "
                     "(repeatable; names and defaults in docs/formats.md, Calibration)")
    cal.add_argument("--solver", choices=["fast", "baseline"], default="fast",
                     help="IPOPT's path to the fit: fast (default: Gauss-Newton Hessian, monotone barrier) or "
                     "baseline (exact Hessian, adaptive barrier; the configuration before, ~5-8x slower)")
    cal.add_argument("--stability-perturbation", type=float, default=0.02,
                     help="after the fit, move each fitted parameter of each segment and each ramp series by "
                     "-+ this share and count the runs of the exact model that diverge (the fit's 'stability'; "
                     "default 0.02; 0 = not checked)")
    cal.add_argument("--speed-margin", type=float, default=None, metavar="KMH",
                     help="a stability margin in the NLP: every speed of the fit's own trajectory at least KMH "
                     "km/h, so no speed update of the fit leans on METANET's floor (default: none; "
                     "docs/results/ensemble.md, 'Margin in the NLP against selection')")
    cal.add_argument("--ensemble", type=int, default=None, metavar="K",
                     help="K fits from different bound sets (tau, kappa) and starts, each with its errors in and out "
                     "of sample and its stability; --out is then a folder (ensemble.json and member-NN.json); the "
                     "members kept meet the error goals and pass the stability check (docs/formats.md, Ensemble)")
    cal.add_argument("--workers", type=int, default=1, help="with --ensemble: fit the members in N processes")
    cal.add_argument("--verbose", action="store_true", help="print IPOPT's iterations")
    cal.set_defaults(func=cmd_calibrate)


def cmd_fields(args: argparse.Namespace) -> int:
    from ccong.io.trajectories import trajectories_to_fields, write_fields

    if args.stations or args.meta:
        from ccong.cli.data_imports import cmd_fields_from_stations

        return cmd_fields_from_stations(args)
    if not (args.trajectories and args.start and args.end) or args.direction not in ("west", "east"):
        print("ccong fields: give TRAJECTORIES.json with --direction west|east --start and --end, or loop-detector "
              "stations with --stations STATIONS.csv --meta META.txt", file=sys.stderr)
        return 2

    try:
        grid = trajectories_to_fields(args.trajectories, args.direction, args.from_mile, args.to_mile,
                                      args.start, args.end, args.cell_m, args.step_s)
        out = write_fields(grid, args.out, args.lanes, args.on_ramp_cells, args.off_ramp_cells)
    except (DataFormatError, ValueError) as e:
        print(f"ccong fields: {e}", file=sys.stderr)
        return 2
    summary = {"out": str(out), "steps": grid.flow_veh_h.shape[0], "cells": grid.flow_veh_h.shape[1],
               "vehicles": grid.vehicles, "empty_cells": int((grid.time_h == 0).sum())}
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"ccong fields: {summary['steps']} steps x {summary['cells']} cells from {grid.vehicles} vehicles "
              f"-> {out}")
        if args.lanes is None:
            print("ccong fields: no --lanes given: add lane_mapping.npy, on_ramp_mapping.npy and "
                  "off_ramp_mapping.npy before calibrating", file=sys.stderr)
    return 0


def cmd_calibrate(args: argparse.Namespace) -> int:
    from ccong.calibration.fit import CalibrationOptions, calibrate, calibrate_with_holdout
    from ccong.calibration.options import CalibrationBounds, with_bounds
    from ccong.calibration.stability import stability_line
    from ccong.io.observed import load_observed
    from ccong.io.params import save_params

    try:
        bounds = with_bounds(CalibrationBounds(), args.bound)
    except ValueError as e:
        print(f"ccong calibrate: {e}", file=sys.stderr)
        return 2
    try:
        obs = load_observed(args.observed)
    except DataFormatError as e:
        print(f"ccong calibrate: {e}", file=sys.stderr)
        return 2
    opts = CalibrationOptions(
        bounds=bounds, max_wall_s=args.max_wall_s, print_level=5 if args.verbose else 0,
        weight_speed=args.weight_speed, weight_density=args.weight_density, weight_tts=args.weight_tts,
        solver=args.solver, stability_perturbation=args.stability_perturbation or None,
    )
    if args.speed_margin is not None:
        if not (0.0 <= args.speed_margin < 100.0):
            print(f"ccong calibrate: --speed-margin {args.speed_margin:g}: give a speed in km/h from 0 to below "
                  "100 (the data's slowest speeds are a few km/h)", file=sys.stderr)
            return 2
        opts.speed_margin_kmh = args.speed_margin
    if args.error_scale:
        opts.error_scale = args.error_scale
    if args.ramp_block_steps:
        opts.ramp_block_steps = args.ramp_block_steps
    if args.boundary_average:
        opts.boundary_moving_average = args.boundary_average
    if args.first_step not in (None, "auto"):
        opts.first_step = int(args.first_step)
    if args.ensemble is not None:
        return _calibrate_ensemble(args, obs, opts)
    res = calibrate_with_holdout(obs, opts, args.holdout) if args.holdout > 0 else calibrate(obs, opts)
    save_params(res.params, args.out)
    summary = {**res.summary(), "out": args.out}
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"ccong calibrate: TTS error {res.tts_error:.1%}, MAPE speed {res.mape_speed:.1%}, "
              f"MAPE density {res.mape_density:.1%} (exact model), {res.wall_s:.0f} s, IPOPT: {res.solver_status}; "
              f"wrote {args.out}")
        if "holdout_mape_speed" in summary:
            print(f"ccong calibrate: out of sample (last {1 - args.holdout:.0%}): TTS error "
                  f"{summary['holdout_tts_error']:.1%}, MAPE speed {summary['holdout_mape_speed']:.1%}, "
                  f"MAPE density {summary['holdout_mape_density']:.1%}")
        if "stability" in summary:
            print(f"ccong calibrate: {stability_line(summary['stability'])}")
    return 0


def _calibrate_ensemble(args: argparse.Namespace, obs: Any, opts: Any) -> int:
    from ccong.calibration.ensemble import calibrate_ensemble, save_ensemble
    from ccong.cli.common import analyses_progress

    if args.ensemble < 1 or args.workers < 1:
        print(f"ccong calibrate: --ensemble {args.ensemble} --workers {args.workers}: give 1 or more of each",
              file=sys.stderr)
        return 2
    if not opts.stability_perturbation:
        print("ccong calibrate: --ensemble keeps only members that pass the stability check: give "
              "--stability-perturbation above 0", file=sys.stderr)
        return 2
    report = analyses_progress("ccong calibrate --ensemble")
    doc = calibrate_ensemble(obs, args.ensemble, opts, args.holdout, args.workers,
                             progress=None if args.json else lambda d, t, s: report(d, t, s),
                             on_member=lambda partial: save_ensemble(partial, args.out))
    out = save_ensemble(doc, args.out)
    rows = [{k: v for k, v in m.items() if k != "params"} for m in doc["members"]]
    if args.json:
        print(json.dumps({**{k: v for k, v in doc.items() if k != "members"}, "members": rows, "out": str(out)},
                         default=float))
        return 0
    for r in rows:
        if r.get("error"):
            print(f"  member {r['member']} ({r['label']}): failed: {r['error']}")
            continue
        st = r["stability"]
        print(f"  member {r['member']} ({r['label']}): TTS {r['tts_error']:.2%}, speed {r['mape_speed']:.1%}, "
              f"density {r['mape_density']:.1%}; {st['diverged']} of {st['tried']} perturbations diverge; "
              + ("kept" if r["kept"] else "not kept (" + ", ".join(
                  w for w, bad in (("error goals", not r["meets_goals"]), ("unstable", not r["stable"])) if bad) + ")"))
    print(f"ccong calibrate: {len(doc['kept'])} of {len(rows)} members kept (goals TTS <= 2.3 %, speed <= 20 %, "
          f"density <= 18 %, stable); wrote {out}")
    return 0
