"""Controllable congestion as a range (issue 29): the MPC of an observed day run on every kept member of a
calibration ensemble (:mod:`ccong.calibration.ensemble`), the range of the members' CC, and which fitted
parameters move it most across the members (what a measurement would have to pin down to narrow it).

The members' analyses are independent and run in a process pool (``ccong.analysis.sweeps.run_jobs``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from ccong.analysis.options import AnalysisOptions
from ccong.calibration.options import PARAM_NAMES
from ccong.io.observed import ObservedFields
from ccong.io.params import CalibratedParams

#: the member row's keys copied from its fit (the ensemble's row) beside the MPC's
FIT_KEYS = ("label", "tts_error", "mape_speed", "mape_density", "holdout_tts_error", "holdout_mape_speed",
            "holdout_mape_density")
#: how many (segment, parameter) pairs the spread report lists
TOP_DRIVERS = 10


def run_members(obs: ObservedFields, doc: dict[str, Any], params: dict[int, CalibratedParams],
                options: AnalysisOptions, workers: int = 1,
                progress: Callable[[int, int, float], None] | None = None) -> dict[str, Any]:
    """The MPC on each member of ``params`` (the kept ones of the ensemble ``doc``), in ``workers``
    processes: ``controllable_congestion_range`` {min, median, max, width, members}, ``spread_drivers``
    and every member's row of the ensemble (``members``, with the MPC's columns for those run)."""
    from ccong.analysis.sweeps import job, run_jobs
    from ccong.io.observed_scenario import scenario_from_fields

    if not params:
        raise ValueError(f"the ensemble kept no member (of {doc.get('members_tried', '?')} fitted: none met the error "
                         "goals and passed the stability check); no range can be given. Fix: widen the ensemble "
                         "(--ensemble K with a larger K) or look at the members' rows in ensemble.json")
    started = time.perf_counter()
    jobs = []
    for member, cp in sorted(params.items()):
        scenario, _ = scenario_from_fields(obs, cp, params_source=f"ensemble member {member}")
        jobs.append(job(scenario, options, member=member))
    results = {int(r["member"]): r for r in run_jobs(jobs, workers, progress)}
    fit_rows = {int(m["member"]): m for m in doc.get("members", [])}
    members = []
    for member in sorted(results):
        fit = fit_rows.get(member, {})
        members.append({"member": member, **{k: fit.get(k) for k in FIT_KEYS},
                        "stability_diverged": (fit.get("stability") or {}).get("diverged"),
                        **{k: v for k, v in results[member].items() if k != "member"}})
    all_rows = []
    for m in doc.get("members", []):
        row = {k: v for k, v in m.items() if k != "params"}
        if int(m["member"]) in results:
            row["controllable_congestion"] = results[int(m["member"])]["controllable_congestion"]
        all_rows.append(row)
    return {
        "scenario": str(obs.meta.get("name") or obs.source or "observed day"),
        "observed": obs.source,
        "ensemble": {k: doc.get(k) for k in ("members_tried", "complete", "kept", "goals", "stability_perturbation",
                                             "holdout")},
        "controllable_congestion_range": cc_range(members),
        "spread_drivers": spread_drivers(params, {m["member"]: m["controllable_congestion"] for m in members},
                                         obs.n_segments),
        "members": all_rows,
        "workers": workers,
        "wall_s": time.perf_counter() - started,
    }


def cc_range(members: list[dict[str, Any]]) -> dict[str, Any]:
    """{min, median, max, width, members} of the members' ``controllable_congestion`` (one or more)."""
    cc = np.array([m["controllable_congestion"] for m in members], dtype=float)
    return {"min": float(cc.min()), "median": float(np.median(cc)), "max": float(cc.max()),
            "width": float(cc.max() - cc.min()), "members": members}


def _features(cp: CalibratedParams, n: int) -> dict[tuple[int, str], float]:
    """Each segment parameter of a member, and each ramp series' mean."""
    out = {(i, name): float(getattr(s, name)) for i, s in enumerate(cp.segment_list(n)) for name in PARAM_NAMES}
    for r in cp.on_ramps:
        out[(r.segment, "on_ramp_inflow_mean")] = float(np.mean(r.inflow_veh_h))
    for o in cp.off_ramps:
        out[(o.segment, "off_ramp_split_mean")] = float(np.mean(o.split_ratio))
    return out


def critical_r(members: int, alpha: float = 0.05) -> float | None:
    """The |r| above which a correlation over ``members`` points is significant at ``alpha`` (two-sided)."""
    if members < 4:
        return None
    from scipy.stats import t

    q = float(t.ppf(1 - alpha / 2, members - 2))
    return q / math.sqrt(members - 2 + q * q)


def spread_drivers(params: dict[int, CalibratedParams], cc: dict[int, float], n: int) -> dict[str, Any]:
    """Which fitted quantities move CC most across the members: per segment parameter (and ramp series
    mean) the Pearson correlation r with CC over the members, the quantity's range over them, and the CC
    change the least-squares line puts across that range (``cc_points_across_range``, percentage points); the :data:`TOP_DRIVERS` largest |r| with a spread,
    and per parameter the segment with the largest |r|. A correlation over a handful of members is a hint
    of where to measure, not an estimate: ``critical_r`` is the |r| a correlation must pass to be
    significant at 5 % (``significant``)."""
    members = sorted(cc)
    if len(members) < 3:
        return {"members": len(members), "method": "pearson correlation over the kept members",
                "note": "fewer than 3 kept members: no correlation can be given", "top": [], "by_parameter": {}}
    y = np.array([cc[m] for m in members], dtype=float)
    features = [_features(params[m], n) for m in members]
    keys = sorted(set.intersection(*(set(f) for f in features)))
    r_crit = critical_r(len(members))
    rows: list[dict[str, Any]] = []
    for key in keys:
        x = np.array([f[key] for f in features], dtype=float)
        mean = float(np.mean(x))
        spread = float(x.max() - x.min())
        if spread <= 1e-9 * max(abs(mean), 1.0) or np.ptp(y) <= 0:
            continue  # the same in every member: it cannot explain the spread
        r = float(np.corrcoef(x, y)[0, 1])
        slope = float(np.polyfit(x, y, 1)[0])  # CC (fraction) per unit of the quantity
        rows.append({"segment": key[0], "parameter": key[1], "r": r, "min": float(x.min()), "max": float(x.max()),
                     "relative_spread": spread / abs(mean) if mean else None,
                     "cc_points_across_range": 100.0 * slope * spread,
                     "significant": None if r_crit is None else abs(r) > r_crit})
    rows.sort(key=lambda row: -abs(row["r"]))
    by_parameter: dict[str, Any] = {}
    for row in rows:
        by_parameter.setdefault(str(row["parameter"]), {"segment": row["segment"], "r": row["r"]})
    return {"members": len(members), "method": "pearson correlation over the kept members", "critical_r": r_crit,
            "top": rows[:TOP_DRIVERS], "by_parameter": by_parameter}


def range_line(out: dict[str, Any]) -> str:
    r = out["controllable_congestion_range"]
    return (f"{out.get('scenario')}: controllable congestion {100 * r['min']:.1f} - {100 * r['max']:.1f} % "
            f"(median {100 * r['median']:.1f} %, width {100 * r['width']:.1f} points) over {len(r['members'])} kept "
            f"members of {out['ensemble']['members_tried']}")
