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

from ccong.analysis.options import SolverLimits
from ccong.model.metanet import State, step
from ccong.model.ops import as_objects, pyomo_ops
from ccong.model.simulate import Trajectory
from ccong.optimize.casadi_backend import SPEED_UPPER_KMH, controls_meter_mode
from ccong.optimize.constraints import difference_bounds
from ccong.optimize.formulation import Round, cap_mode, decision_steps, solve_in_rounds
from ccong.optimize.ipopt import ipopt_options, objective_scale
from ccong.optimize.window import (
    WindowProblem,
    WindowSolution,
    WindowStart,
    ipopt_solution,
    objective_of,
)
from ccong.optimize.window_controls import WindowControl, max_ramp_queue, window_controls


def build_window_model(
    problem: WindowProblem, start: WindowStart | None = None, formulation: str = "cap-inequality",
    pattern: np.ndarray | None = None,
) -> pyo.ConcreteModel:
    """The window NLP: states and decisions are variables, the smoothed dynamics equality constraints.
    ``pattern`` (decision steps x controlled segments) is the binding-set formulation's (default: the
    start's own)."""
    controls = window_controls(problem.controls, problem.params, problem.options, formulation)
    m = _variables(problem, controls)
    m.pattern = _pattern(problem, controls, start, pattern, m.kd)
    if start is not None and start.traj is not None:
        _initialise(m, problem, controls, start)
    ops = pyomo_ops(cap_mode(formulation), controls_meter_mode(controls))
    _dynamics(m, problem, controls, ops)
    _rows(m, problem, controls, ops)
    fields = _fields(m, problem)
    m.objective = pyo.Objective(expr=objective_of(problem).value(ops, problem.params, fields), sense=pyo.minimize)
    return m


def _variables(problem: WindowProblem, controls: list[WindowControl]) -> pyo.ConcreteModel:
    p = problem.params
    k, n, r = problem.steps, p.n, p.n_ramps
    m = pyo.ConcreteModel(name=f"window_t{problem.t_start}")
    m.kd = decision_steps(k)
    m.T = pyo.RangeSet(1, k)
    m.L = pyo.RangeSet(0, n - 1)
    m.rho = pyo.Var(m.T, m.L, bounds=(0.0, p.rho_max))
    m.v = pyo.Var(m.T, m.L, bounds=(0.0, SPEED_UPPER_KMH))
    m.w = pyo.Var(m.T, bounds=(0.0, None))
    queue_max = max_ramp_queue(p, problem.options)
    m.wr = pyo.Var(m.T, range(r), bounds=lambda _, t, j: (0.0, float(queue_max[j]) if np.isfinite(queue_max[j]) else None))
    m.decisions = {}
    for c in controls:
        lo, hi = c.decision_bounds()
        var = pyo.Var(range(m.kd), range(c.size), bounds=lambda _, t, j, lo=lo, hi=hi: (float(lo[j]), float(hi[j])))
        m.add_component(f"u_{c.kind.key}", var)
        m.decisions[c.kind.input] = var
    return m


def _pattern(problem: WindowProblem, controls: list[WindowControl], start: WindowStart | None,
             pattern: np.ndarray | None, kd: int) -> np.ndarray:
    if pattern is not None:
        return pattern
    vsl = next((c for c in controls if c.caps_speed), None)
    if vsl is not None and start is not None and start.traj is not None:
        return vsl.start_pattern(start.traj, start.plan)
    return np.zeros((kd, max(problem.params.n_controlled, 0)))


def _initialise(m: pyo.ConcreteModel, problem: WindowProblem, controls: list[WindowControl], start: WindowStart) -> None:
    p = problem.params
    tr = start.traj
    assert tr is not None
    queue_max = max_ramp_queue(p, problem.options)
    for t in range(1, problem.steps + 1):
        m.w[t] = max(float(tr.w[t]), 0.0)
        for i in range(p.n):
            m.rho[t, i] = float(np.clip(tr.rho[t, i], 0.0, p.rho_max))
            m.v[t, i] = float(np.clip(tr.v[t, i], 0.0, SPEED_UPPER_KMH))
        for j in range(p.n_ramps):
            m.wr[t, j] = float(np.clip(tr.ramp_queue[t, j], 0.0, queue_max[j]))
    for c in controls:
        lo, hi = c.decision_bounds()
        decided = c.start_decision(tr, start.plan, m.pattern)
        var = m.decisions[c.kind.input]
        for t in range(m.kd):
            for j in range(c.size):
                var[t, j] = float(np.clip(decided[t, j], lo[j], hi[j]))


