"""A start for windows with hold, spatial or temporal constraints: the relaxed optimum, made feasible.

The paper's smooth formulation is what those constraints need (they bound posted limits, and only the
smooth model has the limit itself as the variable), but it has a flat region: where u is well above
V(rho), sm(V, u) ~ V and the window TTS has no gradient in u. From the no-control or a shifted
no-control plan IPOPT stays there (measured: hold H = 6 at peak 5500 gave CC -0.1 %). The relaxed window
(the same window without the difference constraints, cap-inequality formulation: exact and ~13
iterations) tells where limits pay off; its limits are then lowered just enough to obey the
difference constraints, which places the smooth NLP's start where the limits bind.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ccong.analysis.options import ConstraintOptions, SolverLimits
from ccong.model.metanet import SPEED_LIMIT
from ccong.optimize.constraints import has_spatial_rows, has_temporal_rows
from ccong.optimize.feasibility import feasible_plan, make_feasible
from ccong.optimize.formulation import BINDING_TOL_KMH, free_speed
from ccong.optimize.window import WindowProblem, WindowSolver, WindowStart, make_start


def needs_relaxed_start(c: ConstraintOptions) -> bool:
    return has_temporal_rows(c) or has_spatial_rows(c)


def relaxed_constraints(c: ConstraintOptions) -> ConstraintOptions:
    """The constraints the cap-inequality window can carry exactly: the bounds of each limit."""
    return ConstraintOptions(min_speed_limit_kmh=c.min_speed_limit_kmh)


def relaxed_start(
    problem: WindowProblem, relaxed_solver: WindowSolver, start: WindowStart, limits: SolverLimits
) -> tuple[WindowStart | None, dict[str, object]]:
    """Solve the window without the speed limits' difference constraints from ``start``; return its plan
    made feasible as a start of the constrained window (None when the relaxed solve failed), and a record."""
    c = problem.constraints
    relaxed = dataclasses.replace(problem, options=problem.options.model_copy(
        update={"constraints": relaxed_constraints(c)}))
    sol = relaxed_solver.solve(relaxed, start, limits)
    record: dict[str, object] = {"start": "relaxed (no difference rows)", "outcome": sol.outcome,
                                 "iterations": sol.iterations, "seconds": round(sol.seconds, 4)}
    if not sol.converged or sol.rho is None or not sol.finite:
        return None, record
    plan = dict(sol.plan)
    if SPEED_LIMIT not in plan:
        return make_start(problem, "relaxed-feasible", feasible_plan(problem, plan)), record
    free = free_speed(problem.params, sol.rho[:-1])
    # a limit that does not bind may be anything above V(rho), so lowering it costs nothing
    posted = np.where(sol.u < free - BINDING_TOL_KMH, sol.u, np.nan)
    # with U_min = 0 the relaxed optimum may stop traffic on a segment and the spatial rule spread ~0 km/h
    # limits over its neighbours; the model's speed floor (metanet.V_MIN_KMH) keeps that start's simulation
    # finite, where the paper's model drove its speeds negative and needed a floor under the limits here
    plan[SPEED_LIMIT] = make_feasible(c, posted, problem.t_start, problem.u_prev)
    return make_start(problem, "relaxed-feasible", feasible_plan(problem, plan)), record
