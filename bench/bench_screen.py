"""The screen's error and speed (issue 30): screened against full controllable congestion, in one run.

    python bench/bench_screen.py                                   # the 29 synthetic peaks, 1 worker
    python bench/bench_screen.py --peaks 5000,5500 --workers 2
    python bench/bench_screen.py --cases merge-vsl-rm,spatial5,temporal2,hold10,min-speed60,i24
    python bench/bench_screen.py --lever nc:40:10                  # another lever (Np:Nc on the fine grid)
    python bench/bench_screen.py --lever coarse:2:2:20:10          # coarse grid SF:TF, its MPC Np:Nc (coarse steps)
    python bench/bench_screen.py --lever condensed:60:30:10        # condensed windows Np:Nc, control blocks of 10 steps
    python bench/bench_screen.py --lever warm:50 --cases ""        # full MPC warm-started from the peak 50 veh/h lower
    python bench/bench_screen.py --lever rounds:1 --peaks "" --cases spatial5,hold10  # fewer binding-set rounds
    python bench/bench_screen.py --baseline rows.json              # against a previous run's rows (--save rows.json)

Every case runs twice, the baseline (``--baseline full``: the full MPC, the engine's defaults) and the lever
(``screen``: ``options.fidelity = "screen"``), each ``run_analysis`` timed in its worker process (wall and
CPU seconds; CPU with the C compiler's, the run starting from an empty cache of compiled window functions).
The workers import the engine when they start; before a screen case, its corridor's window functions are
built (compiled once per corridor: later cases of the corridor load them), timed apart and printed on their
own line. Every CC is the plan re-simulated on the exact model. Prints one row per case as it finishes,
then the largest and mean absolute error (percentage points), the total wall and CPU time of each side and
the per-case ratios (the median and the smallest); ``--markdown`` prints the table for docs/results/screen.md.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from timing import cpu_seconds, fresh_compile_cache

ROOT = Path(__file__).resolve().parents[1]
I24 = ROOT.parent / "shared" / "data" / "i24-westbound-2022-11-30"
I24_PARAMS = ROOT / "examples" / "i24-2022-11-30-params.json"

#: the named cases beside the peaks: (scenario, options) as `ccong run` would take them
CASES: dict[str, dict[str, Any]] = {
    "merge-vsl-rm": {"scenario": "synthetic-merge", "options": {"interventions": ["vsl", "rm"]}},
    "spatial5": {"scenario": "synthetic-bottleneck", "steps": 240, "options": {"constraints": {"max_spatial_step_kmh": 5.0}}},
    "temporal2": {"scenario": "synthetic-bottleneck", "options": {"constraints": {"max_temporal_step_kmh": 2.0}}},
    "hold10": {"scenario": "synthetic-bottleneck", "options": {"constraints": {"hold_steps": 10}}},
    "min-speed60": {"scenario": "synthetic-bottleneck", "options": {"constraints": {"min_speed_limit_kmh": 60.0}}},
    "i24": {"scenario": "i24", "options": {}},
}


def scenario_of(case: dict[str, Any]) -> Any:
    from ccong.builtin import BUILTINS, DEFAULT_PEAK_VEH_H

    name = case["scenario"]
    if name == "i24":
        from ccong.calibration.fit import scenario_from_observed

        return scenario_from_observed(I24, I24_PARAMS)[0]
    return BUILTINS[name](case.get("peak", DEFAULT_PEAK_VEH_H[name]), case.get("steps", 720))


def warm_started_cc(case: dict[str, Any], scenario: Any, options: Any, delta: float) -> float:
    """The full MPC with each window's first start the applied plan of the same corridor at the peak ``delta``
    veh/h lower (a neighbouring peak analysed before: its run is not timed here, see ``measure``)."""
    import numpy as np

    import ccong.optimize.mpc as mpc
    from ccong.analysis.engine import run_analysis
    from ccong.model.metanet import SPEED_LIMIT
    from ccong.optimize.feasibility import feasible_plan
    from ccong.optimize.window import make_start

    neighbour = case["_neighbour_plan"]
    plain = mpc.cascade

    def with_neighbour(problem: Any, previous: Any, nc: int) -> Any:
        t, k = problem.t_start, problem.steps
        rows = neighbour[t:t + k]
        if len(rows) == k:
            yield make_start(problem, "neighbour", feasible_plan(problem, {SPEED_LIMIT: np.asarray(rows, float)}))
        yield from plain(problem, previous, nc)

    mpc.cascade = with_neighbour
    try:
        return float(run_analysis(scenario, options.model_copy(update={"fidelity": "full"})).summary["controllable_congestion"])
    finally:
        mpc.cascade = plain


def lever_cc(scenario: Any, options: Any, lever: str, case: dict[str, Any] | None = None) -> float:
    """The CC of a lever other than the engine's screen, its plan re-simulated on the exact (fine) model."""
    from ccong.analysis.candidate_plans import run_candidates
    from ccong.analysis.engine import make_solver, run_analysis
    from ccong.analysis.plant import metrics_of, simulate_plan
    from ccong.analysis.screen import coarse_grid

    kind, *nums = lever.split(":")
    if kind == "warm":  # a warm start from a neighbouring peak of the same corridor
        assert case is not None
        return warm_started_cc(case, scenario, options, float(nums[0]))
    if kind == "rounds":  # fewer binding-set rounds (constrained runs): the full MPC otherwise
        import ccong.optimize.formulation as formulation

        kept = formulation.BINDING_ROUNDS
        formulation.BINDING_ROUNDS = int(nums[0])
        try:
            return float(run_analysis(scenario, options.model_copy(update={"fidelity": "full"})).summary["controllable_congestion"])
        finally:
            formulation.BINDING_ROUNDS = kept
    if kind == "nc":
        opts = options.model_copy(update={"np": int(nums[0]), "nc": int(nums[1])})
        return float(run_analysis(scenario, opts).summary["controllable_congestion"])
    if kind == "coarse":
        sf, tf, n_p, n_c = (int(x) for x in nums)
        grid = coarse_grid(scenario, sf, tf)
        opts = options.model_copy(update={"np": n_p, "nc": n_c})
        best, _, _ = run_candidates(grid.coarse, opts, lambda f: make_solver(opts.backend, f))
        unc = simulate_plan(scenario, None)
        return float(metrics_of(scenario, unc, simulate_plan(scenario, grid.fine_plan(best.plan))).controllable_congestion)
    if kind == "condensed":  # the condensed (single-shooting, L-BFGS) windows of ccong.optimize.condensed
        from ccong.optimize.condensed import CondensedWindowSolver

        n_p, n_c, block = (int(x) for x in nums[:3])
        eps = {"eps": float(nums[3])} if len(nums) > 3 else {}
        opts = options.model_copy(update={"np": n_p, "nc": n_c, "relaxed_start": False})
        best, _, _ = run_candidates(scenario, opts, lambda f: CondensedWindowSolver(block, **eps))
        unc = simulate_plan(scenario, None)
        return float(metrics_of(scenario, unc, best.trajectory).controllable_congestion)
    raise SystemExit(f"--lever {lever!r}: use screen, nc:NP:NC, coarse:SF:TF:NP:NC, condensed:NP:NC:BLOCK[:EPS], "
                     "warm:DELTA or rounds:N")


