"""Solving the calibration NLP (:func:`ccong.calibration.nlp.build_nlp`) with IPOPT: the baseline's one
adaptive-barrier solve with the exact Hessian, or the fast settings' phases (a monotone probe, Gauss-Newton,
then the exact Hessian where Gauss-Newton has not converged). ``CalibrationOptions.solver`` picks one;
``docs/engine.md``, "The calibration", has the measurements behind each choice."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from ccong.calibration.nlp import CalibrationNLP
from ccong.calibration.options import SOLVER_SETTINGS, CalibrationOptions

#: IPOPT's return statuses whose point is a fit (the others are a limit or a failure)
CONVERGED = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
#: a monotone barrier still at its first mu after this many iterations has not solved the first barrier
#: problem (its start holds variables at a bound that the barrier pushes off: the synthetic day of the
#: tests, whose start is its answer); the calibration then goes on with the adaptive rule from the start.
#: On 11/30 mu left 0.01 at iteration 32
MONOTONE_PROBE_ITER = 60
#: Gauss-Newton iterations before the exact Hessian takes over from their point. Gauss-Newton steps stall
#: where the residuals are large (11/30 with the ramp series held constant: no convergence in 2857
#: iterations, against 159 with the exact Hessian), and near the optimum they creep: 11/30's default fit
#: reached the same optimum (objective 0.102166, parameters equal to 1e-7) with a hand-over after 120, 200
#: or 400 iterations, in 145, 203 and 402 iterations and 23.9, 30.2 and 50.0 s
GAUSS_NEWTON_ITER = 120
_WARM_START = {"warm_start_init_point": "yes", "warm_start_bound_push": 1e-9, "warm_start_bound_frac": 1e-9,
               "warm_start_slack_bound_push": 1e-9, "warm_start_slack_bound_frac": 1e-9,
               "warm_start_mult_bound_push": 1e-9}


def solve_nlp(problem: CalibrationNLP, opt: CalibrationOptions) -> tuple[np.ndarray, dict[str, Any]]:
    """IPOPT with the engine's options (optimize/ipopt.py: MUMPS, no bound relaxation), the Hessian and
    barrier rule of ``opt.solver``'s settings and the calibration's tolerances and limits. Returns the
    solution and stats (``barrier``: the phases that ran, each as rule/Hessian/iterations).

    The fast settings run in phases, each from the last one's primal-dual point at its last mu: a monotone
    probe of :data:`MONOTONE_PROBE_ITER` iterations (if mu has not left its first value, the adaptive rule
    with the exact Hessian solves the NLP from the start instead); Gauss-Newton up to
    :data:`GAUSS_NEWTON_ITER` iterations in all; then, if not converged, the exact Hessian."""
    from ccong.optimize.memory import keep_freed_memory

    settings = SOLVER_SETTINGS[opt.solver]
    if settings.keep_freed_memory:
        keep_freed_memory()
    t0 = time.perf_counter()
    phases: list[str] = []
    used = 0

    def run(barrier: dict[str, Any], hessian: str, max_iter: int, start: dict[str, np.ndarray] | None = None
            ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        nonlocal used
        left_s = max(1.0, opt.max_wall_s - (time.perf_counter() - t0))
        sol, stats = _ipopt(problem, opt, barrier, max(1, max_iter), left_s, hessian, start)
        used += int(stats["iter_count"])
        phases.append(f"{barrier['mu_strategy']}/{hessian}/{stats['iter_count']}")
        stats["iter_count"], stats["barrier"] = used, ", ".join(phases)
        return sol, stats

    hessian = "gauss-newton" if problem.hess_gauss_newton is not None else "exact"
    if settings.mu_strategy == "adaptive":
        sol, stats = run({"mu_strategy": "adaptive"}, hessian, opt.max_iter)
        return sol["x"], stats
    monotone = {"mu_strategy": "monotone", "mu_init": settings.mu_init}
    sol, stats = run(monotone, hessian, min(MONOTONE_PROBE_ITER, opt.max_iter))
    if _finished(stats, used, opt):
        return sol["x"], stats
    mu = stats["iterations"]["mu"]
    if stats["return_status"] != "Maximum_Iterations_Exceeded" or mu[-1] >= settings.mu_init:
        sol, stats = run({"mu_strategy": "adaptive"}, "exact", opt.max_iter - used)
        return sol["x"], stats

    def resume(with_hessian: str, up_to: int) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """The monotone barrier again from the last phase's point, at the mu it stopped at, until ``up_to``
        iterations in all."""
        last_mu = float(stats["iterations"]["mu"][-1])
        return run({**monotone, **_WARM_START, "mu_init": last_mu}, with_hessian, up_to - used, sol)

    cap = GAUSS_NEWTON_ITER if hessian == "gauss-newton" else opt.max_iter
    sol, stats = resume(hessian, min(cap, opt.max_iter))
    if _finished(stats, used, opt) or hessian == "exact" or stats["return_status"] == "Maximum_WallTime_Exceeded":
        return sol["x"], stats
    sol, stats = resume("exact", opt.max_iter)
    return sol["x"], stats


def _finished(stats: dict[str, Any], used: int, opt: CalibrationOptions) -> bool:
    return stats["return_status"] in CONVERGED or used >= opt.max_iter


def _ipopt(problem: CalibrationNLP, opt: CalibrationOptions, barrier: dict[str, Any], max_iter: int,
           max_wall_s: float, hessian: str = "exact", start: dict[str, np.ndarray] | None = None
           ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """One IPOPT solve of ``problem`` with the ``barrier`` options and the ``hessian`` ("exact" or
    "gauss-newton"), from its x0 or from ``start``'s x and multipliers; returns the solution (x, lam_x,
    lam_g as arrays) and the stats with the objective."""
    import casadi as ca

    from ccong.analysis.options import SolverLimits
    from ccong.optimize.casadi_backend import set_blas_threads
    from ccong.optimize.ipopt import BLAS_THREADS, ipopt_options, solver_profile

    ipopt = ipopt_options(SolverLimits(max_iter=max_iter, max_cpu_s=10 * max_wall_s))
    ipopt.update({"tol": opt.tol, "acceptable_tol": opt.acceptable_tol, "acceptable_iter": opt.acceptable_iter,
                  "max_wall_time": max_wall_s, "print_level": opt.print_level, **barrier})
    settings = SOLVER_SETTINGS[opt.solver]
    if settings.acceptable_obj_change_tol is not None:
        ipopt["acceptable_obj_change_tol"] = settings.acceptable_obj_change_tol
    options: dict[str, Any] = {"expand": True, "ipopt": ipopt, "print_time": False}
    if problem.jac_g is not None:
        options["jac_g"] = problem.jac_g
    hess_lag = problem.hess_gauss_newton if hessian == "gauss-newton" else problem.hess_lag
    if hess_lag is not None:  # None: CasADi's own (the exact Hessian with derivatives="casadi")
        options["hess_lag"] = hess_lag
    solver = ca.nlpsol("calibration", "ipopt", problem.nlp, options)
    # a second OpenBLAS thread spins beside MUMPS's fronts here (CPU 20 s against 10 s for 30 iterations on
    # 11/30, the same wall time): one thread, as in the MPC windows' profile
    set_blas_threads(BLAS_THREADS[solver_profile()])
    args: dict[str, Any] = {"x0": problem.x0, "lbx": problem.lbx, "ubx": problem.ubx, "lbg": problem.lbg,
                            "ubg": problem.ubg}
    if start is not None:
        args.update(x0=start["x"], lam_x0=start["lam_x"], lam_g0=start["lam_g"])
    sol = solver(**args)
    stats = dict(solver.stats())
    stats["objective"] = float(sol["f"])
    return {k: np.asarray(sol[k]).ravel() for k in ("x", "lam_x", "lam_g")}, stats
