"""``ccong sensitivity``: controllable congestion as one operational constraint tightens, in parallel
processes, with the table and the curve (the paper's Figure "sensitivity")."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ccong.analysis.sweeps import CONSTRAINTS
from ccong.cli.common import (
    Subparsers,
    add_run_options,
    add_scenario_args,
    add_units_arg,
    add_workers_arg,
    analyses_progress,
    options_from_args,
    parse_range,
    scenario_from_args,
    write_table,
)


def register(subparsers: Subparsers) -> None:
    se = subparsers.add_parser("sensitivity", help="controllable congestion as one operational constraint tightens")
    add_scenario_args(se)
    se.add_argument("--constraint", choices=list(CONSTRAINTS), required=True)
    se.add_argument("--values", required=True, help="A:B:STEP or a comma list (km/h, or steps for hold)")
    se.add_argument("--fixed-spatial", type=float, default=25.0, help="S_spat held during a temporal sweep")
    se.add_argument("--fixed-temporal", type=float, default=25.0, help="S_temp held during a spatial sweep")
    add_workers_arg(se)
    se.add_argument("--out", required=True)
    add_units_arg(se)
    add_run_options(se)
    se.set_defaults(func=cmd_sensitivity)


def sensitivity_jobs(args: argparse.Namespace) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """One job per value of the constraint, and the unconstrained baseline (value None)."""
    from ccong.analysis import sweeps

    scenario = scenario_from_args(args)
    base = options_from_args(args)
    field = CONSTRAINTS[args.constraint]
    jobs = [sweeps.job(scenario, sweeps.constraint_options(base, field, value, args.fixed_spatial,
                                                           args.fixed_temporal), value=value)
            for value in parse_range(args.values, "--values")]
    return jobs, sweeps.job(scenario, base, value=None)


def cmd_sensitivity(args: argparse.Namespace) -> int:
    from ccong import figures
    from ccong.analysis import sweeps

    jobs, baseline = sensitivity_jobs(args)
    rows = sweeps.run_jobs([*jobs, baseline], args.workers, analyses_progress(f"ccong sensitivity {args.constraint}"))
    base_row = next(r for r in rows if r.get("value") is None)
    rows = sorted((r for r in rows if r.get("value") is not None), key=lambda r: r["value"])
    label, factor = figures.constraint_axis(CONSTRAINTS[args.constraint], args.units)
    if factor != 1.0:
        for r in rows:
            r["value_display"] = r["value"] * factor
            r.update({k: r.pop(k) for k in sweeps.FIDELITY_KEYS})  # the fidelity columns stay the last ones
    out = Path(args.out)
    write_table(rows, out, f"sensitivity-{args.constraint}")
    display = [{**r, "value": r.get("value_display", r["value"])} for r in rows]
    fig = figures.sensitivity(display, label, base_row["controllable_congestion"])
    fig.write_html(out / f"sensitivity-{args.constraint}.html", include_plotlyjs="directory")
    print(f"unconstrained: CC {100 * base_row['controllable_congestion']:.1f} %")
    for r in display:
        print(f"{label} = {r['value']:g}: CC {100 * r['controllable_congestion']:5.1f} %  "
              f"windows failed {r['windows_failed']}")
    return 0
