"""Calibration of one observed day (paper, Case Study II) and the scenario it gives.

One NLP (CasADi + IPOPT) in three parts, :func:`build_nlp` -> :func:`solve_nlp` -> :func:`unpack`:
the states of the modelled segments at every step are decision variables, the METANET update
:func:`ccong.model.metanet.step` (the one source of the equations, smoothed ops) enters as equality
constraints, the first observed cell supplies the upstream flow and the last the downstream density
(optionally smoothed by a moving average), and a weighted least-squares error on speed and density
(relative to the observed values, or to their maxima) plus a TTS term is minimized. Per-segment (or
corridor-wide, ``shared_params``) tau, nu, kappa, rho_cr, v_free and alpha are fitted, with on-ramp
inflow and off-ramp split series only at cells that have a ramp (per step or piecewise constant over
``ramp_block_steps``); capacity and jam density are fixed. The fitted model is then re-simulated on the
exact plant (:func:`ccong.model.simulate.simulate`) from the observed first row for the reported errors.
:func:`calibrate_with_holdout` fits on the first part of the day and reports the errors on the rest.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ccong.calibration.nlp import (
    CalibrationNLP,
    VariableLayout,
    build_nlp,
    fundamental_diagram_start,
    parameters_on_bounds,
    ramp_start,
    unpack,
)
from ccong.calibration.observed_model import check_divergence, fit_errors, simulate_observed, warmup_rows
from ccong.calibration.options import CAPACITY, PARAM_NAMES, RHO_MAX, CalibrationBounds, CalibrationOptions
from ccong.calibration.report import fit_report
from ccong.calibration.solve import solve_nlp
from ccong.calibration.stability import stability
from ccong.io.errors import DataFormatError
from ccong.io.observed import ObservedFields
from ccong.io.observed_inputs import (
    moving_average,
    observed_boundaries,
    observed_day,
    observed_exogenous,
    observed_params,
    observed_rows,
    ramp_series,
)
from ccong.io.observed_scenario import scenario_from_fields, scenario_from_observed
from ccong.io.params import CalibratedParams
from ccong.model.simulate import Trajectory
from ccong.optimize.threads import one_blas_thread

__all__ = [
    "CAPACITY", "CalibrationBounds", "CalibrationNLP", "CalibrationOptions", "CalibrationResult",
    "PARAM_NAMES", "RHO_MAX", "VariableLayout", "build_nlp",
    "calibrate", "calibrate_with_holdout", "check_divergence", "fit_errors", "fit_report",
    "fundamental_diagram_start", "holdout_errors", "identifiability", "moving_average", "observed_boundaries",
    "observed_day", "observed_exogenous", "observed_params", "observed_rows", "parameters_on_bounds",
    "ramp_series", "ramp_start", "scenario_from_fields", "scenario_from_observed", "simulate_observed",
    "solve_nlp", "unpack", "warmup_rows",
]


@dataclass
class CalibrationResult:
    params: CalibratedParams
    tts_error: float  # |TTS_sim - TTS_obs| / TTS_obs on the exact plant
    mape_speed: float  # fraction
    mape_density: float  # fraction
    tts_observed_veh_h: float
    tts_simulated_veh_h: float
    wall_s: float
    solver_status: str
    iterations: int
    simulated: Trajectory
    extra: dict[str, Any] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        out = {
            "tts_error": self.tts_error,
            "mape_speed": self.mape_speed,
            "mape_density": self.mape_density,
            "tts_observed_veh_h": self.tts_observed_veh_h,
            "tts_simulated_veh_h": self.tts_simulated_veh_h,
            "wall_s": self.wall_s,
            "solver_status": self.solver_status,
            "iterations": self.iterations,
            "first_step": self.params.first_step,
        }
        out.update({k: v for k, v in self.extra.items()
                    if k.startswith("holdout_") or k in ("on_bounds", "solver", "barrier", "stability")})
        return out


def calibrate(obs: ObservedFields, options: CalibrationOptions | None = None) -> CalibrationResult:
    """Fit one day (see the module doc). ``obs`` holds boundary cells first and last."""
    opt = options or CalibrationOptions()
    one_blas_thread()  # as an analysis does (ccong.optimize.threads): a fit does not depend on the job before it
    t0 = time.perf_counter()
    full = obs
    first = warmup_rows(obs) if opt.first_step == "auto" else int(opt.first_step)
    obs = observed_rows(obs, first, obs.steps) if first else obs
    problem = build_nlp(obs, opt)
    xs, stats = solve_nlp(problem, opt)
    cp = unpack(obs, problem, xs, opt)
    try:
        traj = simulate_observed(obs, cp)
    except DataFormatError as e:  # the NLP's trajectory is not the exact model's: say so, not a traceback
        raise DataFormatError(obs.source or "observed fields", f"the fitted parameters diverge on the exact model "
                              f"({e.problem})", "calibrate with more stable bounds (e.g. a higher kappa lower bound "
                              "or --error-scale max) or a smoother ramp series (--ramp-block-steps 6)") from e
    errs = fit_errors(obs, traj, observed_params(obs, cp))
    # the NLP's own (smoothed) trajectory, to show how far the exact plant drifts from it
    rho_nlp, _, w_nlp = problem.layout.states(xs)
    tts_nlp = float(obs.step_s / 3600.0 * (np.sum(rho_nlp * obs.cell_km * obs.lanes[1:-1]) + np.sum(w_nlp)))
    drift = float(np.max(np.abs(traj.rho[1 : obs.steps] - rho_nlp)))
    wall = time.perf_counter() - t0
    status = str(stats.get("return_status", "unknown"))
    iters = int(stats.get("iter_count", -1))
    on_bounds = parameters_on_bounds(problem, cp) if opt.fixed_segments is None else {}
    cp.fit = {**errs, "tts_nlp_veh_h": tts_nlp, "max_density_drift_veh_km_lane": drift, "wall_s": wall,
              "solver_status": status, "iterations": iters, "objective": stats["objective"], "on_bounds": on_bounds,
              "solver": opt.solver, "barrier": stats.get("barrier", "")}
    cp.source = {"observed": obs.source, "cells": obs.cells, "steps": full.steps, "cell_km": obs.cell_km,
                 "step_s": obs.step_s}
    if first:  # the file's ramp series count from the observed file's row 0; the warm-up rows, which the
        # model does not run, get no ramp flow (a run that starts at row 0 anyway sees no exit drain a cell
        # the warm-up left nearly empty)
        for r in cp.on_ramps:
            r.inflow_veh_h = [0.0] * first + list(r.inflow_veh_h)  # type: ignore[arg-type]
        for o in cp.off_ramps:
            o.split_ratio = [0.0] * first + list(o.split_ratio)  # type: ignore[arg-type]
        cp.first_step = first
    stable = None
    if opt.stability_perturbation and opt.fixed_segments is None:  # a hold-out's fixed segments were checked
        stable = stability(full, cp, opt.stability_perturbation)
        cp.fit["stability"] = stable
    return CalibrationResult(
        params=cp, tts_error=errs["tts_error"], mape_speed=errs["mape_speed"], mape_density=errs["mape_density"],
        tts_observed_veh_h=errs["tts_observed_veh_h"], tts_simulated_veh_h=errs["tts_simulated_veh_h"],
        wall_s=wall, solver_status=status, iterations=iters, simulated=traj,
        extra={"objective": stats["objective"], "tts_nlp_veh_h": tts_nlp, "max_density_drift_veh_km_lane": drift,
               "on_bounds": on_bounds, "problem": problem, "x": xs, "solver": opt.solver,
               "barrier": stats.get("barrier", ""), **({"stability": stable} if stable is not None else {})},
    )


def identifiability(obs: ObservedFields, cp: CalibratedParams, options: CalibrationOptions | None = None,
                    rel: float = 0.02) -> dict[str, Any]:
    """How much the fit moves when each parameter is perturbed by -``rel`` and +``rel`` (each segment
    alone, and all segments together), on the exact model with the ramp series held: the relative change
    of the objective's speed/density part (as the NLP weighs it), None where the run diverges. A
    parameter whose perturbation leaves the objective flat is not identified by this day; one whose
    perturbation diverges sits on a stability edge."""
    opt = options or CalibrationOptions()
    n = obs.n_segments
    segs = cp.segment_list(n)
    # ``obs`` is the whole file (the runs start at ``cp.first_step``, whose ramp series count from row 0);
    # the errors are on the modelled rows
    day = observed_day(obs, cp)
    v_obs, k_obs = day.speed_kmh[1:, 1:-1], day.density_per_lane[1:, 1:-1]
    if opt.error_scale == "observed":
        v_scale: Any = np.maximum(v_obs, opt.speed_floor_kmh)
        k_scale: Any = np.maximum(k_obs, opt.density_floor_veh_km_lane)
    else:
        v_scale, k_scale = float(v_obs.max()), float(k_obs.max())

    def objective(candidate: CalibratedParams) -> tuple[float, dict[str, float]]:
        try:
            traj = simulate_observed(obs, candidate)
        except DataFormatError:
            return float("inf"), {}
        j = (opt.weight_speed * np.mean(((traj.v[1:] - v_obs) / v_scale) ** 2)
             + opt.weight_density * np.mean(((traj.rho[1:] - k_obs) / k_scale) ** 2))
        return float(j), fit_errors(day, traj, observed_params(day, candidate))

    base, base_errs = objective(cp)
    out: dict[str, Any] = {"objective": base, "relative_step": rel, "errors": base_errs, "parameters": {}}
    for name in PARAM_NAMES:
        rows: list[list[float | None]] = []
        for i in list(range(n)) + [-1]:  # -1: every segment at once
            moved: list[float | None] = []
            for sign in (-1.0, 1.0):
                new = [s.model_copy(update={name: getattr(s, name) * (1 + sign * rel)})
                       if i in (-1, j) else s for j, s in enumerate(segs)]
                j_new = objective(cp.model_copy(update={"segments": new}))[0]
                moved.append(j_new / base - 1.0 if np.isfinite(j_new) and base > 0 else None)  # None: diverges
            rows.append(moved)
        out["parameters"][name] = {"segments": rows[:-1], "all": rows[-1],
                                   "diverging_segments": [i for i, r in enumerate(rows[:-1]) if None in r]}
    return out


def holdout_errors(obs: ObservedFields, cp: CalibratedParams, first: int,
                   options: CalibrationOptions | None = None) -> dict[str, float]:
    """Errors on steps ``first``..T-1 with the segment parameters of ``cp`` held fixed.

    The ramp series are unobserved inputs, not parameters: they are re-estimated on that period by the
    same NLP with every segment parameter fixed; the model then runs from the observed row ``first``."""
    tail = observed_rows(obs, first, obs.steps)
    opt = replace(options or CalibrationOptions(), fixed_segments=cp.segment_list(obs.n_segments), first_step=0)
    res = calibrate(tail, opt)
    return {"holdout_tts_error": res.tts_error, "holdout_mape_speed": res.mape_speed,
            "holdout_mape_density": res.mape_density, "holdout_steps": float(tail.steps)}


def calibrate_with_holdout(obs: ObservedFields, options: CalibrationOptions | None = None,
                           fit_fraction: float = 2 / 3) -> CalibrationResult:
    """Fit the whole day (the parameters written) and, out of sample, fit the segment parameters on the
    first ``fit_fraction`` of the steps and report the errors on the rest (:func:`holdout_errors`)."""
    opt = options or CalibrationOptions()
    res = calibrate(obs, opt)
    t0 = time.perf_counter()
    split = int(round(fit_fraction * obs.steps))
    # the parameters written are the whole day's: only their stability is checked
    head = calibrate(observed_rows(obs, 0, split), replace(opt, stability_perturbation=None))
    hold = holdout_errors(obs, head.params, split - 1, opt)
    hold.update({"holdout_first_step": float(split - 1), "holdout_fit_tts_error": head.tts_error,
                 "holdout_fit_mape_speed": head.mape_speed, "holdout_fit_mape_density": head.mape_density,
                 "holdout_wall_s": time.perf_counter() - t0})
    res.extra.update(hold)
    assert res.params.fit is not None
    res.params.fit.update(hold)
    return res
