"""Calibrate the I-24 westbound day of 2022-11-30 and print what the fit is worth: wall and CPU time, the
three errors in sample and out of sample (segment parameters fitted on the first two thirds, errors on the
last third with the ramp series re-estimated there), how much of the speed error the ramp series absorb
(the same fit with every ramp series held constant over the day), which parameters sit on their bounds,
and the identifiability of each parameter (the objective's change at +-2 %, or divergence).

    .venv/bin/python bench/bench_calibration.py [OBSERVED_DIR] [--out PARAMS.json] [--error-scale observed]
        [--ramp-block-steps 1] [--boundary-average 1] [--first-step auto] [--skip holdout,constant-ramps,ident]
        [--derivatives assembled|casadi|both] [--solver fast|baseline|both] [--bound NAME=LO:HI ...]

The paper reports a TTS error of 2.3 % on this day; metanet-calibration's published fit has speed 25.7 %,
density 27.9 % MAPE (its NLP's own states) and TTS 19 %; the goal is TTS <= 2.3 %, MAPE speed <= 20 %,
MAPE density <= 18 % on the exact model, in under 60 s.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from ccong.calibration.fit import (
    PARAM_NAMES,
    CalibrationOptions,
    calibrate,
    calibrate_with_holdout,
    fit_report,
    identifiability,
)
from ccong.calibration.options import CalibrationBounds, with_bounds
from ccong.io.observed import load_observed
from ccong.io.params import save_params

DEFAULT = Path(__file__).resolve().parents[2] / "shared" / "data" / "i24-westbound-2022-11-30"


def pct(x: float) -> str:
    return f"{100 * x:5.1f} %"


def compare(obs: Any, opts: CalibrationOptions, field: str, values: tuple[str, str], label: str) -> None:
    """The in-sample fit with ``opts.<field>`` set to each of ``values``, in this order, and the ratio of the
    first's wall and CPU time to the second's."""
    timing = {}
    for value in values:
        c0 = time.process_time()
        fit = calibrate(obs, replace(opts, **{field: value}))
        timing[value] = (fit.wall_s, time.process_time() - c0)
        print(f"{field} {value:9s}: wall {fit.wall_s:6.1f} s, CPU {timing[value][1]:6.1f} s, {fit.iterations} IPOPT "
              f"iterations ({fit.solver_status}), objective {fit.extra['objective']:.6g}; TTS error "
              f"{pct(fit.tts_error)}  MAPE speed {pct(fit.mape_speed)}  MAPE density {pct(fit.mape_density)}")
    first, second = (timing[v] for v in values)
    print(f"{label}: {first[0] / second[0]:.2f}x wall, {first[1] / second[1]:.2f}x CPU")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("observed", nargs="?", default=str(DEFAULT))
    ap.add_argument("--out", default=None, help="write the calibrated parameters here")
    ap.add_argument("--error-scale", choices=["observed", "max"], default=None)
    ap.add_argument("--ramp-block-steps", type=int, default=None)
    ap.add_argument("--boundary-average", type=int, default=None)
    ap.add_argument("--first-step", default=None)
    ap.add_argument("--weight-tts", type=float, default=None)
    ap.add_argument("--derivatives", choices=["assembled", "casadi", "both"], default="assembled",
                    help="the NLP's Jacobian and Hessian assembled from one step's (default) or CasADi's own (the "
                    "baseline); both: the in-sample fit with each, and the ratio, in this run")
    ap.add_argument("--solver", choices=["fast", "baseline", "both"], default="fast",
                    help="IPOPT's path (CalibrationOptions.solver): fast (the default: Gauss-Newton Hessian, monotone "
                    "barrier, outflow limit as speed bounds) or baseline (before); both: the in-sample fit with each, "
                    "baseline first, and the ratio, in this run")
    ap.add_argument("--skip", default="", help="comma list of: holdout, constant-ramps, ident")
    ap.add_argument("--bound", action="append", default=[], metavar="NAME=LO:HI",
                    help="a bound, as ccong calibrate --bound (e.g. v_free_kmh=90:120 split_ratio=0:0.3: D)")
    args = ap.parse_args()
    skip = set(args.skip.split(",")) - {""}
    obs = load_observed(args.observed)
    opts = CalibrationOptions(bounds=with_bounds(CalibrationBounds(), args.bound))
    if args.error_scale:
        opts.error_scale = args.error_scale
    if args.ramp_block_steps:
        opts.ramp_block_steps = args.ramp_block_steps
    if args.boundary_average:
        opts.boundary_moving_average = args.boundary_average
    if args.first_step not in (None, "auto"):
        opts.first_step = int(args.first_step)
    if args.weight_tts is not None:
        opts.weight_tts = args.weight_tts

    if args.derivatives == "both":
        compare(obs, opts, "derivatives", ("casadi", "assembled"), "assembled derivatives against CasADi's")
    else:
        opts.derivatives = args.derivatives
    if args.solver == "both":  # baseline first: fast keeps freed memory for the rest of the process
        compare(obs, opts, "solver", ("baseline", "fast"), "fast solver against the baseline")
    else:
        opts.solver = args.solver
    cpu0 = time.process_time()
    res = calibrate_with_holdout(obs, opts) if "holdout" not in skip else calibrate(obs, opts)
    cpu_fit = time.process_time() - cpu0
    s = res.summary()
    print(f"in sample   (steps {res.params.first_step + 1}..{obs.steps - 1}, exact model): TTS error {pct(res.tts_error)}"
          f"  MAPE speed {pct(res.mape_speed)}  MAPE density {pct(res.mape_density)}")
    print(f"            wall {res.wall_s:6.1f} s for the fit (CPU {cpu_fit:6.1f} s with the hold-out), IPOPT "
          f"{res.solver_status}, {res.iterations} iterations; NLP vs exact plant: max density drift "
          f"{res.extra['max_density_drift_veh_km_lane']:.3f} veh/km/lane")
    if "holdout_mape_speed" in s:
        print(f"out of sample (steps {int(s['holdout_first_step']) + 1}..{obs.steps - 1}, parameters of the first "
              f"two thirds, ramp series re-estimated): TTS error {pct(s['holdout_tts_error'])}  MAPE speed "
              f"{pct(s['holdout_mape_speed'])}  MAPE density {pct(s['holdout_mape_density'])}  "
              f"({s['holdout_wall_s']:.0f} s)")
        print(f"            the first two thirds' own fit: TTS error {pct(s['holdout_fit_tts_error'])}  MAPE speed "
              f"{pct(s['holdout_fit_mape_speed'])}  MAPE density {pct(s['holdout_fit_mape_density'])}")
    if "constant-ramps" not in skip:
        const = calibrate(obs, replace(opts, ramp_block_steps=obs.steps))
        print(f"ramp series held constant over the day: TTS error {pct(const.tts_error)}  MAPE speed "
              f"{pct(const.mape_speed)}  MAPE density {pct(const.mape_density)}: per-step ramp series absorb "
              f"{100 * (const.mape_speed - res.mape_speed):.1f} points of speed error")
    segs = res.params.segment_list(obs.n_segments)
    print("parameters (min / median / max over segments) and the segments on a bound:")
    for name in PARAM_NAMES:
        vals = np.array([getattr(x, name) for x in segs])
        on = res.extra["on_bounds"].get(name, [])
        print(f"  {name:20s} {vals.min():7.2f} {np.median(vals):7.2f} {vals.max():7.2f}   on bounds: {on}")
    for r in res.params.on_ramps:
        print(f"  on-ramp  segment {r.segment:2d}: mean inflow {np.mean(r.inflow_veh_h):7.1f} veh/h")
    for o in res.params.off_ramps:
        print(f"  off-ramp segment {o.segment:2d}: mean split  {np.mean(o.split_ratio):7.3f}")
    if "ident" not in skip:
        ident = identifiability(obs, res.params, opts)
        print(f"identifiability (objective {ident['objective']:.4g}; relative change at -2 % / +2 %, all segments "
              "at once; segments whose own +-2 % diverges):")
        for name, d in ident["parameters"].items():
            lo, hi = (f"{x:+.3f}" if x is not None else "diverges" for x in d["all"])
            print(f"  {name:20s} {lo:>9s} {hi:>9s}   diverging alone: {d['diverging_segments']}")
    report, _ = fit_report(obs, res.params)
    print("per-segment MAPE speed:", " ".join(f"{100 * x:.0f}" for x in report["segment_mape_speed"]))
    print("summary:", json.dumps({k: v for k, v in s.items() if not isinstance(v, dict)}))
    if args.out:
        save_params(res.params, args.out)
        print("wrote", args.out)


if __name__ == "__main__":
    main()
