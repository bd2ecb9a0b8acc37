"""The fit's stability check, its runs one by one against all at once (``ccong.model.batch``), and what that
changes for a screened study day, in one run on this machine.

    python bench/bench_stability.py                 # 11/30 (real) and a generated I-24-like day, 3 repeats
    python bench/bench_stability.py --repeats 5 --json

Per day: the check's wall and CPU seconds both ways (the best of ``--repeats``), whether the two reports are the
same (every field but ``wall_s``), and then the day as a screened study day computes it
(``ccong.study.run.compute_day`` at fidelity screen, given the day's parameters, so no calibration), with the
check at once and one by one, and the check's share of it. The generated day is calibrated first (printed
apart, not in the figures). Also without the speed floor on 11/30, where 97 of the 178 changes diverge.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from timing import cpu_seconds

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))


def best_of(repeats: int, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> tuple[float, float, Any]:
    """The smallest wall and CPU seconds of ``repeats`` calls of ``fn(*args, **kwargs)``, and the last one's value."""
    walls, cpus, value = [], [], None
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), cpu_seconds()
        value = fn(*args, **kwargs)
        walls.append(time.perf_counter() - w0)
        cpus.append(cpu_seconds() - c0)
    return min(walls), min(cpus), value


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()

    from ccong_testkit.observed import I24, I24_PARAMS
    from ccong_testkit.study_days import SyntheticDay, make_day

    import ccong.calibration.stability as stability_module
    from ccong.analysis.options import AnalysisOptions
    from ccong.calibration.fit import calibrate
    from ccong.io.observed import load_observed
    from ccong.io.params import load_params, save_params
    from ccong.study.run import StudyOptions, compute_day

    work = Path(tempfile.mkdtemp(prefix="bench-stability-"))
    folder = make_day(SyntheticDay("2023-01-03", demand_scale=0.95, downstream_scale=0.9, seed=5), work / "days", None)
    generated = load_observed(folder)
    t0 = time.perf_counter()
    save_params(calibrate(generated, StudyOptions().calibration).params, work / "params.json")
    print(f"calibrated the generated day in {time.perf_counter() - t0:.1f} s (not in the figures)", file=sys.stderr)
    days = [("2022-11-30 (real)", load_observed(I24), Path(I24_PARAMS), True),
            ("2022-11-30 (real), no speed floor", load_observed(I24), Path(I24_PARAMS), False),
            ("2023-01-03 (synthetic)", generated, work / "params.json", True)]
    screen = StudyOptions(analysis=AnalysisOptions(fidelity="screen"))
    original = stability_module.stability
    rows = []
    for label, obs, params, floor in days:
        cp = load_params(params)
        one_w, one_c, one = best_of(args.repeats, original, obs, cp, speed_floor=floor, at_once=False)
        all_w, all_c, together = best_of(args.repeats, original, obs, cp, speed_floor=floor, at_once=True)
        same = {k: v for k, v in one.items() if k != "wall_s"} == {k: v for k, v in together.items() if k != "wall_s"}
        row: dict[str, Any] = {"day": label, "tried": one["tried"], "diverged": one["diverged"], "same_report": same,
                               "one_by_one_wall_s": one_w, "one_by_one_cpu_s": one_c, "at_once_wall_s": all_w,
                               "at_once_cpu_s": all_c, "cpu_ratio": one_c / all_c}
        if floor:  # the screened study day, with the check at once (the product) and one by one (the baseline)
            compute_day(obs, str(params), screen, work / "warm")  # compiles and imports out of the figures
            day = {}
            for mode in (True, False):
                stability_module.RUNS_AT_ONCE = mode
                try:
                    day[mode] = best_of(args.repeats, compute_day, obs, str(params), screen, work / "day")
                finally:
                    stability_module.RUNS_AT_ONCE = True
            row.update(day_at_once_wall_s=day[True][0], day_at_once_cpu_s=day[True][1],
                       day_one_by_one_wall_s=day[False][0], day_one_by_one_cpu_s=day[False][1],
                       day_cpu_ratio=day[False][1] / day[True][1])
        rows.append(row)
    if args.json:
        print(json.dumps(rows, indent=1))
        return
    print("| day | changes (diverged) | one by one: wall / CPU s | at once: wall / CPU s | CPU ratio | same report | "
          "screened study day, at once / one by one: CPU s | day ratio |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        day = (f"{r['day_at_once_cpu_s']:.2f} / {r['day_one_by_one_cpu_s']:.2f} | {r['day_cpu_ratio']:.2f}x"
               if "day_cpu_ratio" in r else "- | -")
        print(f"| {r['day']} | {r['tried']} ({r['diverged']}) | {r['one_by_one_wall_s']:.3f} / {r['one_by_one_cpu_s']:.3f} | "
              f"{r['at_once_wall_s']:.3f} / {r['at_once_cpu_s']:.3f} | {r['cpu_ratio']:.1f}x | {r['same_report']} | {day} |")


if __name__ == "__main__":
    main()
