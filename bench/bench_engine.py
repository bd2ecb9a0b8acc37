"""Engine benchmark: the full peak-5500 synthetic scenario per backend, in one run.

Prints per-window solve time (median, max), IPOPT iterations (median, max), windows that needed a
fallback start or failed, whole-scenario wall time and controllable congestion, and the speed-up of
casadi over pyomo. Usage: python bench/bench_engine.py [--peak 5500] [--steps 720] [--backends casadi,pyomo]
[--formulations cap-inequality] [--starts 1]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from ccong.builtin import synthetic_bottleneck
from ccong.engine import run_analysis
from ccong.options import AnalysisOptions


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--peak", type=float, default=5500.0)
    ap.add_argument("--steps", type=int, default=720)
    ap.add_argument("--backends", default="casadi,pyomo")
    ap.add_argument("--formulations", default="cap-inequality")
    ap.add_argument("--starts", type=int, default=1)
    ap.add_argument("--np", type=int, default=None)
    ap.add_argument("--nc", type=int, default=None)
    args = ap.parse_args()
    scenario = synthetic_bottleneck(args.peak, args.steps)
    walls: dict[str, float] = {}
    for formulation in args.formulations.split(","):
        for backend in args.backends.split(","):
            opts = AnalysisOptions(backend=backend, formulation=formulation, starts=args.starts,  # type: ignore[arg-type]
                                   np=args.np, nc=args.nc)
            t0 = time.perf_counter()
            result = run_analysis(scenario, opts)
            wall = time.perf_counter() - t0
            walls[f"{backend}/{formulation}"] = wall
            w = result.windows
            secs = np.array([x["seconds"] for x in w])
            its = np.array([x["iterations"] for x in w])
            limited = sum(1 for x in w for a in x["attempts"] if a["outcome"] == "limit")
            s = result.summary
            print(json.dumps({
                "backend": backend, "formulation": formulation, "peak_demand_veh_h": args.peak,
                "steps": args.steps, "windows": len(w),
                "window_s_median": round(float(np.median(secs)), 3), "window_s_max": round(float(secs.max()), 3),
                "iterations_median": float(np.median(its)), "iterations_max": int(its.max()),
                "windows_fallback": s["windows_fallback"], "windows_failed": s["windows_failed"],
                "solves_stopped_by_limit": limited, "wall_s": round(wall, 1),
                "uncontrolled_delay_veh_h": round(s["uncontrolled_delay_veh_h"], 1),
                "controlled_delay_veh_h": round(s["controlled_delay_veh_h"], 1),
                "controllable_congestion": round(s["controllable_congestion"], 4),
            }), flush=True)
    for formulation in args.formulations.split(","):
        a, b = walls.get(f"casadi/{formulation}"), walls.get(f"pyomo/{formulation}")
        if a and b:
            print(f"speed-up casadi over pyomo ({formulation}): {b / a:.1f}x")


if __name__ == "__main__":
    main()
