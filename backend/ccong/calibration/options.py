"""Bounds, weights and levers of the calibration NLP (``ccong calibrate``'s options)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal

from ccong.scenario import SegmentParams

PARAM_NAMES = ("tau_s", "nu_km2_h", "kappa_veh_km_lane", "rho_cr_veh_km_lane", "v_free_kmh", "alpha")
RHO_MAX = 180.0
CAPACITY = 2400.0


@dataclass
class CalibrationBounds:
    """Bounds of the fitted parameters (per segment) and ramp series."""

    #: 20 s keeps delta / tau <= 1/2 (METANET's usual values are 18-20 s). At 10 s (= the step) the speed
    #: update keeps nothing of its last value: an MPC window of 11/30 whose jagged limits met a near-empty
    #: corridor swung speeds between 0 and 133 km/h from one step to the next until a cell emptied; at 15 s
    #: U_min = 70 km/h left 8 of 71 windows without a converged plan; at 20 s none
    tau_s: tuple[float, float] = (20.0, 60.0)
    nu_km2_h: tuple[float, float] = (5.0, 60.0)
    kappa_veh_km_lane: tuple[float, float] = (5.0, 60.0)
    rho_cr_veh_km_lane: tuple[float, float] = (15.0, 60.0)
    #: (90, 120) is what 11/30's data support: 94-102 km/h are the 90th-99th percentiles of its speeds below
    #: 12 veh/km/lane; the former (100, 140) held the fit above what free traffic on that day drove
    v_free_kmh: tuple[float, float] = (90.0, 120.0)
    alpha: tuple[float, float] = (1.0, 5.0)
    on_ramp_veh_h: tuple[float, float] = (0.0, 2500.0)
    #: an explicit step empties a cell once v delta / (L (1 - beta)) > 1: at v_free 90 km/h with beta above
    #: 0.375; the NLP's outflow rows keep every off-ramp cell below 0.9 of that at its free speed too (a split
    #: of 0.3 beside v_free up to 91 km/h); the fits with 0.7 had spent the split on shaping the jam
    split_ratio: tuple[float, float] = (0.0, 0.3)


#: what a bound may not cross, whatever a user asks: below it the model is not METANET any more (a relaxation
#: time or critical density of 0, a negative inflow) or a split above 1 sends more than the mainline carries
BOUND_LIMITS: dict[str, tuple[float, float]] = {
    "tau_s": (1.0, 600.0), "nu_km2_h": (0.0, 200.0), "kappa_veh_km_lane": (0.0, 200.0),
    "rho_cr_veh_km_lane": (1.0, 150.0), "v_free_kmh": (10.0, 200.0), "alpha": (0.1, 10.0),
    "on_ramp_veh_h": (0.0, 5000.0), "split_ratio": (0.0, 1.0),
}


def with_bounds(base: CalibrationBounds, specs: list[str]) -> CalibrationBounds:
    """``base`` with each ``NAME=LO:HI`` of ``specs`` applied (``ccong calibrate --bound``). A wrong name,
    an unreadable range, LO >= HI or a range outside what the model allows raises ValueError naming the
    bound and the fix."""
    values = {name: getattr(base, name) for name in BOUND_LIMITS}
    for spec in specs:
        name, eq, rng = spec.partition("=")
        name = name.strip()
        if not eq or name not in BOUND_LIMITS:
            raise ValueError(f"--bound {spec!r}: give NAME=LO:HI with NAME one of {', '.join(BOUND_LIMITS)}")
        lo_text, colon, hi_text = rng.partition(":")
        try:
            lo, hi = float(lo_text), float(hi_text)
        except ValueError:
            lo = hi = float("nan")
        if not colon or not (math.isfinite(lo) and math.isfinite(hi)) or lo >= hi:
            raise ValueError(f"--bound {spec!r}: give {name}=LO:HI with two numbers, LO below HI "
                             f"(now {name}={values[name][0]:g}:{values[name][1]:g})")
        floor, ceiling = BOUND_LIMITS[name]
        if lo < floor or hi > ceiling:
            raise ValueError(f"--bound {spec!r}: {name} must lie within {floor:g}:{ceiling:g}")
        values[name] = (lo, hi)
    return replace(base, **values)


@dataclass
class CalibrationOptions:
    bounds: CalibrationBounds = field(default_factory=CalibrationBounds)
    weight_speed: float = 1.0
    weight_density: float = 1.0
    #: "max": errors divided by the largest observed value (absolute errors; slow cells weigh little);
    #: "observed": divided by each observed value (floored), a smooth stand-in for the MAPE reported
    #: (the default: the MAPE goal is what a planner reads; "max" fitted speeds to 26-27 % on 11/30, "observed" 18.6 %)
    error_scale: Literal["max", "observed"] = "observed"
    speed_floor_kmh: float = 10.0
    density_floor_veh_km_lane: float = 5.0
    #: parameters fitted as one corridor-wide value instead of one per segment
    shared_params: tuple[str, ...] = ()
    #: the ramp series are piecewise constant over this many steps (1 = one value per step)
    ramp_block_steps: int = 1
    #: observed rows skipped as the data's warm-up: "auto" (:func:`warmup_rows`) or a number of rows
    first_step: int | Literal["auto"] = "auto"
    #: moving-average window (steps) over both boundary series (1 = raw; metanet-calibration uses 2)
    boundary_moving_average: int = 1
    #: penalty on step-to-step (block-to-block) changes of the ramp series (per 1000 veh/h, per unit split)
    weight_ramp_smoothness: float = 1e-3
    #: penalty on the size of the ramp series (mean of (r / 1000 veh/h)^2 and of split^2): of the many
    #: in/out pairs with the same net flow (mainline data see only the net), prefer the smallest
    weight_ramp_size: float = 0.0
    #: weight of ((TTS_model - TTS_obs) / TTS_obs)^2, the aggregate controllable congestion is defined on
    weight_tts: float = 10.0
    #: keep nu*delta^2/(tau*L^2)*rho_max/(rho_max+kappa) below this (stability of the explicit update)
    anticipation_limit: float | None = 0.35
    #: keep every step's outflow v delta / (L (1 - beta)) below this share of a cell's content (None: off)
    outflow_limit: float | None = 0.9
    #: segment parameters held fixed (only the ramp series are estimated), e.g. on a hold-out period
    fixed_segments: list[SegmentParams] | None = None
    #: start from the data: V(rho) fitted to the observed pairs, ramp series from vehicle conservation
    data_start: bool = True
    #: start values of the segment parameters (default: mid-range values and v_free from the data)
    start_segments: list[SegmentParams] | None = None
    #: "assembled": the constraint Jacobian and the Lagrangian's Hessian from one step's
    #: (calibration.derivatives); "casadi": CasADi's own (the baseline: 84 s of colouring on 11/30); the same
    #: matrices
    derivatives: Literal["assembled", "casadi"] = "assembled"
    #: "fast" (the default): a Gauss-Newton Hessian, a monotone barrier from mu 0.01, the outflow limit as a
    #: bound on the speeds of cells without an off-ramp, and freed memory kept for the next factorisation;
    #: "baseline": the exact Hessian, the adaptive barrier, the outflow limit as rows (before issue 14's
    #: calibration work; kept so a benchmark can compare the two in one run). The same NLP and the same
    #: optimality conditions; only IPOPT's path to them changes (see SOLVER_SETTINGS)
    solver: Literal["fast", "baseline"] = "fast"
    #: after the fit, move each fitted parameter of each segment and each ramp series by -+ this share and
    #: count the exact-model runs that diverge (``fit["stability"]``, :mod:`ccong.calibration.stability`);
    #: None: not checked
    stability_perturbation: float | None = 0.02
    #: a stability margin in the NLP (issue 29): every speed of the fit's own (smoothed) trajectory at least
    #: this, km/h. The traced mechanism of the divergences: at a jam front the anticipation term (kappa at its
    #: bound, nu up to 31) drove a speed of the update below zero and METANET's floor is what catches it; with
    #: the bound the fitted parameters must reproduce the day with every speed update >= the margin before the
    #: floor acts (the floor's smooth maximum is >= the margin only where its argument is), so a perturbation
    #: has that much room before it reaches the floor. Not applied to a hold-out's ramp-only re-estimation
    #: (fixed segments). None: the variables' own 0.5 km/h bound only
    speed_margin_kmh: float | None = None
    max_iter: int = 3000
    max_wall_s: float = 540.0
    tol: float = 1e-6
    acceptable_tol: float = 1e-4
    acceptable_iter: int = 10
    print_level: int = 0
    uncontrolled_segments: int = 2


@dataclass(frozen=True)
class SolverSettings:
    """How IPOPT goes about the calibration NLP (``CalibrationOptions.solver``)."""

    #: "exact": the Lagrangian's Hessian; "gauss-newton": the objective's alone (a least-squares fit's
    #: Hessian without the dynamics' curvature, positive semidefinite): on 11/30 the exact one needed a
    #: regularised factorisation at nearly every iteration, and took smaller steps for it
    hessian: Literal["exact", "gauss-newton"]
    #: IPOPT's mu_strategy and, for "monotone", its mu_init: the adaptive rule drove mu to 1e-8 within 25
    #: iterations and then crawled along the bounds (971 iterations on 11/30; 287 monotone from 0.01)
    mu_strategy: Literal["adaptive", "monotone"]
    mu_init: float
    #: each step's outflow limit as a bound on the speed of a cell without an off-ramp instead of a row (the
    #: same feasible set; 4224 of 4928 rows and their slacks fewer on 11/30)
    outflow_as_speed_bounds: bool
    #: IPOPT's acceptable_obj_change_tol: an "acceptable" point (acceptable_tol for acceptable_iter
    #: iterations) must also have stopped moving the objective by more than this share per iteration. The
    #: Gauss-Newton steps shrink the dual infeasibility before the objective settles: on 11/30 with the ramp
    #: series held constant, IPOPT stopped at iteration 37 with the objective still falling 7e-4 a step, and
    #: that point diverged on the exact model (None: IPOPT's default, no such test)
    acceptable_obj_change_tol: float | None
    #: glibc keeps freed memory for the next allocation instead of returning it (MUMPS allocates its fronts
    #: anew at every factorisation: 13 s of system time in a 98 s fit)
    keep_freed_memory: bool


SOLVER_SETTINGS: dict[str, SolverSettings] = {
    "fast": SolverSettings("gauss-newton", "monotone", 0.01, True, 1e-5, True),
    "baseline": SolverSettings("exact", "adaptive", 0.1, False, None, False),
}
