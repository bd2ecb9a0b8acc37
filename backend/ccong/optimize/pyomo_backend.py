"""The window NLP in Pyomo, the modelling layer users expect.

Each window is a Pyomo ``ConcreteModel`` built from the same METANET ``step`` and the same constraint
bounds as the CasADi backend; it is written as an .nl file (no symbolic labels, no presolve, so the
columns are exactly the model's variables) and solved by the IPOPT that ships inside CasADi, read
through ``casadi.NlpBuilder.import_nl`` (PyPI carries no ``ipopt`` executable).
"""

from __future__ import annotations

import dataclasses
import os
import tempfile
import time
from typing import Any

import casadi as ca
import numpy as np
import pyomo.environ as pyo
from pyomo.repn.plugins.nl_writer import NLWriter

from ccong.model.metanet import step
from ccong.model.ops import as_objects, pyomo_ops
from ccong.optimize.casadi_backend import SPEED_UPPER_KMH
from ccong.optimize.constraints import difference_bounds
from ccong.optimize.formulation import (
    Round,
    cap_mode,
    cap_rows,
    decision_bounds,
    decision_steps,
    expand_decisions,
    ipopt_solution,
    solve_in_rounds,
    start_decision,
    start_pattern,
)
from ccong.optimize.ipopt import ipopt_options, objective_scale
from ccong.optimize.window import SolverLimits, WindowProblem, WindowSolution, WindowStart


def build_window_model(
    problem: WindowProblem, start: WindowStart | None = None, formulation: str = "cap-inequality",
    pattern: np.ndarray | None = None,
) -> pyo.ConcreteModel:
    """The window NLP: states and limits are variables, the smoothed dynamics equality constraints.
    ``pattern`` (decision steps x controlled segments) is the binding-set formulation's (default: the
    start's own)."""
    p, exo = problem.params, problem.exo
    k, n, mc = problem.steps, p.n, p.n_controlled
    u_lo, u_hi = decision_bounds(formulation, problem.constraints)
    m = pyo.ConcreteModel(name=f"window_t{problem.t_start}")
    m.T = pyo.RangeSet(1, k)
    kd = decision_steps(k)
    m.T0 = pyo.RangeSet(0, kd - 1)
    m.L = pyo.RangeSet(0, n - 1)
    m.C = pyo.RangeSet(0, mc - 1)
    m.rho = pyo.Var(m.T, m.L, bounds=(0.0, p.rho_max))
    m.v = pyo.Var(m.T, m.L, bounds=(0.0, SPEED_UPPER_KMH))
    m.w = pyo.Var(m.T, bounds=(0.0, None))
    m.u = pyo.Var(m.T0, m.C, bounds=(u_lo, u_hi))
    if pattern is None:
        has_start = start is not None and start.traj is not None
        pattern = (start_pattern(p, start.traj.rho[:kd], start.u[:kd])  # type: ignore[union-attr]
                   if has_start else np.zeros((kd, mc)))
    m.pattern = pattern
    if start is not None and start.traj is not None:
        tr = start.traj
        for t in range(1, k + 1):
            m.w[t] = max(float(tr.w[t]), 0.0)
            for i in range(n):
                m.rho[t, i] = float(np.clip(tr.rho[t, i], 0.0, p.rho_max))
                m.v[t, i] = float(np.clip(tr.v[t, i], 0.0, SPEED_UPPER_KMH))
        decided = start_decision(formulation, p, tr.rho[:kd], start.u[:kd], pattern)
        for t in range(kd):
            for j in range(mc):
                m.u[t, j] = float(np.clip(decided[t, j], u_lo, u_hi))

    ops = pyomo_ops(cap_mode(formulation))
    m.dynamics = pyo.ConstraintList()
    rho: Any = problem.rho0
    v: Any = problem.v0
    w: Any = problem.w0
    for t in range(k):
        u_t = as_objects(m.u[min(t, kd - 1), j] for j in range(mc))  # the last step repeats the one before
        ops.binding = np.array([float(x) for x in pattern[min(t, kd - 1)]], dtype=object)
        rho_n, v_n, w_n, _, _ = step(ops, p, rho, v, w, u_t, exo.demand[t], exo.rho_downstream[t],
                                     exo.ramp_inflow[t], exo.split_ratio[t])
        rho_var = as_objects(m.rho[t + 1, i] for i in range(n))
        v_var = as_objects(m.v[t + 1, i] for i in range(n))
        for i in range(n):
            m.dynamics.add(rho_var[i] == rho_n[i])
        for i in range(n):
            m.dynamics.add(v_var[i] == v_n[i])
        m.dynamics.add(m.w[t + 1] == w_n)
        rho, v, w = rho_var, v_var, m.w[t + 1]

    m.cap_rows = pyo.ConstraintList()
    ops.cap_pairs = ops.cap_pairs[: kd * mc]
    ops.cap_binding = ops.cap_binding[: kd * mc]
    for expr, lo, _ in cap_rows(ops, problem.constraints):
        m.cap_rows.add(expr >= lo)

    db = difference_bounds(problem.constraints, kd, mc, problem.t_start, problem.u_prev is not None)
    m.limits_rows = pyo.ConstraintList()
    if db.temporal_lb is not None and db.temporal_ub is not None:
        for t in range(kd):
            for j in range(mc):
                lo, hi = db.temporal_lb[t, j], db.temporal_ub[t, j]
                if not (np.isfinite(lo) or np.isfinite(hi)):
                    continue
                before = m.u[t - 1, j] if t > 0 else float(problem.u_prev[j])  # type: ignore[index]
                m.limits_rows.add(pyo.inequality(lo, m.u[t, j] - before, hi))
    if db.spatial_lb is not None and db.spatial_ub is not None:
        for t in range(kd):
            for j in range(mc - 1):
                m.limits_rows.add(pyo.inequality(db.spatial_lb[t, j], m.u[t, j] - m.u[t, j + 1],
                                                 db.spatial_ub[t, j]))
    seg_veh = p.length_km * p.lanes
    m.tts = pyo.Objective(
        expr=p.step_h * sum(sum(m.rho[t, i] * float(seg_veh[i]) for i in range(n)) + m.w[t] for t in m.T),
        sense=pyo.minimize,
    )
    return m


