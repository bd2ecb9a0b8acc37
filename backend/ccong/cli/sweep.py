"""``ccong sweep``: controllable congestion over a range of peak demands, in parallel processes, with the
table and the delay-bar chart (the paper's Figure "all-scenario")."""

from __future__ import annotations

import argparse
from pathlib import Path

from ccong.cli.common import (
    Subparsers,
    add_run_options,
    add_units_arg,
    add_workers_arg,
    analyses_progress,
    load_scenario,
    options_from_args,
    parse_range,
    write_table,
)


def register(subparsers: Subparsers) -> None:
    sw = subparsers.add_parser("sweep", help="peak-demand sweep in parallel processes, table and bar chart")
    sw.add_argument("scenario", help="synthetic-bottleneck")
    sw.add_argument("--peak-demand", required=True, help="A:B:STEP veh/h, e.g. 5100:6500:50")
    sw.add_argument("--steps", type=int, default=None)
    add_workers_arg(sw)
    sw.add_argument("--out", required=True)
    add_units_arg(sw)
    add_run_options(sw)
    sw.set_defaults(func=cmd_sweep)


def cmd_sweep(args: argparse.Namespace) -> int:
    from ccong import figures
    from ccong.analysis import sweeps

    peaks = parse_range(args.peak_demand, "--peak-demand")
    options = options_from_args(args)
    jobs = [sweeps.job(load_scenario(args.scenario, p, args.steps), options, peak_demand_veh_h=p) for p in peaks]
    rows = sorted(sweeps.run_jobs(jobs, args.workers, analyses_progress("ccong sweep")),
                  key=lambda r: r["peak_demand_veh_h"])
    out = Path(args.out)
    write_table(rows, out, "sweep")
    figures.delay_bars(rows, args.units).write_html(out / "delay-bars.html", include_plotlyjs="directory")
    for r in rows:
        print(f"{r['peak_demand_veh_h']:7.0f} veh/h  delay {r['uncontrolled_delay_veh_h']:8.1f} -> "
              f"{r['controlled_delay_veh_h']:8.1f} veh-h  CC {100 * r['controllable_congestion']:5.1f} %")
    return 0
