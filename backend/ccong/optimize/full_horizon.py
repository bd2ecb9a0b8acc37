"""The full-horizon optimum: the paper's problem (opt-cc) with perfect foresight and no receding horizon.

One NLP over the whole period, written by the same window builder (states and controls of all T steps as
variables, the same ``step``, formulation and operational constraints), started from the MPC's applied
plan and from the best of the cascade's constant plans. Each solution's plan is applied to the exact model,
and what counts is its re-simulated measure; the starts themselves are candidates too, so the answer is
never worse than the MPC it was started from.

This is still a local optimum of a non-convex NLP, not a certificate: it bounds how much a longer
horizon, perfect foresight and a better start could add to the MPC's number, not the global optimum
(``docs/engine.md``, "How good is the bound?").
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ccong.analysis.options import AnalysisOptions, SolverLimits
from ccong.model.metanet import State
from ccong.model.simulate import Exogenous
from ccong.optimize.feasibility import Plan, feasible_plan, plan_violates
from ccong.optimize.starts import cascade
from ccong.optimize.window import (
    WindowProblem,
    WindowSolver,
    make_start,
    window_objective_exact,
)


@dataclass
class FullHorizonResult:
    plan: Plan  # the best plan found, control input -> (T, size)
    value: float  # its exact measure (TTS, veh-h, unless another measure is optimised)
    source: str  # which start or solve gave it
    seconds: float  # wall time
    cpu_seconds: float = 0.0  # this process's CPU time: the wall time on a busy machine overstates the cost
    attempts: list[dict[str, Any]] = field(default_factory=list)

    @property
    def stopped_by_limit(self) -> bool:
        return any(a.get("outcome") == "limit" for a in self.attempts)


def full_horizon_optimum(
    p: Any, start: State, exo: Exogenous, options: AnalysisOptions, solver: WindowSolver, mpc_plan: Plan,
    limits: SolverLimits | None = None,
) -> FullHorizonResult:
    """Solve the whole period as one NLP from the MPC's plan and from the best constant plan of the cascade;
    return the best re-simulated plan among those starts and solutions."""
    t0, cpu0 = time.perf_counter(), time.process_time()
    limits = limits or SolverLimits(max_iter=3000, max_cpu_s=600.0)
    problem = WindowProblem(p, start, exo, 0, None, options)
    mpc_start = make_start(problem, "mpc", feasible_plan(problem, mpc_plan))
    candidates = [(mpc_start, window_objective_exact(problem, mpc_start.plan))]
    constant = [(s, window_objective_exact(problem, s.plan)) for s in cascade(problem, None, 1) if s.traj is not None]
    if constant:
        candidates.append(min(constant, key=lambda pair: pair[1]))
    best_plan, best_value, best_source = mpc_plan, window_objective_exact(problem, mpc_plan), "mpc (start plan)"
    attempts: list[dict[str, Any]] = []
    for cand, value in candidates:
        if value < best_value:
            best_plan, best_value, best_source = cand.plan, value, f"{cand.name} (start plan)"
        sol = solver.solve(problem, cand, limits)
        exact = window_objective_exact(problem, sol.plan) if sol.finite else np.inf
        feasible = bool(np.isfinite(exact)) and not plan_violates(problem, sol.plan)
        attempts.append({"start": cand.name, "outcome": sol.outcome, "iterations": sol.iterations,
                         "seconds": round(sol.seconds, 3), "value": exact if np.isfinite(exact) else None,
                         "objective": sol.objective if np.isfinite(sol.objective) else None,
                         "feasible": feasible})
        if feasible and exact < best_value:
            best_plan, best_value, best_source = sol.plan, exact, f"full-horizon NLP from {cand.name}"
    return FullHorizonResult(plan=best_plan, value=float(best_value), source=best_source,
                             seconds=time.perf_counter() - t0, cpu_seconds=time.process_time() - cpu0,
                             attempts=attempts)
