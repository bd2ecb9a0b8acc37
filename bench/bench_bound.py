"""How far the MPC sits from the full-horizon optimum, per scenario: MPC CC, full-horizon CC, the gap, the
best of ``--starts 3`` where asked, and the wall time of each.

    python bench/bench_bound.py [--peaks 5100:6500:50] [--starts-at 5500,6250] [--i24] [--workers 2]
        [--out docs/results/bound-sweep.md]

Each row is one ``run_analysis`` with ``bound="full-horizon"`` (and, for the peaks in ``--starts-at``, one
more with ``starts=3``), run in a process pool; the rows with one start also run the deployable controllers
(MTFC, thresholds) and report each one's share of the bound. The table is printed and written as markdown.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
I24 = ROOT.parent / "shared" / "data" / "i24-westbound-2022-11-30"
I24_PARAMS = ROOT / "examples" / "i24-2022-11-30-params.json"
#: the deployable controllers run beside each row with one start, under the default posting rules
CONTROLLERS = ("mtfc", "thresholds")


def parse_peaks(text: str) -> list[float]:
    if ":" in text:
        a, b, step = (float(x) for x in text.split(":"))
        out, x = [], a
        while x <= b + 1e-9:
            out.append(round(x, 6))
            x += step
        return out
    return [float(x) for x in text.split(",") if x]


def run(job: dict[str, Any]) -> dict[str, Any]:
    from ccong.analysis.engine import run_analysis
    from ccong.analysis.options import AnalysisOptions
    from ccong.builtin import synthetic_bottleneck

    if job["scenario"] == "i24":
        from ccong.calibration.fit import scenario_from_observed

        scenario, _ = scenario_from_observed(I24, I24_PARAMS)
    else:
        scenario = synthetic_bottleneck(job["peak"])
    t0, cpu0 = time.perf_counter(), time.process_time()
    controllers = list(CONTROLLERS) if job["starts"] == 1 else []
    s = run_analysis(scenario, AnalysisOptions(bound="full-horizon", starts=job["starts"],
                                               controllers=controllers)).summary
    b = s["bound"]
    row = {"scenario": job["scenario"], "peak": job.get("peak"), "starts": job["starts"], "mpc": b["mpc"],
           "full_horizon": b["full_horizon"], "best": b["best"], "gap_pp": b["gap_pp"],
           "limit": b["limit_stopped_a_solve"], "windows_failed": s["windows_failed"],
           "full_horizon_s": b["full_horizon_wall_s"], "full_horizon_cpu_s": b["full_horizon_cpu_s"], "wall_s": time.perf_counter() - t0,
           "cpu_s": time.process_time() - cpu0}
    for name, c in (s.get("controllers") or {}).items():
        # the realizable share of the bound: the delay the controller removes over the delay the best plan
        # found removes (same uncontrolled run, so the ratio of the two controllable congestions)
        row[f"{name}_cc"] = c["controllable_congestion"]
        # a controller whose limits diverged the model has no CC (null, with its error): no share either
        cc = c["controllable_congestion"]
        row[f"{name}_share_of_bound"] = cc / b["best"] if cc is not None and b["best"] > 1e-9 else None
    return row


def table(rows: list[dict[str, Any]]) -> str:
    def pct(x: Any) -> str:
        return "-" if x is None else f"{100 * x:.1f}"

    lines = ["| scenario | starts | MPC CC % | full-horizon CC % | best % | gap (points) | IPOPT limit hit | "
             "failed windows | MTFC CC % (share of bound %) | thresholds CC % (share of bound %) | "
             "full-horizon s (CPU s) | total s | total CPU s |", "|" + "---|" * 13]
    for r in rows:
        name = "I-24 11/30" if r["scenario"] == "i24" else f"peak {r['peak']:g}"
        ctrl = [f"{pct(r.get(f'{c}_cc'))} ({pct(r.get(f'{c}_share_of_bound'))})" if f"{c}_cc" in r else "-"
                for c in CONTROLLERS]
        lines.append(f"| {name} | {r['starts']} | {100 * r['mpc']:.2f} | {100 * r['full_horizon']:.2f} | "
                     f"{100 * r['best']:.2f} | {r['gap_pp']:.2f} | {'yes' if r['limit'] else 'no'} | "
                     f"{r['windows_failed']} | {ctrl[0]} | {ctrl[1]} | {r['full_horizon_s']:.0f} "
                     f"({r.get('full_horizon_cpu_s') or float('nan'):.0f}) | "
                     f"{r['wall_s']:.0f} | {r['cpu_s']:.0f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--peaks", default="5100:6500:50")
    ap.add_argument("--starts-at", default="5500,5800,6250,6500", help="peaks also run with --starts 3")
    ap.add_argument("--i24", action="store_true", help="add I-24 westbound 2022-11-30 (observed day)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default=str(ROOT / "docs" / "results" / "bound-sweep.md"))
    args = ap.parse_args(argv)
    jobs = [{"scenario": "synthetic", "peak": p, "starts": 1} for p in parse_peaks(args.peaks)]
    jobs += [{"scenario": "synthetic", "peak": p, "starts": 3} for p in parse_peaks(args.starts_at)]
    if args.i24:
        jobs.append({"scenario": "i24", "starts": 1})
    t0 = time.perf_counter()
    rows = []
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        for row in pool.map(run, jobs):
            rows.append(row)
            print(json.dumps({k: (round(v, 4) if isinstance(v, float) else v) for k, v in row.items()}),
                  flush=True)
    rows.sort(key=lambda r: (r["scenario"], r.get("peak") or 0.0, r["starts"]))
    text = table(rows)
    print(text)
    Path(args.out).write_text(
        "# The MPC and the full-horizon optimum\n\n"
        f"`python bench/bench_bound.py {' '.join(argv or sys.argv[1:])}` ({time.strftime('%Y-%m-%d')}, this "
        f"2-core machine, {args.workers} workers, {time.perf_counter() - t0:.0f} s in all; wall times include "
        "other work on the machine).\n\n" + text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
