"""The paper's four operational-constraint sweeps on I-24 westbound 2022-11-30, on our calibration.

    python bench/bench_i24_sensitivity.py [--workers 2] [--sweeps hold,min-speed,temporal,spatial]
        [--out docs/results]

As the paper's section "Operational Constraints on Controllable Congestion" runs them: the hold H from
10 s to 10 min with Np = 2H and Nc = H; the minimum limit U_min from 0 to 90 km/h; the temporal bound
S_temp with S_spat = 25 km/h; the spatial bound S_spat with S_temp = 25 km/h. Each value is one
``run_analysis`` of the observed day (``examples/i24-2022-11-30-params.json``) through ``sweeps`` (the
same jobs as ``ccong sensitivity``). Writes ``i24-sensitivity-<sweep>.csv`` per sweep and
``i24-sensitivity.md`` (the tables beside the paper's statements), and prints the rows as they finish.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
I24 = ROOT.parent / "shared" / "data" / "i24-westbound-2022-11-30"
I24_PARAMS = ROOT / "examples" / "i24-2022-11-30-params.json"

#: sweep -> (ccong.analysis.sweeps.CONSTRAINTS key, values, unit); holds in steps of 10 s
SWEEPS: dict[str, tuple[str, list[float], str]] = {
    "hold": ("hold", [1, 6, 12, 30], "steps of 10 s"),
    "min-speed": ("min-speed", [0, 30, 50, 70, 90], "km/h"),
    "temporal": ("temporal", [10, 5, 1.5], "km/h per step (S_spat = 25)"),
    "spatial": ("spatial", [10, 5, 1.5], "km/h between segments (S_temp = 25)"),
}
#: the paper's grids are finer (hold 10 s to 10 min, U_min every 10 km/h); these values bracket each of its
#: statements below (10 s / 1 min / 2 min / 5 min holds, U_min 0-50 and 90, bounds 10 to 1.5) in what one
#: run on the 2-core machine can afford (a constrained I-24 run takes minutes, binding-set formulation)

#: the paper's statements on 11/30 (section "Operational Constraints on Controllable Congestion")
PAPER = {
    "unconstrained": "49.9 %",
    "hold": "up to about 1 min keeps more than 46 %; a 2 min hold is below 31 %",
    "min-speed": "U_min 0 to 50 costs under 1 point; 90 still keeps 47.0 %",
    "temporal": "10 to 1.5 km/h per step costs 2.6 points",
    "spatial": "10 to 1.5 km/h costs 19.6 points",
}


def main(argv: list[str] | None = None) -> int:
    from ccong.analysis import sweeps
    from ccong.analysis.options import AnalysisOptions
    from ccong.calibration.fit import scenario_from_observed

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--sweeps", default=",".join(SWEEPS))
    ap.add_argument("--out", default=str(ROOT / "docs" / "results"))
    args = ap.parse_args(argv)
    scenario, _ = scenario_from_observed(I24, I24_PARAMS)
    base = AnalysisOptions()
    names = [n for n in args.sweeps.split(",") if n]
    jobs = [sweeps.job(scenario, base, value=None) | {"labels": {"sweep": "unconstrained", "value": None}}]
    for name in names:
        key, values, _ = SWEEPS[name]
        field = sweeps.CONSTRAINTS[key]
        for value in values:
            options = sweeps.constraint_options(base, field, value, fixed_spatial_kmh=25.0, fixed_temporal_kmh=25.0)
            jobs.append(sweeps.job(scenario, options) | {"labels": {"sweep": name, "value": value}})
    t0 = time.perf_counter()
    rows: list[dict[str, Any]] = []

    def progress(done: int, total: int, elapsed: float) -> None:
        print(f"{done}/{total} analyses, {elapsed:.0f} s", file=sys.stderr, flush=True)

    for row in sweeps.run_jobs(jobs, args.workers, progress):
        rows.append(row)
        print(json.dumps({k: (round(v, 4) if isinstance(v, float) else v) for k, v in row.items()}), flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    base_row = next(r for r in rows if r["sweep"] == "unconstrained")
    text = ["# Operational constraints on I-24 westbound 2022-11-30 (our calibration)\n",
            f"`python bench/bench_i24_sensitivity.py --workers {args.workers}` ({time.strftime('%Y-%m-%d')}, "
            f"this 2-core machine, {time.perf_counter() - t0:.0f} s in all). Parameters: "
            f"`examples/i24-2022-11-30-params.json`; Np 40, Nc 5 unless a hold sets Np = 2H, Nc = H.\n",
            f"Unconstrained: CC **{100 * base_row['controllable_congestion']:.1f} %** "
            f"(paper: {PAPER['unconstrained']}), uncontrolled delay {base_row['uncontrolled_delay_veh_h']:.1f} veh-h.\n"]
    for name in names:
        part = sorted((r for r in rows if r["sweep"] == name), key=lambda r: r["value"])
        with open(out / f"i24-sensitivity-{name}.csv", "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(part[0].keys()))
            w.writeheader()
            w.writerows(part)
        unit = SWEEPS[name][2]
        text.append(f"## {name} ({unit})\n\nPaper: {PAPER[name]}.\n")
        text.append("| value | CC % | controlled delay veh-h | failed windows | wall s |\n|---|---|---|---|---|")
        for r in part:
            text.append(f"| {r['value']:g} | {100 * r['controllable_congestion']:.1f} | "
                        f"{r['controlled_delay_veh_h']:.1f} | {r['windows_failed']} | {r['wall_s']:.0f} |")
        text.append("")
    (out / "i24-sensitivity.md").write_text("\n".join(text) + "\n")
    print("\n".join(text))
    return 0


if __name__ == "__main__":
    sys.exit(main())
