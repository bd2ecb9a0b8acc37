"""What deployable controllers realize of the controllable congestion: MPC vs MTFC vs speed thresholds.

    python bench/bench_controllers.py                          # synthetic peaks 5500, 5800, 6250 (one MPC each)
    python bench/bench_controllers.py --peaks 5800 --i24       # + I-24 westbound 2022-11-30
    python bench/bench_controllers.py --constrained-mpc        # + the MPC under the same hold and minimum
    python bench/bench_controllers.py --tune                   # MTFC's gain grid at peak 5800 (no MPC)

For every scenario one MPC (the default analysis, 720 steps, Np 40) gives D_mpc; each controller runs
closed-loop on the exact plant under each posting configuration and prints its delay, its controllable
congestion and its realizable share (D_uc - D) / (D_uc - D_mpc). Wall times are printed, not asserted.
"""

from __future__ import annotations

import argparse
import itertools
import time

from ccong.analysis.engine import run_analysis, simulate_plan
from ccong.analysis.options import AnalysisOptions, ConstraintOptions
from ccong.builtin import synthetic_bottleneck
from ccong.controllers import MTFC, PostingRules, controllers_report, evaluate_plan, run_closed_loop
from ccong.scenario import Scenario

I24_DIR = "/work/shared/data/i24-westbound-2022-11-30"
I24_PARAMS = "examples/i24-2022-11-30-params.json"
#: the posting configurations of the table: the defaults, and a stricter agency (50 km/h floor, 5-minute hold)
POSTINGS = {"default (10 km/h, min 20, hold 6 = 1 min)": PostingRules(),
            "strict (10 km/h, min 50, hold 30 = 5 min)": PostingRules(min_speed_limit_kmh=50.0, hold_steps=30)}
NAMES = ["mtfc", "thresholds"]


def tune(peak: float) -> None:
    """The grid the MTFC gains were chosen from (ccong.controllers.mtfc)."""
    scenario = synthetic_bottleneck(peak)
    unc = simulate_plan(scenario, None)
    rules = PostingRules()
    rows = []
    for k_p, k_i, acc in itertools.product([0.0, 0.01, 0.02, 0.05], [0.001, 0.0025, 0.005, 0.01, 0.02], [0, 1, 2, 3]):
        run = run_closed_loop(scenario, MTFC(k_p=k_p, k_i=k_i, acceleration_segments=acc), rules)
        rows.append((evaluate_plan(scenario, run.limits, unc).delay_veh_h, k_p, k_i, acc))
    rows.sort()
    print(f"MTFC gain grid at peak {peak:g}, default posting; best 8 of {len(rows)}:")
    print("| delay veh-h | K_P | K_I | acceleration segments |\n|---|---|---|---|")
    for d, k_p, k_i, acc in rows[:8]:
        print(f"| {d:.1f} | {k_p:g} | {k_i:g} | {acc} |")


def table(label: str, scenario: Scenario, constrained_mpc: bool) -> None:
    t0 = time.perf_counter()
    s = run_analysis(scenario, AnalysisOptions()).summary
    mpc_wall = time.perf_counter() - t0
    d_uc, d_mpc = s["uncontrolled_delay_veh_h"], s["controlled_delay_veh_h"]
    print(f"\n### {label}\nuncontrolled delay {d_uc:.1f} veh-h; MPC (unconstrained, Np 40) delay {d_mpc:.1f} veh-h, "
          f"CC {100 * s['controllable_congestion']:.1f} %, {mpc_wall:.0f} s")
    print("| posting | controller | delay veh-h | CC % | realizable share % | broken | wall s |\n|---|---|---|---|---|---|---|")
    for pname, rules in POSTINGS.items():
        for name in NAMES:
            t1 = time.perf_counter()
            c = controllers_report(scenario, [name], rules, d_mpc)[name]
            share = c["realizable_share"]
            if c["error"]:
                print(f"| {pname} | {name} | diverged | | | {c['error'][:90]} | {time.perf_counter() - t1:.1f} |")
                continue
            print(f"| {pname} | {name} | {c['delay_veh_h']:.1f} | {100 * c['controllable_congestion']:.1f} | "
                  f"{'n/a' if share is None else f'{100 * share:.1f}'} | {c['constraints']['broken'] or '-'} | "
                  f"{time.perf_counter() - t1:.1f} |", flush=True)
    if constrained_mpc:
        for pname, rules in POSTINGS.items():
            # Np = max(40, H), Nc = H: the default Np = 2H (12 steps at H = 6) found no useful control at all
            # (measured: CC 0.0 % at peak 5800), the horizon too short to see the jam the limits prevent
            opts = AnalysisOptions(np=max(40, rules.hold_steps), nc=rules.hold_steps,
                                   constraints=ConstraintOptions(hold_steps=rules.hold_steps,
                                                                 min_speed_limit_kmh=rules.min_speed_limit_kmh))
            opts = opts.model_copy(update={"controllers": NAMES, "posting": rules})
            t1 = time.perf_counter()
            sc = run_analysis(scenario, opts).summary
            shares = ", ".join(f"{n} {_pct(c['realizable_share'])}" for n, c in sc["controllers"].items())
            print(f"MPC under the {pname} hold and minimum (no display grid): delay {sc['controlled_delay_veh_h']:.1f} "
                  f"veh-h, CC {100 * sc['controllable_congestion']:.1f} %, failed windows {sc['windows_failed']}, "
                  f"{time.perf_counter() - t1:.0f} s; shares of this MPC: {shares}", flush=True)


def _pct(v: float | None) -> str:
    return "n/a" if v is None else f"{100 * v:.1f} %"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--peaks", default="5500,5800,6250", help="synthetic peak demands, veh/h (empty = none)")
    ap.add_argument("--i24", action="store_true", help="also I-24 westbound 2022-11-30 (observed day)")
    ap.add_argument("--constrained-mpc", action="store_true", help="also the MPC under each posting's hold and minimum")
    ap.add_argument("--tune", action="store_true", help="print MTFC's gain grid at peak 5800 and stop")
    args = ap.parse_args()
    if args.tune:
        tune(5800.0)
        return
    for peak in [float(x) for x in args.peaks.split(",") if x.strip()]:
        table(f"synthetic bottleneck, peak {peak:g} veh/h", synthetic_bottleneck(peak), args.constrained_mpc)
    if args.i24:
        from ccong.calibration.fit import scenario_from_observed

        scenario, _ = scenario_from_observed(I24_DIR, I24_PARAMS)
        table("I-24 westbound 2022-11-30", scenario, args.constrained_mpc)


if __name__ == "__main__":
    main()