class PyomoWindowSolver:
    name = "pyomo"

    def __init__(self, formulation: str = "cap-inequality") -> None:
        cap_mode(formulation)  # validates the name
        self.formulation = formulation

    def solve(self, problem: WindowProblem, start: WindowStart, limits: SolverLimits) -> WindowSolution:
        t0 = time.perf_counter()

        def solve_once(pattern: np.ndarray | None, point: Any) -> Round:
            begin = start if point is None else _start_from_model(point, start)
            model, out, stats, lam_cap = self._solve_once(problem, begin, limits, pattern)
            return Round(float(out["f"]), stats, model.pattern, lam_cap, model)

        best, total_iter = solve_in_rounds(solve_once, self.formulation == "binding-set")
        f_best, model = best.objective, best.point
        stats = {**best.stats, "iter_count": total_iter}
        seconds = time.perf_counter() - t0
        k, n, mc = problem.steps, problem.params.n, problem.params.n_controlled
        rho = np.array([[pyo.value(model.rho[t, i]) for i in range(n)] for t in range(1, k + 1)])
        v = np.array([[pyo.value(model.v[t, i]) for i in range(n)] for t in range(1, k + 1)])
        w = np.array([pyo.value(model.w[t]) for t in range(1, k + 1)])
        kd = decision_steps(k)
        u = expand_decisions(np.array([[pyo.value(model.u[t, j]) for j in range(mc)] for t in range(kd)]), k)
        return ipopt_solution(problem, stats, f_best, seconds, rho, v, w, u)

    def _solve_once(
        self, problem: WindowProblem, start: WindowStart, limits: SolverLimits, pattern: np.ndarray | None
    ) -> tuple[pyo.ConcreteModel, dict[str, Any], dict[str, Any], np.ndarray]:
        """Build, write, import and solve one window model; the solution is loaded into the model, and the
        multipliers of its cap rows come back as (decision steps, controlled segments)."""
        model = build_window_model(problem, start, self.formulation, pattern)
        fd, path = tempfile.mkstemp(suffix=".nl")
        try:
            with os.fdopen(fd, "w") as stream:
                info = NLWriter().write(model, stream, symbolic_solver_labels=False, linear_presolve=False,
                                        scale_model=False)
            builder = ca.NlpBuilder()
            builder.import_nl(path)
        finally:
            os.unlink(path)
        x = ca.vertcat(*builder.x)
        nlp = {"x": x, "f": builder.f, "g": ca.vertcat(*builder.g)}
        opts = ipopt_options(limits, objective_scale(problem.params), prefix="ipopt.")
        solver = ca.nlpsol("pyomo_window", "ipopt", nlp, opts)
        args: dict[str, Any] = dict(lbx=builder.x_lb, ubx=builder.x_ub, lbg=builder.g_lb, ubg=builder.g_ub)
        if start.traj is not None:
            args["x0"] = builder.x_init
        out = solver(**args)
        stats = dict(solver.stats())
        z = np.asarray(out["x"]).ravel()
        for var, value in zip(info.variables, z, strict=True):
            var.set_value(float(value), skip_validation=True)
        lam = np.asarray(out["lam_g"]).ravel()
        row_of = {id(c): i for i, c in enumerate(info.constraints)}
        cap = [lam[row_of[id(c)]] if id(c) in row_of else 0.0 for c in model.cap_rows.values()]
        shape = model.pattern.shape
        lam_cap = np.array(cap).reshape(shape) if len(cap) == shape[0] * shape[1] else np.zeros(shape)
        return model, out, stats, lam_cap


def _start_from_model(model: pyo.ConcreteModel, start: WindowStart) -> WindowStart:
    """The solved model's point as the next round's start (states and limits)."""
    tr = start.traj
    if tr is None:
        return start
    k = len(tr.rho) - 1
    n = tr.rho.shape[1]
    rho, v, w = tr.rho.copy(), tr.v.copy(), tr.w.copy()
    for t in range(1, k + 1):
        w[t] = pyo.value(model.w[t])
        for i in range(n):
            rho[t, i] = pyo.value(model.rho[t, i])
            v[t, i] = pyo.value(model.v[t, i])
    kd, mc = model.pattern.shape
    u = expand_decisions(np.array([[pyo.value(model.u[t, j]) for j in range(mc)] for t in range(kd)]), k)
    return WindowStart(name=start.name, u=u, traj=dataclasses.replace(tr, rho=rho, v=v, w=w))
