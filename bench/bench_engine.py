"""Engine benchmark: the full peak-5500 synthetic scenario per solver profile and backend, in one run.

Each configuration runs in its own child process (so its peak RSS is its own and no NLP cache is shared),
interleaved over ``--repeats``; medians are printed. Per run: wall and CPU seconds, per-window solve time
and IPOPT iterations (median, max) of the windows solved, windows left unsolved by the free-flow screen
(``fast`` only), windows that needed a fallback start or failed, solves
stopped by a limit, controllable congestion and peak RSS. Then the ratio of each profile to ``baseline``
(today's configuration before issue 14) and of casadi to pyomo.

    python bench/bench_engine.py                                   # peak 5500, 720 steps, casadi fast+baseline
    python bench/bench_engine.py --backends casadi,pyomo --pyomo-steps 160
    python bench/bench_engine.py --spatial 5 --temporal 25 --steps 240   # a constrained run
    python bench/bench_engine.py --peaks 5100,5500,5800,6250,6500 --repeats 1   # a sweep subset
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from typing import Any


def child(args: argparse.Namespace) -> None:
    os.environ["CCONG_SOLVER_PROFILE"] = args.profile
    from ccong.analysis.engine import run_analysis
    from ccong.analysis.options import AnalysisOptions, ConstraintOptions
    from ccong.builtin import synthetic_bottleneck

    constraints = ConstraintOptions(
        max_spatial_step_kmh=args.spatial if args.spatial >= 0 else None,
        max_temporal_step_kmh=args.temporal if args.temporal >= 0 else None,
    )
    opts = AnalysisOptions(backend=args.backend, starts=args.starts, np=args.np, nc=args.nc,  # type: ignore[arg-type]
                           constraints=constraints)
    scenario = synthetic_bottleneck(args.peak, args.steps)
    c0, t0 = time.process_time(), time.perf_counter()
    result = run_analysis(scenario, opts)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    w = result.windows
    s = result.summary  # its iteration and per-window time figures are those of the windows solved
    print(json.dumps({
        "backend": args.backend, "profile": args.profile, "formulation": s.get("formulation", opts.resolved_formulation),
        "peak": args.peak, "steps": args.steps, "windows": len(w), "windows_free_flow": s["windows_free_flow"],
        "wall_s": round(wall, 2), "cpu_s": round(cpu, 2),
        "window_s_median": round(s["window_seconds_median"], 3), "window_s_max": round(s["window_seconds_max"], 3),
        "iterations_median": s["iterations_median"], "iterations_max": s["iterations_max"],
        "windows_fallback": s["windows_fallback"], "windows_failed": s["windows_failed"],
        "solves_stopped_by_limit": sum(1 for x in w for a in x["attempts"] if a["outcome"] == "limit"),
        "controllable_congestion": round(float(s["controllable_congestion"]), 6),
        "peak_rss_mib": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
    }), flush=True)


def run_child(args: argparse.Namespace, backend: str, profile: str, peak: float, steps: int) -> dict[str, Any]:
    cmd = [sys.executable, __file__, "--child", "--backend", backend, "--profile", profile, "--peak", str(peak),
           "--steps", str(steps), "--starts", str(args.starts), "--spatial", str(args.spatial),
           "--temporal", str(args.temporal)]
    if args.np:
        cmd += ["--np", str(args.np)]
    if args.nc:
        cmd += ["--nc", str(args.nc)]
    out = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise SystemExit(f"child {backend}/{profile} peak {peak:g} failed:\n{out.stderr[-3000:]}")
    row: dict[str, Any] = json.loads(out.stdout.strip().splitlines()[-1])
    print(json.dumps(row), flush=True)
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--peaks", default="5500", help="peak demands, veh/h, comma-separated")
    ap.add_argument("--peak", type=float, default=5500.0, help=argparse.SUPPRESS)
    ap.add_argument("--steps", type=int, default=720)
    ap.add_argument("--backends", default="casadi", help="casadi,pyomo")
    ap.add_argument("--backend", default="casadi", help=argparse.SUPPRESS)
    ap.add_argument("--pyomo-steps", type=int, default=None, help="steps of the pyomo runs (default --steps)")
    ap.add_argument("--profiles", default="fast,baseline", help="casadi solver profiles (CCONG_SOLVER_PROFILE)")
    ap.add_argument("--profile", default="fast", help=argparse.SUPPRESS)
    ap.add_argument("--repeats", type=int, default=1, help="interleaved repeats of each configuration")
    ap.add_argument("--starts", type=int, default=1)
    ap.add_argument("--spatial", type=float, default=-1.0, help="S_spat, km/h (negative = off)")
    ap.add_argument("--temporal", type=float, default=-1.0, help="S_temp, km/h per step (negative = off)")
    ap.add_argument("--np", type=int, default=None)
    ap.add_argument("--nc", type=int, default=None)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(args)
        return
    profiles = args.profiles.split(",")
    rows: dict[tuple[str, str, float], list[dict[str, Any]]] = {}
    for _ in range(args.repeats):
        for peak in (float(x) for x in args.peaks.split(",")):
            for backend in args.backends.split(","):
                for profile in profiles if backend == "casadi" else ["baseline"]:
                    steps = args.pyomo_steps if backend == "pyomo" and args.pyomo_steps else args.steps
                    rows.setdefault((backend, profile, peak), []).append(run_child(args, backend, profile, peak, steps))

    def median(backend: str, profile: str, key: str) -> float:
        values = [r[key] for (b, p, _), runs in rows.items() if b == backend and p == profile for r in runs]
        per_peak = [statistics.median(r[key] for r in runs) for (b, p, _), runs in rows.items()
                    if b == backend and p == profile]
        return float(sum(per_peak)) if values else float("nan")

    print(f"summed over peaks {args.peaks}, medians of {args.repeats} repeat(s), {args.steps} steps:")
    for profile in profiles:
        print(f"  casadi/{profile}: wall {median('casadi', profile, 'wall_s'):.1f} s, "
              f"CPU {median('casadi', profile, 'cpu_s'):.1f} s")
    if "baseline" in profiles:
        for profile in profiles:
            if profile != "baseline":
                for key in ("wall_s", "cpu_s"):
                    ratio = median("casadi", "baseline", key) / median("casadi", profile, key)
                    print(f"  {profile} is {ratio:.2f}x faster than baseline ({key[:-2]} time)")
    if "pyomo" in args.backends.split(","):
        py = median("pyomo", "baseline", "wall_s")
        print(f"  pyomo/baseline: wall {py:.1f} s on {args.pyomo_steps or args.steps} steps")


if __name__ == "__main__":
    main()