def measure(task: tuple[str, dict[str, Any], str]) -> dict[str, Any]:
    """One case on one side, timed in this process: CC (percent), wall and CPU seconds (with the compiler's)."""
    label, case, side = task
    from ccong.analysis.engine import run_analysis
    from ccong.analysis.options import AnalysisOptions

    scenario = scenario_of(case)
    options = AnalysisOptions.model_validate(case.get("options", {}))
    prepare_wall, prepare_cpu = 0.0, 0.0
    if side.startswith("warm:"):  # the neighbouring peak's full MPC, run before and not timed (its plan is reused)
        from ccong.builtin import BUILTINS

        if case.get("scenario") != "synthetic-bottleneck" or "peak" not in case:
            raise SystemExit(f"--lever {side}: a warm start from a neighbouring peak needs the synthetic peaks (--cases '')")
        lower = BUILTINS["synthetic-bottleneck"](case["peak"] - float(side.split(":")[1]), case.get("steps", 720))
        neighbour = run_analysis(lower, options.model_copy(update={"fidelity": "full"}))
        case = {**case, "_neighbour_plan": neighbour.fields["speed_limits"]}
    if side == "screen":  # the corridor's window functions (compiled once per corridor), timed on their own
        from ccong.analysis.screen import prepare_screen

        t0, c0 = time.perf_counter(), cpu_seconds()
        prepare_screen(scenario, options)
        prepare_wall, prepare_cpu = time.perf_counter() - t0, cpu_seconds() - c0
    t0, c0 = time.perf_counter(), cpu_seconds()
    if side in ("full", "screen"):
        cc = float(run_analysis(scenario, options.model_copy(update={"fidelity": side})).summary["controllable_congestion"])
    else:
        cc = lever_cc(scenario, options, side, case)
    return {"case": label, "side": side, "cc_percent": 100.0 * cc,
            "wall_s": time.perf_counter() - t0, "cpu_s": cpu_seconds() - c0,
            "prepare_wall_s": prepare_wall, "prepare_cpu_s": prepare_cpu}


def warm_worker() -> None:
    """A worker imports the engine of both sides when it starts (as a service's worker does), so neither
    side's first case pays the imports."""
    import ccong.analysis.engine  # noqa: F401
    import ccong.analysis.screen  # noqa: F401
    import ccong.optimize.condensed  # noqa: F401


