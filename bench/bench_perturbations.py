"""How many single-parameter perturbations of a fit make the exact model diverge (issue 29).

    python bench/bench_perturbations.py                       # the shipped I-24 11/30 fit, +-2 %
    python bench/bench_perturbations.py --params P.json --observed DAY --amount 0.05 --json

Each fitted parameter of each segment (tau_s, nu_km2_h, kappa_veh_km_lane, rho_cr_veh_km_lane, v_free_kmh,
alpha: 14 x 6 on I-24) is moved by +amount and by -amount, one at a time, the ramp series held, and the
day re-simulated as `ccong simulate --observed` does (``fit_report``). A run counts as diverged when it
stops with "the model diverges" (a density outside [0, rho_max] or not finite); a perturbation the
parameter file refuses before simulating (v_free above the CFL speed L/delta) is counted apart. Prints
the counts, the worst perturbation (the earliest divergence) and, with --json, every row.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from ccong.calibration.options import PARAM_NAMES

ROOT = Path(__file__).resolve().parents[1]
I24 = ROOT.parent / "shared" / "data" / "i24-westbound-2022-11-30"
I24_PARAMS = ROOT / "examples" / "i24-2022-11-30-params.json"
#: the segment parameters a fit estimates
PARAMS = PARAM_NAMES


def perturbation_rows(observed: Path, params: Path, amount: float) -> list[dict[str, Any]]:
    """One row per (segment, parameter, sign): the outcome (finite / diverged / refused) and the message."""
    from ccong.calibration.observed_model import fit_report
    from ccong.io.errors import DataFormatError
    from ccong.io.observed import load_observed
    from ccong.io.params import load_params

    obs = load_observed(observed)
    cp = load_params(params)
    n = obs.n_segments
    base = cp.segment_list(n)
    rows: list[dict[str, Any]] = []
    for i in range(n):
        for name in PARAMS:
            for sign in (1, -1):
                segs = list(base)
                value = getattr(segs[i], name) * (1.0 + sign * amount)
                segs[i] = segs[i].model_copy(update={name: value})
                row: dict[str, Any] = {"segment": i, "parameter": name, "change": sign * amount}
                try:
                    report, traj = fit_report(obs, cp.model_copy(update={"segments": segs}))
                    row.update(outcome="finite", mape_speed=report["mape_speed"], tts_error=report["tts_error"],
                               v_min_kmh=float(traj.v[1:].min()))
                except DataFormatError as e:
                    diverged = "diverges" in e.problem
                    row.update(outcome="diverged" if diverged else "refused", message=e.problem)
                rows.append(row)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--observed", type=Path, default=I24, help="the observed day (default: I-24 11/30)")
    ap.add_argument("--params", type=Path, default=I24_PARAMS, help="the fit (default: the shipped example)")
    ap.add_argument("--amount", type=float, default=0.02, help="relative change of each parameter (0.02 = 2 %%)")
    ap.add_argument("--json", action="store_true", help="print every row as JSON too")
    args = ap.parse_args()
    t0 = time.perf_counter()
    rows = perturbation_rows(args.observed, args.params, args.amount)
    counts = {k: sum(r["outcome"] == k for r in rows) for k in ("finite", "diverged", "refused")}
    print(f"{args.params.name}: {len(rows)} perturbations of +-{100 * args.amount:g} %: {counts['diverged']} "
          f"diverged, {counts['finite']} finite, {counts['refused']} refused by the parameter checks "
          f"({time.perf_counter() - t0:.1f} s)")
    diverged = [r for r in rows if r["outcome"] == "diverged"]
    by_param = {name: sum(r["parameter"] == name for r in diverged) for name in PARAMS}
    print("diverged by parameter:", json.dumps(by_param))
    finite = [r for r in rows if r["outcome"] == "finite"]
    if finite:
        print(f"finite runs: lowest simulated speed {min(r['v_min_kmh'] for r in finite):.2f} km/h, speed MAPE "
              f"{100 * min(r['mape_speed'] for r in finite):.2f}-{100 * max(r['mape_speed'] for r in finite):.2f} %")
    for r in diverged[:3]:
        print(f"  e.g. segment {r['segment']} {r['parameter']} {100 * r['change']:+g} %: {r['message']}")
    if args.json:
        print(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
