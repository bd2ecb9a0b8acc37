"""A portfolio screened, then refined, against the full MPC on every member, in one run (issue 30, point 4).

    nice -n 19 python bench/bench_portfolio.py                      # 100 corridor-days, 2 workers (about an hour)
    nice -n 19 python bench/bench_portfolio.py --days 6 --steps 120 # a try: 2 peaks and 4 short I-24-like days
    python bench/bench_portfolio.py --refine threshold --refine top:10% --json

The members (``--days N``, default 100) are the 29 synthetic-bottleneck peaks 5100..6500 veh/h (the built-in,
720 steps) and generated I-24-like days: the calibrated 11/30 model of I-24 with its demand and downstream
density scaled and measurement noise (``tests/ccong_testkit/study_days.py``, the studies issue's generator:
fixtures, never observations, each marked synthetic). With N below 100 the members keep that share: round(0.29 N)
peaks spread over 5100..6500, the rest days. A day is calibrated, then analysed, as a study's day is
(``ccong.study.run.compute_day``); a peak is its built-in scenario's analysis. Each generated day is calibrated
once, first, on the same workers (its time printed on its own): both portfolios analyse the same calibrated
models, as a planner's screen and full run of one study would (``ccong study --refine``'s refined day takes
its screen's kept fit, ``ccong.study.fits``).

Two portfolios run on the same ``--workers`` processes, one after the other:

(a) screen, then refine: every member at ``fidelity: "screen"``, then the full MPC again on the members each
    ``--refine`` rule chooses (``ccong.study.refine.select_refined``, the rule of ``ccong study --refine``).
    The screen runs once; each rule's refinement after it, its time counted with the screen's.
(b) the full MPC on every member.

Printed: the wall and CPU time of each (CPU: the sum over members of their process's CPU seconds, with the C
compiler's the screen starts: the run begins with an empty cache of compiled window functions), how many
members each rule refined, the screen's actual error against (b) (largest and mean |screen - full| CC,
points), and whether any member's decision changed: the side of each CC threshold of the decision chart
(``ccong.figures.CC_THRESHOLD``) its reported CC is on, under (a) against under (b); also its quadrant
(delay threshold too). Every CC is a plan re-simulated on the exact model.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from datetime import date, timedelta
from pathlib import Path
from typing import Any

import numpy as np
from timing import cpu_seconds, fresh_compile_cache

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

PEAKS = [5100.0 + 50.0 * i for i in range(29)]
PEAK_SHARE = 29 / 100
#: the generated days: demand and downstream density scaled within what 11/30's model carries (2 % more
#: demand, or 10 % more downstream density, diverges within the hour: tests/ccong_testkit/study_days.py)
DEMAND_SCALE = (0.8, 1.0)
DOWNSTREAM_SCALE = (0.7, 1.0)


@dataclass(frozen=True)
class Member:
    label: str
    kind: str  # peak | day
    peak: float | None = None
    folder: str | None = None
    params: str | None = None  # the day's calibrated parameters (phase 0)


def members(n: int, steps: int | None, work: Path, seed: int) -> list[Member]:
    """round(0.29 n) peaks spread over 5100..6500 and n - that many generated days (see the module doc)."""
    from ccong_testkit.study_days import SyntheticDay, make_day

    n_peaks = len(PEAKS) if n >= 100 else min(len(PEAKS), round(PEAK_SHARE * n))
    picks = [PEAKS[i] for i in np.linspace(0, len(PEAKS) - 1, n_peaks).round().astype(int)] if n_peaks else []
    out = [Member(f"peak {p:g}", "peak", peak=p) for p in picks]
    from ccong.io.errors import DataFormatError

    rng = np.random.default_rng(seed)
    day = date(2023, 1, 2)
    while len(out) < n:
        spec = SyntheticDay(day.isoformat(), demand_scale=round(float(rng.uniform(*DEMAND_SCALE)), 3),
                            downstream_scale=round(float(rng.uniform(*DOWNSTREAM_SCALE)), 3), seed=len(out))
        try:
            folder = make_day(spec, work / "days", steps)
        except DataFormatError as e:  # the model broke down on this draw (zero speed): not a day, draw again
            print(f"  skipped a draw ({spec.folder_name}): {e}", file=sys.stderr)
            continue
        out.append(Member(f"{spec.date} (synthetic)", "day", folder=str(folder)))
        day += timedelta(days=3 if day.weekday() == 4 else 1)  # weekdays
    return out


def run_member(member: Member, fidelity: str, peak_steps: int, mpc: dict[str, Any]) -> dict[str, Any]:
    """One member at one fidelity in this worker process: its CC, delay, and wall and CPU seconds."""
    from ccong.analysis.options import AnalysisOptions

    options = AnalysisOptions(fidelity=fidelity, **mpc)  # type: ignore[arg-type]
    wall0, cpu0 = time.perf_counter(), cpu_seconds()
    if member.kind == "peak":
        from ccong.analysis.engine import run_analysis
        from ccong.builtin import builtin_scenario

        summary = run_analysis(builtin_scenario("synthetic-bottleneck", member.peak, peak_steps), options).summary
    else:
        from ccong.io.observed import load_observed
        from ccong.study.run import StudyOptions, compute_day

        assert member.folder is not None
        with tempfile.TemporaryDirectory(prefix="bench-portfolio-") as tmp:
            summary = compute_day(load_observed(Path(member.folder)), member.params, StudyOptions(analysis=options),
                                  Path(tmp)).result.summary
    return {"label": member.label, "date": member.label, "fidelity": fidelity,
            "controllable_congestion": float(summary["controllable_congestion"]),
            "delay_per_vehicle_min": float(summary["delay_per_vehicle_min"]),
            "congested": bool(summary.get("congested")), "flags": [],
            "screen_error_points": summary.get("screen_error_points"),
            "wall_s": time.perf_counter() - wall0, "cpu_s": cpu_seconds() - cpu0}


def calibrate_member(member: Member) -> tuple[Member, float, float]:
    """A generated day calibrated (the study's default calibration), its parameters saved beside it."""
    import dataclasses

    from ccong.calibration.fit import calibrate
    from ccong.io.observed import load_observed
    from ccong.io.params import save_params
    from ccong.study.run import StudyOptions

    assert member.folder is not None
    wall0, cpu0 = time.perf_counter(), cpu_seconds()
    fitted = calibrate(load_observed(Path(member.folder)), StudyOptions().calibration)
    path = Path(member.folder) / "params.json"
    save_params(fitted.params, path)
    return dataclasses.replace(member, params=str(path)), time.perf_counter() - wall0, cpu_seconds() - cpu0


def calibrate_all(portfolio: list[Member], workers: int) -> tuple[list[Member], float, float]:
    """Phase 0: every generated day calibrated once on ``workers`` processes; the members with their
    parameters, the wall and the CPU seconds."""
    t0 = time.perf_counter()
    days = [i for i, m in enumerate(portfolio) if m.kind == "day"]
    out, cpu = list(portfolio), 0.0
    with ProcessPoolExecutor(max_workers=workers) as pool:
        for i, (member, wall, c) in zip(days, pool.map(calibrate_member, [portfolio[i] for i in days]), strict=True):
            out[i], cpu = member, cpu + c
            print(f"  [calibrate] {member.label:26s} {wall:6.1f} s", file=sys.stderr, flush=True)
    return out, time.perf_counter() - t0, cpu


def run_all(chosen: list[Member], fidelity: str, workers: int, peak_steps: int, mpc: dict[str, Any],
            tag: str) -> tuple[list[dict[str, Any]], float]:
    """The members at one fidelity on ``workers`` processes: their rows (in ``chosen``'s order) and the wall."""
    t0 = time.perf_counter()
    rows: dict[int, dict[str, Any]] = {}
    if chosen:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = {pool.submit(run_member, m, fidelity, peak_steps, mpc): i for i, m in enumerate(chosen)}
            for fut in as_completed(futures):
                i = futures[fut]
                try:
                    rows[i] = fut.result()
                except Exception as e:  # noqa: BLE001 - a failed member is counted, not fatal
                    rows[i] = {"label": chosen[i].label, "date": chosen[i].label, "fidelity": fidelity,
                               "controllable_congestion": None, "congested": False, "flags": ["failed"],
                               "error": f"{type(e).__name__}: {e}", "wall_s": 0.0, "cpu_s": 0.0}
                r = rows[i]
                cc = "failed" if r["controllable_congestion"] is None else f"CC {100 * r['controllable_congestion']:6.2f} %"
                print(f"  [{tag} {len(rows)}/{len(chosen)}] {r['label']:26s} {cc}  {r['wall_s']:6.1f} s",
                      file=sys.stderr, flush=True)
    return [rows[i] for i in range(len(chosen))], time.perf_counter() - t0


def sides(cc: float | None, delay: float | None) -> dict[str, Any]:
    """A CC's decision on the chart: which side of each CC threshold, and the quadrant."""
    from ccong.figures import DELAY_THRESHOLD_MIN_PER_VEH
    from ccong.study.refine import CC_DECISION_THRESHOLDS

    if cc is None:
        return {"above": None, "quadrant": None}
    above = [cc >= t for t in CC_DECISION_THRESHOLDS]
    quadrant = ("no action needed" if (delay or 0.0) < DELAY_THRESHOLD_MIN_PER_VEH
                else "deploy ATM" if all(above) else "consider capacity")
    return {"above": above, "quadrant": quadrant}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    ap.add_argument("--days", type=int, default=100, help="corridor-days (default 100: the 29 peaks and 71 days)")
    ap.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    ap.add_argument("--refine", action="append", default=None,
                    help="a rule of ccong study --refine (repeatable; default threshold)")
    ap.add_argument("--steps", type=int, default=None, help="steps of each I-24-like day (default: the whole hour)")
    ap.add_argument("--peak-steps", type=int, default=720, help="steps of each peak (default 720)")
    ap.add_argument("--np", type=int, default=None, help="MPC prediction horizon (default: the engine's)")
    ap.add_argument("--nc", type=int, default=None, help="MPC control horizon (default: the engine's)")
    ap.add_argument("--seed", type=int, default=30, help="the generated days' seed")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--save", default=None, help="write every member's screened and full row to this JSON")
    ap.add_argument("--keep", default=None, help="keep the generated days and their parameters in this folder")
    args = ap.parse_args()
    from ccong.study.refine import parse_refine, screen_error_of, select_refined

    rules = [parse_refine(r, "--refine") for r in (args.refine or ["threshold"])]
    if args.days < 1 or args.workers < 1:
        raise SystemExit("--days and --workers must be at least 1")
    mpc = {k: v for k, v in (("np", args.np), ("nc", args.nc)) if v is not None}
    compile_cache = fresh_compile_cache(keep=False)
    with tempfile.TemporaryDirectory(prefix="bench-portfolio-") as tmp:
        scratch = args.keep or tmp
        portfolio = members(args.days, args.steps, Path(scratch), args.seed)
        print(f"{len(portfolio)} members: {sum(m.kind == 'peak' for m in portfolio)} peaks, "
              f"{sum(m.kind == 'day' for m in portfolio)} synthetic I-24-like days; {args.workers} workers; "
              f"compiled window functions in {compile_cache}", file=sys.stderr, flush=True)
        portfolio, calibration_wall, calibration_cpu = calibrate_all(portfolio, args.workers)
        screened, screen_wall = run_all(portfolio, "screen", args.workers, args.peak_steps, mpc, "screen")
        error_points = screen_error_of([{"summary": r} for r in screened])
        refinements = []
        for rule in rules:
            chosen = select_refined(screened, rule, error_points)
            full_rows, wall = run_all([portfolio[i] for i in chosen], "full", args.workers, args.peak_steps, mpc,
                                      f"refine {rule.text}")
            refinements.append((rule, chosen, dict(zip(chosen, full_rows, strict=True)), wall))
        full, full_wall = run_all(portfolio, "full", args.workers, args.peak_steps, mpc, "full")
    cpu = lambda rows: sum(r["cpu_s"] for r in rows)  # noqa: E731
    errors = [abs(s["controllable_congestion"] - f["controllable_congestion"]) * 100
              for s, f in zip(screened, full, strict=True)
              if s["controllable_congestion"] is not None and f["controllable_congestion"] is not None]
    out: dict[str, Any] = {
        "members": len(portfolio), "peaks": sum(m.kind == "peak" for m in portfolio),
        "synthetic_days": sum(m.kind == "day" for m in portfolio), "workers": args.workers,
        "day_steps": args.steps, "peak_steps": args.peak_steps, "mpc": mpc or "engine defaults",
        "cpus": os.cpu_count(), "load_before": os.getloadavg()[0],
        "calibration": {"days": sum(m.kind == "day" for m in portfolio), "wall_s": round(calibration_wall, 1),
                        "cpu_s": round(calibration_cpu, 1), "note": "once per generated day, shared by (a) and (b)"},
        "screen": {"wall_s": round(screen_wall, 1), "cpu_s": round(cpu(screened), 1),
                   "stated_error_points": error_points,
                   "actual_error_points": {"max": round(max(errors), 3) if errors else None,
                                           "mean": round(float(np.mean(errors)), 3) if errors else None}},
        "full": {"wall_s": round(full_wall, 1), "cpu_s": round(cpu(full), 1),
                 "failed": sum(1 for r in full if r["controllable_congestion"] is None)},
        "rules": [],
    }
    for rule, chosen, refined, wall in refinements:
        changed_side, changed_quadrant = [], []
        for i, (s, f) in enumerate(zip(screened, full, strict=True)):
            reported = refined.get(i, s)
            a = sides(reported["controllable_congestion"], reported.get("delay_per_vehicle_min"))
            b = sides(f["controllable_congestion"], f.get("delay_per_vehicle_min"))
            if a["above"] != b["above"]:
                changed_side.append({"member": s["label"], "screen_cc": s["controllable_congestion"],
                                     "full_cc": f["controllable_congestion"], "refined": i in refined})
            if a["quadrant"] != b["quadrant"]:
                changed_quadrant.append(s["label"])
        total_wall = screen_wall + wall
        total_cpu = cpu(screened) + cpu(list(refined.values()))
        out["rules"].append({
            "rule": rule.text, "description": rule.describe(error_points), "refined": len(chosen),
            "refined_members": [portfolio[i].label for i in chosen],
            "refine_wall_s": round(wall, 1), "refine_cpu_s": round(cpu(list(refined.values())), 1),
            "total_wall_s": round(total_wall, 1), "total_cpu_s": round(total_cpu, 1),
            "speedup_wall": round(full_wall / total_wall, 2) if total_wall > 0 else None,
            "speedup_cpu": round(cpu(full) / total_cpu, 2) if total_cpu > 0 else None,
            "decisions_changed": len(changed_side), "changed": changed_side,
            "quadrants_changed": len(changed_quadrant)})
    if args.save:
        Path(args.save).write_text(json.dumps([
            {"member": m.label, "folder": m.folder, "params": m.params, "screen": s, "full": f}
            for m, s, f in zip(portfolio, screened, full, strict=True)], indent=1, default=float))
    if args.json:
        print(json.dumps(out, default=float))
        return
    print(f"{out['members']} corridor-days ({out['peaks']} synthetic-bottleneck peaks, {out['synthetic_days']} "
          f"synthetic I-24-like days), {args.workers} workers, {os.cpu_count()} CPUs")
    print(f"    calibration (shared): wall {calibration_wall:8.1f} s  CPU {calibration_cpu:8.1f} s  "
          f"({out['calibration']['days']} generated days, once each)")
    print(f"(b) full MPC on all:     wall {out['full']['wall_s']:8.1f} s  CPU {out['full']['cpu_s']:8.1f} s")
    print(f"    screen of all:       wall {out['screen']['wall_s']:8.1f} s  CPU {out['screen']['cpu_s']:8.1f} s  "
          f"screen error vs full: max {out['screen']['actual_error_points']['max']} mean "
          f"{out['screen']['actual_error_points']['mean']} points (stated {error_points})")
    for r in out["rules"]:
        print(f"(a) screen + refine {r['rule']:12s} wall {r['total_wall_s']:8.1f} s  CPU {r['total_cpu_s']:8.1f} s  "
              f"refined {r['refined']}/{out['members']}  speed-up wall {r['speedup_wall']}x CPU {r['speedup_cpu']}x  "
              f"decisions changed {r['decisions_changed']} (quadrants {r['quadrants_changed']})")
        for c in r["changed"]:
            print(f"      changed: {c['member']} screen {100 * c['screen_cc']:.2f} % full {100 * c['full_cc']:.2f} %")


if __name__ == "__main__":
    main()
