"""``ccong simulate --observed DIR --params P.json``: the uncontrolled model of an observed day and its fit
report, without running the MPC (``--out`` writes the fields and the observed | model time-space figure)."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from ccong.cli.common import UsageError, write_outputs


def simulate_observed_day(args: argparse.Namespace) -> int:
    from ccong.analysis.engine import geometry_of, state_fields
    from ccong.analysis.result import AnalysisResult
    from ccong.calibration.fit import fit_report, scenario_from_fields
    from ccong.calibration.stability import stability_line
    from ccong.io.observed import load_observed
    from ccong.io.params import load_params

    if not args.params:
        raise UsageError("--observed needs --params PARAMS.json (from `ccong calibrate`, or a metanet-calibration "
                         "results folder)")
    if args.speed_limits:
        raise UsageError("--speed-limits is for a scenario; an observed day is simulated without control")
    started = time.perf_counter()
    obs = load_observed(args.observed)
    cp = load_params(args.params)
    report, traj = fit_report(obs, cp, params_source=str(args.params))
    scenario, observed = scenario_from_fields(obs, cp, params_source=str(args.params))
    summary: dict[str, Any] = {"scenario": scenario.name, "observed": str(args.observed), "params": str(args.params),
                               **report, "warnings": scenario.stability_warnings(),
                               "wall_s": time.perf_counter() - started}
    if args.out:
        fields = state_fields("uncontrolled", traj)
        fields.update({f"{k}_observed": v for k, v in observed.items()})
        res = AnalysisResult(summary=summary, windows=[], fields=fields,
                             geometry=geometry_of(scenario), observed=observed)
        write_outputs(res, Path(args.out), args.units)
    if args.json:
        print(json.dumps(summary, default=float))
    else:
        worst = max(range(len(report["segment_mape_speed"])), key=lambda i: report["segment_mape_speed"][i])
        print(f"{scenario.name}: TTS observed {report['tts_observed_veh_h']:.1f} veh-h, model "
              f"{report['tts_simulated_veh_h']:.1f} (error {report['tts_error']:.1%}); MAPE speed "
              f"{report['mape_speed']:.1%}, density {report['mape_density']:.1%}; worst speed fit segment {worst} "
              f"({report['segment_mape_speed'][worst]:.1%})")
        if "stability" in report:
            print(f"{scenario.name}: {stability_line(report['stability'])}")
    return 0
