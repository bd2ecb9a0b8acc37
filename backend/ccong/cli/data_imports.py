"""The data agencies hold: ``ccong fields --stations STATIONS --meta META`` (PeMS 5-minute loop-detector
stations -> observed fields) and ``ccong import-params FOLDER --out P.json`` (a metanet-calibration
results folder -> ``ccong-params/1``). See docs/formats.md."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ccong.cli.common import Subparsers
from ccong.io.errors import DataFormatError


def add_station_args(fields: argparse.ArgumentParser) -> None:
    g = fields.add_argument_group("loop-detector stations (PeMS 5-minute layout)")
    g.add_argument("--stations", default=None, help="PeMS station 5-minute file (mainline and ramp stations)")
    g.add_argument("--meta", default=None, help="PeMS station metadata (ID, Abs_PM, Lanes, Type ML/OR/FR)")
    g.add_argument("--density-from", choices=["auto", "flow-speed", "occupancy"], default="auto",
                   help="density = flow / speed, or occupancy / effective vehicle length (auto: occupancy only "
                        "where a station reports no speed)")
    g.add_argument("--effective-vehicle-length-m", type=float, default=None,
                   help="vehicle + detector length for density from occupancy, m (default 6.7)")
    g.add_argument("--minutes", type=float, default=None, help="length of the period, min (default: all rows)")


def cmd_fields_from_stations(args: argparse.Namespace) -> int:
    from ccong.io.stations import EFFECTIVE_VEHICLE_LENGTH_M, stations_to_fields, write_station_fields

    if not (args.stations and args.meta):
        print("ccong fields: loop-detector stations need both --stations STATIONS.csv and --meta META.txt",
              file=sys.stderr)
        return 2
    try:
        files = []
        for path in (Path(args.stations), Path(args.meta)):
            if not path.is_file():
                raise DataFormatError(path, "not found (or not a file)", "check the path")
            files.append((str(path), path.read_bytes()))
        sf = stations_to_fields(
            files[0], files[1], args.direction, args.from_mile, args.to_mile, args.cell_m, args.step_s,
            density_from=args.density_from,
            effective_vehicle_length_m=args.effective_vehicle_length_m or EFFECTIVE_VEHICLE_LENGTH_M,
            duration_s=None if args.minutes is None else 60.0 * args.minutes,
        )
        out = write_station_fields(sf, args.out)
    except DataFormatError as e:
        print(f"ccong fields: {e}", file=sys.stderr)
        return 2
    obs = sf.observed
    summary = {"out": str(out), "steps": obs.steps, "cells": obs.cells, "lanes": obs.lanes.tolist(),
               "on_ramp_cells": [int(i) for i in obs.on_ramp.nonzero()[0]],
               "off_ramp_cells": [int(i) for i in obs.off_ramp.nonzero()[0]],
               "observed_ramp_series": len(sf.on_ramp_flow) + len(sf.off_ramp_split),
               "mean_pct_observed": obs.meta["mean_pct_observed"],
               "low_observed_stations": obs.meta["low_observed_stations"], "notes": sf.notes}
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"ccong fields: {obs.steps} steps x {obs.cells} cells from "
              f"{len(obs.meta['mainline_stations'])} mainline stations -> {out} "
              f"({summary['mean_pct_observed']:.0f} % observed)")
        for note in sf.notes:
            print(f"ccong fields: {note}", file=sys.stderr)
    return 0


def register_import(subparsers: Subparsers) -> None:
    imp = subparsers.add_parser(
        "import-params", help="a metanet-calibration results folder -> ccong-params/1 JSON",
        description="Read v_free, rho_crit, a, tau (hours), K, eta_high, num_lanes, beta_array, r_inflow_array "
        "(.npy) and write the ccong-params/1 file; the convention differences are in docs/formats.md.",
    )
    imp.add_argument("folder", help="metanet-calibration results folder (e.g. examples/i24_11_30_results)")
    imp.add_argument("--out", required=True, help="ccong-params/1 JSON to write")
    imp.add_argument("--observed", default=None, help="observed-fields directory: check the parameters against it")
    imp.add_argument("--cap-cfl", action="store_true",
                     help="cap v_free at 0.98 L/delta where it breaks the CFL condition (metanet-calibration allows it)")
    imp.add_argument("--json", action="store_true", help="print a JSON summary")
    imp.set_defaults(func=cmd_import_params)


def cmd_import_params(args: argparse.Namespace) -> int:
    from ccong.calibration.fit import fit_report
    from ccong.io.metanet_calibration import cfl_violations, clip_to_cfl, load_results_folder
    from ccong.io.observed import DEFAULT_CELL_KM, DEFAULT_STEP_S, load_observed
    from ccong.io.params import save_params

    try:
        cp = load_results_folder(args.folder)
        n = len(cp.segment_list(0)) if isinstance(cp.segments, list) else 1
        obs = load_observed(args.observed) if args.observed else None
        cell_km = obs.cell_km if obs else DEFAULT_CELL_KM
        step_s = obs.step_s if obs else DEFAULT_STEP_S
        broken = cfl_violations(cp, n, cell_km, step_s)
        if broken and args.cap_cfl:
            cp = clip_to_cfl(cp, n, cell_km, step_s)
        elif broken:
            i, value, limit = broken[0]
            raise DataFormatError(
                Path(args.folder) / "v_free.npy", f"segment {i}: v_free = {value:.1f} km/h is above the CFL speed "
                f"L/delta = {limit:.1f} km/h ({len(broken)} segments); metanet-calibration allows it, the explicit "
                "update here does not", "add --cap-cfl to cap them at 0.98 L/delta, or re-calibrate with v_free "
                "bounded by L/delta", column=str(i))
        report = fit_report(obs, cp, params_source=str(args.folder))[0] if obs else None
    except DataFormatError as e:
        print(f"ccong import-params: {e}", file=sys.stderr)
        return 2
    save_params(cp, args.out)
    summary = {"out": args.out, "segments": n, "on_ramps": [r.segment for r in cp.on_ramps],
               "off_ramps": [o.segment for o in cp.off_ramps],
               "v_free_capped": (cp.source or {}).get("v_free_capped_at_cfl")}
    if report:
        summary.update({k: report[k] for k in ("tts_error", "mape_speed", "mape_density")})
    print(json.dumps(summary) if args.json else f"ccong import-params: {n} segments -> {args.out}")
    return 0
