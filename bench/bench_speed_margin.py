"""A stability margin in the calibration NLP against selection among the ensemble's members (issue 29, item 2).

    python bench/bench_speed_margin.py                         # I-24 11/30, K = 4, no margin and 5 km/h
    python bench/bench_speed_margin.py --k 2 --margins none,2,5 --no-mpc

For each margin (``CalibrationOptions.speed_margin_kmh``; "none": the variables' own 0.5 km/h bound):
``calibrate_ensemble`` (what ``ccong calibrate DAY --ensemble K [--speed-margin M]`` runs), then per fitted
member its errors, whether it meets the goals and passes the stability check (with METANET's floor, the
check the report carries), the lowest speed of its exact-model run, and the same +-2 % check on the paper's
METANET without the floor (how far the fit itself is from the edge the floor catches); then the MPC on the
kept members (``run_members``) for their CC. Prints one JSON line per margin and a table.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
I24 = REPO.parent / "shared" / "data" / "i24-westbound-2022-11-30"


def _member_checks(obs: Any, params: Any) -> dict[str, Any]:
    """The lowest exact-model speed of the fit and its stability without the speed floor."""
    from ccong.calibration.observed_model import simulate_observed
    from ccong.calibration.stability import stability
    from ccong.io.errors import DataFormatError

    traj = simulate_observed(obs, params)
    out: dict[str, Any] = {"min_speed_kmh": float(traj.v[1:].min())}
    try:
        report = stability(obs, params, speed_floor=False)
        out["diverged_without_floor"] = report["diverged"]
    except DataFormatError as e:  # the fit itself diverges without the floor
        out["diverged_without_floor"] = f"the fit itself ({e.problem})"
    return out


def bench(obs: Any, k: int, margin: float | None, holdout: float, workers: int, mpc: bool) -> dict[str, Any]:
    from ccong.analysis.ensemble_run import run_members
    from ccong.analysis.options import AnalysisOptions
    from ccong.calibration.ensemble import calibrate_ensemble, member_params
    from ccong.calibration.options import CalibrationOptions
    from ccong.io.params import CalibratedParams

    t0 = time.perf_counter()
    doc = calibrate_ensemble(obs, k, CalibrationOptions(speed_margin_kmh=margin), holdout=holdout, workers=workers)
    members = []
    for m in doc["members"]:
        row = {key: m.get(key) for key in ("member", "label", "tts_error", "mape_speed", "mape_density",
                                           "meets_goals", "stable", "kept", "wall_s", "error", "solver_status",
                                           "iterations")}
        row["diverged"] = (m.get("stability") or {}).get("diverged")
        if m["params"] is not None:
            row.update(_member_checks(obs, CalibratedParams.model_validate(m["params"])))
        members.append(row)
    out: dict[str, Any] = {"margin_kmh": margin, "k": k, "holdout": holdout, "fit_wall_s": round(time.perf_counter() - t0, 1),
                           "kept": doc["kept"], "members": members}
    kept = member_params(doc)
    if mpc and kept:
        res = run_members(obs, doc, kept, AnalysisOptions(), workers)
        cc = res["controllable_congestion_range"]
        out.update(cc_min=cc["min"], cc_median=cc["median"], cc_max=cc["max"],
                   cc_members={m["member"]: m["controllable_congestion"] for m in cc["members"]})
    print(json.dumps(out, default=float), flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--observed", default=str(I24), help="observed-fields directory (default: I-24 WB 11/30)")
    ap.add_argument("--k", type=int, default=4, help="ensemble members (default 4)")
    ap.add_argument("--margins", default="none,5", help="speed margins in km/h, comma-separated; none = no margin")
    ap.add_argument("--holdout", type=float, default=0.0, help="as ccong calibrate --holdout (default 0: one fit each)")
    ap.add_argument("--workers", type=int, default=1, help="processes for the members (default 1)")
    ap.add_argument("--no-mpc", action="store_true", help="skip the MPC on the kept members (no CC)")
    ap.add_argument("--json-out", default=None, help="also write the rows as JSON here")
    args = ap.parse_args()
    from ccong.io.observed import load_observed

    obs = load_observed(args.observed)
    margins = [None if m.strip() == "none" else float(m) for m in args.margins.split(",")]
    rows = [bench(obs, args.k, m, args.holdout, args.workers, not args.no_mpc) for m in margins]
    if args.json_out:
        Path(args.json_out).write_text(json.dumps(rows, indent=1, default=float))
    print("\n| margin km/h | member | TTS error | speed MAPE | density MAPE | goals | diverged (floor) | "
          "diverged (no floor) | lowest speed km/h | kept | CC % |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        for m in r["members"]:
            cc = (r.get("cc_members") or {}).get(m["member"])
            errs = [f"{100 * m[k]:.2f} %" if m.get(k) is not None else "-" for k in ("tts_error", "mape_speed",
                                                                                   "mape_density")]
            print(f"| {r['margin_kmh'] if r['margin_kmh'] is not None else 'none'} | {m['member']} | "
                  f"{' | '.join(errs)} | {'yes' if m['meets_goals'] else 'no'} | {m['diverged']} | "
                  f"{m.get('diverged_without_floor', '-')} | "
                  f"{m['min_speed_kmh']:.2f} | {'yes' if m['kept'] else 'no'} | "
                  f"{f'{100 * cc:.1f}' if cc is not None else '-'} |" if "min_speed_kmh" in m else
                  f"| {r['margin_kmh']} | {m['member']} | failed: {m.get('error')} |")


if __name__ == "__main__":
    main()
