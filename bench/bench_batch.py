"""Runs of one corridor simulated at once (``ccong.model.batch``) against one by one, where the product does it,
in one run on this machine: the fit's stability check (and a screened study day around it), and the MPC's
judging of each window's start plans on the exact model (a screen and a full MPC).

    python bench/bench_batch.py                 # both parts, 3 repeats of the stability rows
    python bench/bench_batch.py --part mpc --peaks 5500,6100
    python bench/bench_batch.py --repeats 5 --json

Per day: the check's wall and CPU seconds both ways (the best of ``--repeats``), whether the two reports are the
same (every field but ``wall_s``), and then the day as a screened study day computes it
(``ccong.study.run.compute_day`` at fidelity screen, given the day's parameters, so no calibration), with the
check at once and one by one, and the check's share of it. The generated day is calibrated first (printed
apart, not in the figures). Also without the speed floor on 11/30, where 97 of the 178 changes diverge.

The MPC part (``--part mpc``): each synthetic peak of ``--peaks`` (720 steps) and I-24 11/30 with its shipped
parameters, at fidelity screen and full, with the starts judged at once (``mpc.RUNS_AT_ONCE``, the product)
and one by one: the CC of both (they must be equal to the last digit) and the CPU seconds (one run each, the
compiles of the screen done before).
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
    ap.add_argument("--part", choices=("both", "stability", "mpc"), default="both")
    ap.add_argument("--repeats", type=int, default=3, help="repeats of each stability row (the best is kept)")
    ap.add_argument("--peaks", default="5500,6100", help="synthetic peaks of the MPC part, veh/h")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if args.part in ("both", "stability"):
        stability_part(args)
    if args.part in ("both", "mpc"):
        mpc_part(args)


def stability_part(args: argparse.Namespace) -> None:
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
    else:
        print_stability(rows)


def print_stability(rows: list[dict[str, Any]]) -> None:
    print("| day | changes (diverged) | one by one: wall / CPU s | at once: wall / CPU s | CPU ratio | same report | "
          "screened study day, at once / one by one: CPU s | day ratio |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        day = (f"{r['day_at_once_cpu_s']:.2f} / {r['day_one_by_one_cpu_s']:.2f} | {r['day_cpu_ratio']:.2f}x"
               if "day_cpu_ratio" in r else "- | -")
        print(f"| {r['day']} | {r['tried']} ({r['diverged']}) | {r['one_by_one_wall_s']:.3f} / {r['one_by_one_cpu_s']:.3f} | "
              f"{r['at_once_wall_s']:.3f} / {r['at_once_cpu_s']:.3f} | {r['cpu_ratio']:.1f}x | {r['same_report']} | {day} |")



def mpc_part(args: argparse.Namespace) -> None:
    from ccong_testkit.observed import I24, I24_PARAMS

    import ccong.optimize.mpc as mpc
    from ccong.analysis.engine import run_analysis
    from ccong.analysis.options import AnalysisOptions
    from ccong.builtin import builtin_scenario
    from ccong.calibration.fit import scenario_from_fields
    from ccong.io.observed import load_observed
    from ccong.io.params import load_params

    cases = [(f"peak {float(p):g}", builtin_scenario("synthetic-bottleneck", float(p), 720))
             for p in args.peaks.split(",") if p]
    cases.append(("I-24 11/30", scenario_from_fields(load_observed(I24), load_params(I24_PARAMS))[0]))
    rows = []
    for label, scenario in cases:
        for fidelity in ("screen", "full"):
            options = AnalysisOptions(fidelity=fidelity)  # type: ignore[arg-type]
            if fidelity == "screen":
                run_analysis(scenario, options)  # its compiles, out of the figures
            row: dict[str, Any] = {"case": label, "fidelity": fidelity}
            for mode in (True, False):
                mpc.RUNS_AT_ONCE = mode
                try:
                    _, cpu, result = best_of(1, run_analysis, scenario, options)
                finally:
                    mpc.RUNS_AT_ONCE = True
                name = "at_once" if mode else "one_by_one"
                row[f"{name}_cpu_s"], row[f"{name}_cc"] = cpu, float(result.summary["controllable_congestion"])
            row["same_cc"] = row["at_once_cc"] == row["one_by_one_cc"]
            row["cpu_ratio"] = row["one_by_one_cpu_s"] / row["at_once_cpu_s"]
            rows.append(row)
            print(f"  {label} {fidelity}: {row['one_by_one_cpu_s']:.1f} -> {row['at_once_cpu_s']:.1f} CPU s",
                  file=sys.stderr)
    if args.json:
        print(json.dumps(rows, indent=1))
        return
    print("\n| case | fidelity | CC at once | CC one by one | same | CPU s one by one | CPU s at once | ratio |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['case']} | {r['fidelity']} | {100 * r['at_once_cc']:.4f} % | {100 * r['one_by_one_cc']:.4f} % | "
              f"{r['same_cc']} | {r['one_by_one_cpu_s']:.2f} | {r['at_once_cpu_s']:.2f} | {r['cpu_ratio']:.2f}x |")


if __name__ == "__main__":
    main()