def _dynamics(m: pyo.ConcreteModel, problem: WindowProblem, controls: list[WindowControl], ops: Any) -> None:
    p, exo = problem.params, problem.exo
    n, r, kd = p.n, p.n_ramps, m.kd
    m.dynamics = pyo.ConstraintList()
    s0 = problem.start
    state = State(s0.rho, s0.v, s0.w, np.asarray(s0.ramp_queue, dtype=float))
    for t in range(problem.steps):
        at = min(t, kd - 1)  # the last step repeats the one before
        inputs = {c.kind.input: as_objects(m.decisions[c.kind.input][at, j] for j in range(c.size)) for c in controls}
        if p.n_controlled > 0:
            ops.binding = np.array([float(x) for x in m.pattern[at]], dtype=object)
        nxt, _ = step(ops, p, state, inputs, exo.at(t))
        rho_var = as_objects(m.rho[t + 1, i] for i in range(n))
        v_var = as_objects(m.v[t + 1, i] for i in range(n))
        wr_var = as_objects(m.wr[t + 1, j] for j in range(r))
        for i in range(n):
            m.dynamics.add(rho_var[i] == nxt.rho[i])
        for i in range(n):
            m.dynamics.add(v_var[i] == nxt.v[i])
        m.dynamics.add(m.w[t + 1] == nxt.w)
        for j in range(r):
            m.dynamics.add(wr_var[j] == nxt.ramp_queue[j])
        state = State(rho_var, v_var, m.w[t + 1], wr_var)


def _rows(m: pyo.ConcreteModel, problem: WindowProblem, controls: list[WindowControl], ops: Any) -> None:
    """The formulation's rows of the decision steps (the speed limits' cap rows kept apart for their
    multipliers) and each control's difference rows."""
    kd = m.kd
    m.cap_rows = pyo.ConstraintList()
    m.control_rows = pyo.ConstraintList()
    mc = max(problem.params.n_controlled, 0)
    ops.cap_pairs = ops.cap_pairs[: kd * mc]
    ops.cap_binding = ops.cap_binding[: kd * mc]
    n_metered = problem.params.n_metered
    ops.meter_triples = ops.meter_triples[: kd * n_metered]
    for c in controls:
        target = m.cap_rows if c.caps_speed else m.control_rows
        for expr, lo, _ in c.rows(ops):
            target.add(expr >= lo)
    m.limits_rows = pyo.ConstraintList()
    for c in controls:
        var = m.decisions[c.kind.input]
        before_window = problem.previous_of(c.kind)
        db = difference_bounds(c.rules, kd, c.size, problem.t_start, before_window is not None)
        if db.temporal_lb is not None and db.temporal_ub is not None:
            for t in range(kd):
                for j in range(c.size):
                    lo, hi = db.temporal_lb[t, j], db.temporal_ub[t, j]
                    if not (np.isfinite(lo) or np.isfinite(hi)):
                        continue
                    before = var[t - 1, j] if t > 0 else float(before_window[j])  # type: ignore[index]
                    m.limits_rows.add(pyo.inequality(lo, var[t, j] - before, hi))
        if db.spatial_lb is not None and db.spatial_ub is not None:
            for t in range(kd):
                for j in range(c.size - 1):
                    m.limits_rows.add(pyo.inequality(db.spatial_lb[t, j], var[t, j] - var[t, j + 1],
                                                     db.spatial_ub[t, j]))


