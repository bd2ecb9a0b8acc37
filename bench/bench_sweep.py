"""The sweep of issue 14 per solver profile, in one run: `ccong sweep` as a user runs it, once per profile.

    python bench/bench_sweep.py                                   # 5100:6500:50, 2 workers, fast then baseline
    python bench/bench_sweep.py --peaks 5100:5300:100 --profiles fast,baseline --workers 2

Each profile's sweep is one `ccong sweep synthetic-bottleneck` process (``CCONG_SOLVER_PROFILE`` set),
timed from outside (wall seconds, and the CPU seconds of it and its workers). Prints per profile the wall
and CPU time, the failed windows, then each profile's wall-time ratio to ``baseline`` and the largest
difference of controllable congestion between the profiles over the peaks (percentage points).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any


def run_sweep(args: argparse.Namespace, profile: str, out: Path) -> dict[str, Any]:
    """One `ccong sweep` into the folder ``out``, timed; its rows summed up."""
    cmd = [sys.executable, "-m", "ccong.cli", "sweep", "synthetic-bottleneck", "--peak-demand", args.peaks,
           "--workers", str(args.workers), "--out", str(out)]
    env = {**os.environ, "CCONG_SOLVER_PROFILE": profile}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise SystemExit(f"the {profile} sweep failed:\n{done.stderr[-3000:]}")
    rows = json.loads((out / "sweep.json").read_text())
    return {
        "profile": profile, "peaks": len(rows), "wall_s": round(wall, 1),
        "cpu_s": round(after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime, 1),
        "windows_failed": sum(int(r["windows_failed"]) for r in rows),
        "cc_percent": {f"{r['peak_demand_veh_h']:g}": 100.0 * float(r["controllable_congestion"]) for r in rows},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--peaks", default="5100:6500:50", help="A:B:STEP veh/h, as `ccong sweep --peak-demand`")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--profiles", default="fast,baseline", help="solver profiles, run one after the other")
    args = ap.parse_args()
    results: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for profile in args.profiles.split(","):
            row = run_sweep(args, profile, Path(tmp) / profile)
            results[profile] = row
            print(json.dumps({k: v for k, v in row.items() if k != "cc_percent"}), flush=True)
    print(f"sweep {args.peaks} veh/h, {args.workers} workers:")
    for profile, row in results.items():
        print(f"  {profile}: wall {row['wall_s']:.1f} s, CPU {row['cpu_s']:.1f} s, {row['peaks']} peaks, "
              f"{row['windows_failed']} windows failed")
    if "baseline" in results:
        base = results["baseline"]
        for profile, row in results.items():
            if profile == "baseline":
                continue
            gap = max(abs(row["cc_percent"][k] - base["cc_percent"][k]) for k in base["cc_percent"])
            print(f"  {profile} is {base['wall_s'] / row['wall_s']:.2f}x faster than baseline (wall time); "
                  f"CC differs by at most {gap:.2g} percentage points over the peaks")


if __name__ == "__main__":
    main()
