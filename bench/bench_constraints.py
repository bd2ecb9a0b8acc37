"""Constrained MPC runs: the paper's smooth formulation against binding-set, in one process, one run each.

    python bench/bench_constraints.py                          # peak 5500, first 60 steps, S_spat = S_temp = 25
    python bench/bench_constraints.py --steps 120 --spatial 5 --temporal 25
    python bench/bench_constraints.py --hold 6 --np 40

Prints per formulation: wall time, windows, IPOPT iterations (median / max), windows that needed the
cascade, failed windows, controlled delay and controllable congestion, then the wall-time ratio.
Both use the relaxed start unless --no-relaxed.
"""

from __future__ import annotations

import argparse
import time

from ccong.analysis.engine import run_analysis
from ccong.analysis.options import AnalysisOptions, ConstraintOptions
from ccong.builtin import synthetic_bottleneck


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--peak", type=float, default=5500.0, help="peak demand, veh/h")
    ap.add_argument("--steps", type=int, default=60, help="steps of the scenario (720 = the full 2 h)")
    ap.add_argument("--spatial", type=float, default=25.0, help="S_spat, km/h (negative = off)")
    ap.add_argument("--temporal", type=float, default=25.0, help="S_temp, km/h per step (negative = off)")
    ap.add_argument("--hold", type=int, default=None, help="hold length H, steps")
    ap.add_argument("--np", type=int, default=None)
    ap.add_argument("--nc", type=int, default=None)
    ap.add_argument("--formulations", default="binding-set,smooth")
    ap.add_argument("--no-relaxed", action="store_true", help="the paper's cascade only")
    args = ap.parse_args()
    constraints = ConstraintOptions(
        hold_steps=args.hold,
        max_spatial_step_kmh=args.spatial if args.spatial >= 0 else None,
        max_temporal_step_kmh=args.temporal if args.temporal >= 0 else None,
    )
    scenario = synthetic_bottleneck(args.peak, args.steps)
    print(f"peak {args.peak:g} veh/h, {args.steps} steps, constraints {constraints.model_dump(exclude_none=True)}")
    print("| formulation | wall s | windows | it. median / max | cascade windows | failed | delay veh-h | CC % |")
    print("|---|---|---|---|---|---|---|---|")
    walls: dict[str, float] = {}
    for formulation in args.formulations.split(","):
        options = AnalysisOptions(formulation=formulation, np=args.np, nc=args.nc, constraints=constraints,
                                  relaxed_start=not args.no_relaxed)
        t0 = time.perf_counter()
        s = run_analysis(scenario, options).summary
        walls[formulation] = time.perf_counter() - t0
        print(f"| {formulation} | {walls[formulation]:.1f} | {s['windows']} | {s['iterations_median']:g} / "
              f"{s['iterations_max']} | {s['windows_fallback']} | {s['windows_failed']} | "
              f"{s['controlled_delay_veh_h']:.2f} | {100 * s['controllable_congestion']:.2f} |", flush=True)
    if {"smooth", "binding-set"} <= walls.keys():
        print(f"binding-set is {walls['smooth'] / walls['binding-set']:.1f}x faster than smooth in this run")


if __name__ == "__main__":
    main()
