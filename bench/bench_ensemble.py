"""The cost of a calibration ensemble (issue 29): K fits of one observed day and K MPCs, with 1 and 2 workers.

    python bench/bench_ensemble.py                                     # I-24 11/30, K = 8, hold-out 2/3
    python bench/bench_ensemble.py --k 2 --holdout 0 --workers 1,2     # a small run

For each worker count: ``calibrate_ensemble`` (what ``ccong calibrate DAY --ensemble K --workers N`` runs)
and then the MPC on the members (``run_members``, what ``ccong run --observed DAY --params-ensemble DIR
--workers N`` runs), each timed (wall seconds, and CPU seconds of this process and its workers). The MPC
runs on the kept members; ``--mpc-on all`` runs it on every fitted member (the cost of K MPCs whether or
not the members pass, e.g. while no member is kept). Prints one JSON line per stage and a table.
"""

from __future__ import annotations

import argparse
import json
import resource
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
I24 = REPO.parent / "shared" / "data" / "i24-westbound-2022-11-30"


def _cpu() -> float:
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def bench(obs: Any, k: int, workers: int, holdout: float, mpc_on: str) -> dict[str, Any]:
    from ccong.analysis.ensemble_run import run_members
    from ccong.analysis.options import AnalysisOptions
    from ccong.calibration.ensemble import calibrate_ensemble
    from ccong.io.params import CalibratedParams

    c0, t0 = _cpu(), time.perf_counter()
    doc = calibrate_ensemble(obs, k, holdout=holdout, workers=workers)
    fit_wall, fit_cpu = time.perf_counter() - t0, _cpu() - c0
    chosen = [m for m in doc["members"] if m["params"] is not None and (mpc_on == "all" or m["kept"])]
    params = {int(m["member"]): CalibratedParams.model_validate(m["params"]) for m in chosen}
    row: dict[str, Any] = {
        "workers": workers, "k": k, "holdout": holdout, "fit_wall_s": round(fit_wall, 1), "fit_cpu_s": round(fit_cpu, 1),
        "kept": doc["kept"], "members": [{key: m.get(key) for key in ("member", "label", "tts_error", "mape_speed",
                                                                       "mape_density", "stable", "kept", "wall_s")}
                                         | {"diverged": (m.get("stability") or {}).get("diverged")}
                                         for m in doc["members"]],
    }
    print(json.dumps({k2: v for k2, v in row.items() if k2 != "members"}), flush=True)
    if params:
        c0, t0 = _cpu(), time.perf_counter()
        out = run_members(obs, doc, params, AnalysisOptions(), workers)
        cc = out["controllable_congestion_range"]
        row.update(mpc_runs=len(params), mpc_wall_s=round(time.perf_counter() - t0, 1), mpc_cpu_s=round(_cpu() - c0, 1),
                   cc_min=cc["min"], cc_median=cc["median"], cc_max=cc["max"],
                   cc_members={m["member"]: m["controllable_congestion"] for m in cc["members"]})
    else:
        row.update(mpc_runs=0, mpc_wall_s=0.0, mpc_cpu_s=0.0)
    print(json.dumps({k2: v for k2, v in row.items() if k2 != "members"}), flush=True)
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--observed", default=str(I24), help="observed-fields directory (default: I-24 WB 11/30)")
    ap.add_argument("--k", type=int, default=8, help="ensemble members (default 8)")
    ap.add_argument("--workers", default="1,2", help="worker counts, comma-separated (default 1,2)")
    ap.add_argument("--holdout", type=float, default=2 / 3, help="as ccong calibrate --holdout (0: no hold-out)")
    ap.add_argument("--mpc-on", choices=["kept", "all"], default="kept", help="members the MPC runs on")
    ap.add_argument("--json-out", default=None, help="also write the rows as JSON here")
    args = ap.parse_args()
    from ccong.io.observed import load_observed

    obs = load_observed(args.observed)
    rows = [bench(obs, args.k, int(w), args.holdout, args.mpc_on) for w in args.workers.split(",")]
    if args.json_out:
        Path(args.json_out).write_text(json.dumps(rows, indent=1, default=float))
    print(f"\nensemble of {args.k} on {Path(args.observed).name}, hold-out {args.holdout:.2f}, MPC on {args.mpc_on}:")
    print("| workers | fits wall s | fits CPU s | kept | MPCs | MPCs wall s | MPCs CPU s | CC min / median / max % |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        cc = (f"{100 * r['cc_min']:.1f} / {100 * r['cc_median']:.1f} / {100 * r['cc_max']:.1f}"
              if r["mpc_runs"] else "-")
        print(f"| {r['workers']} | {r['fit_wall_s']} | {r['fit_cpu_s']} | {len(r['kept'])} of {r['k']} | {r['mpc_runs']} "
              f"| {r['mpc_wall_s']} | {r['mpc_cpu_s']} | {cc} |")
    base = rows[0]
    for r in rows[1:]:
        print(f"{r['workers']} workers against {base['workers']}: fits {base['fit_wall_s'] / r['fit_wall_s']:.2f}x, "
              + (f"MPCs {base['mpc_wall_s'] / r['mpc_wall_s']:.2f}x" if r["mpc_wall_s"] else "no MPC run"))


if __name__ == "__main__":
    main()
