"""`ccong study` with 1 and 2 workers in one run, and a re-submission with one day added.

    python bench/bench_study.py                       # 11/30 + 4 synthetic days of 120 steps, default MPC
    python bench/bench_study.py --steps 360           # the whole hour (about 2 min a day on one core)

The days are 11/30 (real, cut to --steps) and the four synthetic days of tests/ccong_testkit/study_days.py (the
calibrated 11/30 model with scaled demand and noise: fixtures, not observations). Each study is one
`ccong study` process timed from outside (wall seconds, and CPU seconds of it and its workers):

1. 1 worker, an empty cache: every day computed;
2. 2 workers, another empty cache: every day computed; the speed-up is wall(1) / wall(2);
3. the re-submission: the cache of (2) without the folder of one congested day (--added; what a study of the
   other four days leaves, since a day's folder depends on its content alone) and the five days again, 2
   workers: one day computed; its wall time against that day's and the mean day's in (1).

It prints one JSON object; the CC of every day must be equal across the three runs.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))

from ccong_testkit.study_days import study_days  # noqa: E402


def run_study(days: list[Path], out: Path, cache: Path, workers: int, mpc: list[str]) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "ccong.cli", "study", *map(str, days), "--out", str(out), "--cache", str(cache),
           "--workers", str(workers), "--json", "--quiet", *mpc]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise SystemExit(f"ccong study failed:\n{done.stderr[-3000:]}")
    study = json.loads(done.stdout)
    return {"workers": workers, "wall_s": round(wall, 1),
            "cpu_s": round(after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime, 1),
            "days_computed": sum(1 for r in study["days"] if not r["reused"]),
            "day_wall_s": {r["date"]: round(r["wall_s"], 1) for r in study["days"] if not r["reused"]},
            "cc": {r["date"]: r["controllable_congestion"] for r in study["days"]},
            "weighted_mean_cc": study["weighted_mean_cc"], "pair": study["pair"]["dates"] if study["pair"] else None}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    ap.add_argument("--steps", type=int, default=120, help="steps of each day (360 = the whole hour)")
    ap.add_argument("--np", type=int, default=None, help="MPC prediction horizon (default: the engine's, 40)")
    ap.add_argument("--added", default="2022-12-06", help="the day the re-submission adds (a congested one)")
    args = ap.parse_args()
    mpc = ["--np", str(args.np)] if args.np else []
    with tempfile.TemporaryDirectory(prefix="bench-study-") as scratch:
        work = Path(scratch)
        days = study_days(work / "days", args.steps)
        one = run_study(days, work / "out1", work / "cache1", 1, mpc)
        two = run_study(days, work / "out2", work / "cache2", 2, mpc)
        shutil.copytree(work / "cache2", work / "cache3")
        last = args.added
        key_dirs = [p for p in (work / "cache3").iterdir() if p.is_dir()
                    and json.loads((p / "observed" / "meta.json").read_text()).get("date") == last]
        assert len(key_dirs) == 1, key_dirs
        shutil.rmtree(key_dirs[0])
        again = run_study(days, work / "out3", work / "cache3", 2, mpc)
    mean_day = sum(one["day_wall_s"].values()) / len(one["day_wall_s"])
    cc_equal = one["cc"] == two["cc"] == again["cc"]
    print(json.dumps({
        "steps": args.steps, "days": len(days), "cpus": os.cpu_count(),
        "one_worker": one, "two_workers": two, "speed_up": round(one["wall_s"] / two["wall_s"], 2),
        "resubmission": again, "added_day": last, "added_day_wall_s_one_worker": one["day_wall_s"][last],
        "mean_day_wall_s_one_worker": round(mean_day, 1),
        "resubmission_over_added_day": round(again["wall_s"] / one["day_wall_s"][last], 2),
        "resubmission_over_mean_day": round(again["wall_s"] / mean_day, 2), "cc_equal_across_runs": cc_equal,
    }, indent=1))


if __name__ == "__main__":
    main()
