"""Controllable congestion, CO2 and fuel by intervention set (VSL, RM, VSL+RM), with and without a maximum
ramp queue, and the delay-optimal plan's emissions beside the CO2-optimal plan's.

    python bench/bench_interventions.py [--workers 2] [--out docs/results/interventions.md]
        [--scenarios merge,i24] [--steps N]

Each MPC runs once, as its own analysis with ``candidate_plans = "none"``; every row then reports what
``ccong run`` reports for that intervention set and measure (``candidate_plans = "auto"``): the best
re-simulated plan among ``candidate_plans.candidate_specs`` of its options (each single intervention of a
set, the delay-optimal plan of an emission objective), beside that analysis's own MPC. Prints the rows,
the wall time of a VSL+RM run beside a VSL run on the same scenario, and writes the markdown table. I-24 11/30's ramps get a capacity of 3000 veh/h: a capacity above its
calibrated ramp inflows keeps the uncontrolled run identical to the fixed-inflow one, so every row shares
one baseline (docs/engine.md, "Ramp metering").
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
I24 = ROOT.parent / "shared" / "data" / "i24-westbound-2022-11-30"
I24_PARAMS = ROOT / "examples" / "i24-2022-11-30-params.json"
I24_RAMP_CAPACITY_VEH_H = 3000.0
MERGE_MAX_QUEUE_VEH = 60.0  # synthetic-merge's ramp storage (builtin.MERGE_RAMP_STORAGE_VEH)
I24_MAX_QUEUE_VEH = 30.0


def scenarios(names: list[str], steps: int | None) -> dict[str, tuple[Any, float]]:
    from ccong.builtin import MERGE_RAMP_STORAGE_VEH, synthetic_merge

    out: dict[str, tuple[Any, float]] = {}
    if "merge" in names:
        out["synthetic-merge"] = (synthetic_merge(1200.0, steps or 720), MERGE_RAMP_STORAGE_VEH)
    if "i24" in names:
        from ccong.calibration.fit import scenario_from_observed

        s, _ = scenario_from_observed(I24, I24_PARAMS)
        out["I-24 11/30"] = (s.with_ramp_capacity(I24_RAMP_CAPACITY_VEH_H), I24_MAX_QUEUE_VEH)
    return out


def jobs(names: list[str], steps: int | None) -> list[dict[str, Any]]:
    from ccong.analysis import sweeps
    from ccong.analysis.options import AnalysisOptions, RampMeteringOptions

    out = []
    for label, (scenario, queue) in scenarios(names, steps).items():
        runs = [("vsl", None, "tts"), ("rm", None, "tts"), ("vsl,rm", None, "tts"), ("rm", queue, "tts"),
                ("vsl,rm", queue, "tts"), ("vsl", None, "co2"), ("rm", None, "co2"), ("vsl,rm", None, "co2")]
        for interventions, max_queue, measure in runs:
            options = AnalysisOptions(interventions=interventions.split(","), measure=measure, candidate_plans="none",
                                      ramp_metering=RampMeteringOptions(max_queue_veh=max_queue))
            out.append(sweeps.job(scenario, options, max_queue_veh=max_queue)
                       | {"label": label, "set": interventions, "measure_optimised": measure})
    return out


def run(job: dict[str, Any]) -> dict[str, Any]:
    from ccong.analysis.engine import run_analysis
    from ccong.analysis.options import AnalysisOptions
    from ccong.scenario import Scenario

    t0, cpu0 = time.perf_counter(), time.process_time()
    summary = run_analysis(Scenario.model_validate(job["scenario"]), AnalysisOptions.model_validate(job["options"])).summary
    m = summary["measures"]
    return {"scenario": job["label"], "interventions": job["set"], "max_queue_veh": job["labels"]["max_queue_veh"],
            "objective": job["measure_optimised"], "cc": summary["controllable_congestion"],
            "controllable_co2": summary["controllable_co2"], "controllable_fuel": summary["controllable_fuel"],
            "delay_uc": summary["uncontrolled_delay_veh_h"], "delay_c": summary["controlled_delay_veh_h"],
            "co2_uc": m["co2"]["uncontrolled"], "co2_c": m["co2"]["controlled"], "fuel_c": m["fuel"]["controlled"],
            "shares": {k: v["controllable"] for k, v in m.items()},
            "windows_failed": summary["windows_failed"], "wall_s": time.perf_counter() - t0,
            "cpu_s": time.process_time() - cpu0}


def reported(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Each run's row as ``ccong run`` reports it with ``candidate_plans = "auto"``: the best plan by the
    objective among the runs ``candidate_specs`` names for its options (a run without rm ignores the queue
    limit). Adds ``own_cc``/``own_objective_share`` (the run's own MPC) and ``plan_from``."""
    from ccong.analysis.candidate_plans import candidate_specs
    from ccong.analysis.options import AnalysisOptions, RampMeteringOptions

    def find(scenario: str, interventions: tuple[str, ...], measure: str, queue: Any) -> dict[str, Any]:
        q = queue if "rm" in interventions else None
        return next(r for r in rows if r["scenario"] == scenario and r["interventions"] == ",".join(interventions)
                    and r["objective"] == measure and (r["max_queue_veh"] if "rm" in interventions else None) == q)

    out = []
    for r in rows:
        options = AnalysisOptions(interventions=r["interventions"].split(","), measure=r["objective"],
                                  ramp_metering=RampMeteringOptions(max_queue_veh=r["max_queue_veh"]))
        pool = [(spec, find(r["scenario"], spec.interventions, spec.measure, r["max_queue_veh"]))
                for spec in candidate_specs(options)]
        spec, best = max(pool, key=lambda pair: pair[1]["shares"][r["objective"]])  # max keeps the first tie
        wall, cpu = sum(c["wall_s"] for _, c in pool), sum(c["cpu_s"] for _, c in pool)
        out.append(best | {"interventions": r["interventions"], "max_queue_veh": r["max_queue_veh"],
                           "objective": r["objective"], "own_cc": r["cc"],
                           "own_objective_share": r["shares"][r["objective"]], "plan_from": spec.label,
                           "windows_failed": best["windows_failed"], "wall_s": wall, "cpu_s": cpu})
    return out