def _fields(m: pyo.ConcreteModel, problem: WindowProblem) -> Trajectory:
    """The window's states (steps 0..K) as object arrays of Pyomo expressions, shaped like a Trajectory,
    so that the measure's value is the objective."""
    p = problem.params
    k, n, r = problem.steps, p.n, p.n_ramps
    s0 = problem.start
    rho = np.empty((k + 1, n), dtype=object)
    v = np.empty((k + 1, n), dtype=object)
    wr = np.empty((k + 1, r), dtype=object)
    w = np.empty(k + 1, dtype=object)
    rho[0], v[0], w[0] = s0.rho, s0.v, s0.w
    if r:
        wr[0] = np.asarray(s0.ramp_queue, dtype=float)
    for t in range(1, k + 1):
        rho[t] = [m.rho[t, i] for i in range(n)]
        v[t] = [m.v[t, i] for i in range(n)]
        w[t] = m.w[t]
        if r:
            wr[t] = [m.wr[t, j] for j in range(r)]
    q = rho[:-1] * v[:-1] * p.lanes
    return Trajectory(rho=rho, v=v, w=w, q=q, q_origin=np.zeros(k, dtype=object), ramp_queue=wr,
                      q_ramp=np.zeros((k, r), dtype=object))


def _values(m: pyo.ConcreteModel, problem: WindowProblem, controls: list[WindowControl]
            ) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], dict[str, np.ndarray]]:
    """The solved model's states of steps 1..K and the plan each control posts."""
    k, n, r = problem.steps, problem.params.n, problem.params.n_ramps
    steps = range(1, k + 1)
    rho = np.array([[pyo.value(m.rho[t, i]) for i in range(n)] for t in steps])
    v = np.array([[pyo.value(m.v[t, i]) for i in range(n)] for t in steps])
    w = np.array([pyo.value(m.w[t]) for t in steps])
    wr = np.array([[pyo.value(m.wr[t, j]) for j in range(r)] for t in steps]).reshape(k, r)
    plan = {}
    for c in controls:
        var = m.decisions[c.kind.input]
        decided = np.array([[pyo.value(var[t, j]) for j in range(c.size)] for t in range(m.kd)]).reshape(m.kd, c.size)
        plan[c.kind.input] = c.plan_from_decision(decided, k)
    return (rho, v, w, wr), plan


class PyomoWindowSolver:
    name = "pyomo"

    def __init__(self, formulation: str = "cap-inequality") -> None:
        cap_mode(formulation)  # validates the name
        self.formulation = formulation

    def solve(self, problem: WindowProblem, start: WindowStart, limits: SolverLimits) -> WindowSolution:
        t0 = time.perf_counter()
        controls = window_controls(problem.controls, problem.params, problem.options, self.formulation)

        def solve_once(pattern: np.ndarray | None, point: Any) -> Round:
            begin = start if point is None else _start_from_model(point, problem, controls, start)
            model, out, stats, lam_cap = self._solve_once(problem, begin, limits, pattern)
            return Round(float(out["f"]), stats, model.pattern, lam_cap, model)

        binding = self.formulation == "binding-set" and any(c.caps_speed for c in controls)
        best, total_iter = solve_in_rounds(solve_once, binding)
        stats = {**best.stats, "iter_count": total_iter}
        seconds = time.perf_counter() - t0
        states, plan = _values(best.point, problem, controls)
        return ipopt_solution(problem, stats, best.objective, seconds, states, plan)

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
        scale = objective_scale(problem.params) / objective_of(problem).per_veh_h
        opts = ipopt_options(limits, scale, prefix="ipopt.")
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


def _start_from_model(model: pyo.ConcreteModel, problem: WindowProblem, controls: list[WindowControl],
                      start: WindowStart) -> WindowStart:
    """The solved model's point as the next round's start (states and plan)."""
    tr = start.traj
    if tr is None:
        return start
    (rho, v, w, wr), plan = _values(model, problem, controls)
    traj = dataclasses.replace(tr, rho=np.vstack([tr.rho[:1], rho]), v=np.vstack([tr.v[:1], v]),
                               w=np.concatenate([tr.w[:1], w]), ramp_queue=np.vstack([tr.ramp_queue[:1], wr]))
    return WindowStart(name=start.name, plan={**start.plan, **plan}, traj=traj)