def tasks_of(args: argparse.Namespace) -> list[tuple[str, dict[str, Any]]]:
    from ccong.cli.common import parse_range

    out: list[tuple[str, dict[str, Any]]] = []
    if args.peaks:
        out += [(f"peak {p:g}", {"scenario": "synthetic-bottleneck", "peak": p}) for p in parse_range(args.peaks, "--peaks")]
    for name in filter(None, args.cases.split(",")):
        if name not in CASES:
            raise SystemExit(f"--cases: {name!r} is unknown; use {', '.join(CASES)}")
        out.append((name, CASES[name]))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--peaks", default="5100:6500:50", help="synthetic-bottleneck peaks, A:B:STEP or a list ('' for none)")
    ap.add_argument("--cases", default="", help=f"named cases too: {', '.join(CASES)}")
    ap.add_argument("--lever", default="screen", help="screen (options.fidelity), nc:NP:NC, coarse:SF:TF:NP:NC, "
                    "condensed:NP:NC:BLOCK[:EPS], warm:DELTA (peaks only) or rounds:N")
    ap.add_argument("--baseline", default="full", help="full (the full MPC in this run) or a --save JSON of an earlier run")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--save", default=None, help="write the rows (both sides) to this JSON")
    ap.add_argument("--markdown", action="store_true", help="print the table as Markdown")
    ap.add_argument("--keep-compile-cache", action="store_true",
                    help="reuse the compiled window functions kept on disk (default: an empty cache, compiles paid)")
    args = ap.parse_args()
    print(f"compiled window functions: {fresh_compile_cache(args.keep_compile_cache)}", flush=True)
    cases = tasks_of(args)
    rows: dict[tuple[str, str], dict[str, Any]] = {}
    if args.baseline != "full":
        for r in json.loads(Path(args.baseline).read_text()):
            if r["side"] == "full":
                rows[(r["case"], "full")] = r
    jobs = [(label, case, side) for label, case in cases for side in ("full", args.lever) if (label, side) not in rows]
    started = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.workers, initializer=warm_worker) as pool:
        for r in pool.map(measure, jobs):
            rows[(r["case"], r["side"])] = r
            print(json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in r.items()}), flush=True)
    total_wall = time.perf_counter() - started
    if args.save:
        Path(args.save).write_text(json.dumps(list(rows.values()), indent=1))
    table = []
    for label, _ in cases:
        full, lever = rows[(label, "full")], rows[(label, args.lever)]
        table.append({"case": label, "full": full["cc_percent"], "screen": lever["cc_percent"],
                      "error": lever["cc_percent"] - full["cc_percent"],
                      "full_wall": full["wall_s"], "screen_wall": lever["wall_s"],
                      "full_cpu": full["cpu_s"], "screen_cpu": lever["cpu_s"]})
    errors = [abs(t["error"]) for t in table]
    wall_ratio = [t["full_wall"] / t["screen_wall"] for t in table]
    cpu_ratio = [t["full_cpu"] / t["screen_cpu"] for t in table]
    sums = {k: sum(t[k] for t in table) for k in ("full_wall", "screen_wall", "full_cpu", "screen_cpu")}
    if args.markdown:
        print("| case | full CC % | screen CC % | error, points | full wall s | screen wall s | wall ratio "
              "| full CPU s | screen CPU s | CPU ratio |")
        print("|---|---|---|---|---|---|---|---|---|---|")
        for t in table:
            print(f"| {t['case']} | {t['full']:.2f} | {t['screen']:.2f} | {t['error']:+.2f} | {t['full_wall']:.1f} "
                  f"| {t['screen_wall']:.1f} | {t['full_wall'] / t['screen_wall']:.1f}x | {t['full_cpu']:.1f} "
                  f"| {t['screen_cpu']:.1f} | {t['full_cpu'] / t['screen_cpu']:.1f}x |")
        print()
    prepared = [r for r in rows.values() if r.get("prepare_cpu_s", 0.0) > 0.05]
    print(f"the screen's window functions, built and compiled once per corridor and worker before its first case "
          f"(not in the rows): {len(prepared)} times, CPU {sum(r['prepare_cpu_s'] for r in prepared):.1f} s, "
          f"wall {sum(r['prepare_wall_s'] for r in prepared):.1f} s "
          f"({', '.join('{} {:.2f} s'.format(r['case'], r['prepare_cpu_s']) for r in prepared)})")
    print(f"{len(table)} cases, lever {args.lever} against {args.baseline}, {args.workers} worker(s), "
          f"{os.cpu_count()} CPUs, {total_wall:.0f} s in all:")
    print(f"  |error| largest {max(errors):.2f} points, mean {statistics.mean(errors):.2f} points")
    print(f"  wall: full {sums['full_wall']:.1f} s, screen {sums['screen_wall']:.1f} s, "
          f"{sums['full_wall'] / sums['screen_wall']:.2f}x in all; per case median {statistics.median(wall_ratio):.2f}x, "
          f"smallest {min(wall_ratio):.2f}x")
    print(f"  CPU: full {sums['full_cpu']:.1f} s, screen {sums['screen_cpu']:.1f} s, "
          f"{sums['full_cpu'] / sums['screen_cpu']:.2f}x in all; per case median {statistics.median(cpu_ratio):.2f}x, "
          f"smallest {min(cpu_ratio):.2f}x")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