def table(rows: list[dict[str, Any]]) -> str:
    head = ("| scenario | interventions | max ramp queue (veh) | optimised | CC % | controllable CO2 % | "
            "controllable fuel % | delay veh-h (none -> plan) | CO2 kg (none -> plan) | plan from | "
            "own MPC: CC % / objective % | failed windows | wall s | CPU s |")
    lines = [head, "|" + "---|" * 14]
    for r in rows:
        q = "-" if r["max_queue_veh"] is None else f"{r['max_queue_veh']:g}"
        lines.append(
            f"| {r['scenario']} | {r['interventions']} | {q} | {r['objective']} | {100 * r['cc']:.1f} | "
            f"{100 * r['controllable_co2']:.1f} | {100 * r['controllable_fuel']:.1f} | "
            f"{r['delay_uc']:.1f} -> {r['delay_c']:.1f} | {r['co2_uc']:.0f} -> {r['co2_c']:.0f} | "
            f"{r['plan_from']} | {100 * r['own_cc']:.1f} / {100 * r['own_objective_share']:.1f} | "
            f"{r['windows_failed']} | {r['wall_s']:.0f} | {r['cpu_s']:.0f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--scenarios", default="merge,i24")
    ap.add_argument("--steps", type=int, default=None, help="truncate synthetic-merge (default 720)")
    ap.add_argument("--out", default=str(ROOT / "docs" / "results" / "interventions.md"))
    args = ap.parse_args(argv)
    from concurrent.futures import ProcessPoolExecutor

    todo = jobs(args.scenarios.split(","), args.steps)
    t0 = time.perf_counter()
    runs = []
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        for r in pool.map(run, todo):
            runs.append(r)
            print(json.dumps({k: (round(v, 4) if isinstance(v, float) else v) for k, v in r.items()}), flush=True)
    wall = {(r["scenario"], r["interventions"]): r["wall_s"] for r in runs
            if r["objective"] == "tts" and r["max_queue_veh"] is None}
    rows = reported(runs)
    print(table(rows))
    for label in dict.fromkeys(r["scenario"] for r in rows):  # one MPC each, not the candidates' sum
        vsl, both, rm = (wall[(label, k)] for k in ("vsl", "vsl,rm", "rm"))
        print(f"{label}: wall of one MPC: VSL {vsl:.1f} s, VSL+RM {both:.1f} s ({both / vsl:.2f}x), RM {rm:.1f} s")
    Path(args.out).write_text(
        "# Controllable congestion and emissions by intervention\n\n"
        f"`python bench/bench_interventions.py` ({time.strftime('%Y-%m-%d')}, this 2-core machine, "
        f"{args.workers} workers, {time.perf_counter() - t0:.0f} s in all).\n\n" + table(rows) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
