"""The window NLP in CasADi: built once per window length with the window's data as parameters,
re-solved per window by IPOPT (exact Hessian, multiple shooting: every state is a variable)."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ccong.model.metanet import Params, step
from ccong.model.ops import SMOOTH_EPS, as_objects, casadi_ops
from ccong.optimize.constraints import difference_bounds, has_spatial_rows, has_temporal_rows
from ccong.optimize.formulation import (
    cap_rows,
    decision_bounds,
    plan_from_decision,
    start_decision,
    uses_cap_rows,
)
from ccong.optimize.ipopt import ipopt_options, objective_scale
from ccong.optimize.window import SolverLimits, WindowProblem, WindowSolution, WindowStart, outcome_of
from ccong.options import ConstraintOptions

#: states stay inside these bounds (speeds in km/h); never active at a sensible optimum
SPEED_UPPER_KMH = 250.0


@dataclass
class _Layout:
    """Where each quantity sits in the decision vector z and the parameter vector p."""

    k: int
    n: int
    m: int

    @property
    def n_state(self) -> int:
        return self.k * (2 * self.n + 1)

    def unpack(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        k, n, m = self.k, self.n, self.m
        rho = z[: k * n].reshape(k, n)
        v = z[k * n : 2 * k * n].reshape(k, n)
        w = z[2 * k * n : 2 * k * n + k]
        u = z[2 * k * n + k :].reshape(k, m)
        return rho, v, w, u

    def pack(self, rho: np.ndarray, v: np.ndarray, w: np.ndarray, u: np.ndarray) -> np.ndarray:
        return np.concatenate([rho.ravel(), v.ravel(), w.ravel(), u.ravel()])


class _BuiltWindow:
    def __init__(
        self, params: Params, k: int, constraints: ConstraintOptions, eps: float, formulation: str
    ) -> None:
        self.formulation = formulation
        n, m = params.n, params.n_controlled
        self.layout = _Layout(k, n, m)
        z_rho = ca.SX.sym("rho", k * n)
        z_v = ca.SX.sym("v", k * n)
        z_w = ca.SX.sym("w", k)
        z_u = ca.SX.sym("u", k * m)
        p_rho0, p_v0, p_w0 = ca.SX.sym("rho0", n), ca.SX.sym("v0", n), ca.SX.sym("w0")
        p_d, p_down = ca.SX.sym("d", k), ca.SX.sym("down", k)
        p_r, p_b = ca.SX.sym("ramp", k * n), ca.SX.sym("beta", k * n)
        p_uprev = ca.SX.sym("uprev", m)
        ops = casadi_ops(cap_as_constraint=uses_cap_rows(formulation))
        ops.eps = eps

        def vec(x: ca.SX, i: int, width: int) -> np.ndarray:
            return as_objects(ca.vertsplit(x[i * width : (i + 1) * width]))

        rho, v, w = as_objects(ca.vertsplit(p_rho0)), as_objects(ca.vertsplit(p_v0)), p_w0
        dyn: list[ca.SX] = []
        cost = 0
        seg_veh = params.length_km * params.lanes
        for t in range(k):
            rho_n, v_n, w_n, _, _ = step(
                ops, params, rho, v, w, vec(z_u, t, m), p_d[t], p_down[t], vec(p_r, t, n), vec(p_b, t, n)
            )
            rho_var, v_var, w_var = vec(z_rho, t, n), vec(z_v, t, n), z_w[t]
            dyn += [ca.vertcat(*(rho_var - rho_n)), ca.vertcat(*(v_var - v_n)), w_var - w_n]
            cost = cost + params.step_h * (ca.dot(ca.vertcat(*rho_var), ca.DM(seg_veh)) + w_var)
            rho, v, w = rho_var, v_var, w_var
        g = [ca.vertcat(*dyn)]
        caps = cap_rows(ops, constraints)
        self.cap_lb = np.array([r[1] for r in caps])
        self.cap_ub = np.array([r[2] for r in caps])
        if caps:
            g.append(ca.vertcat(*[r[0] for r in caps]))
        u_mat = ca.reshape(z_u, m, k).T  # rows = steps
        self.temporal = has_temporal_rows(constraints)
        self.spatial = has_spatial_rows(constraints) and m > 1
        if self.temporal:
            prev = ca.vertcat(p_uprev.T, u_mat[:-1, :])
            g.append(ca.reshape((u_mat - prev).T, -1, 1))
        if self.spatial:
            g.append(ca.reshape((u_mat[:, :-1] - u_mat[:, 1:]).T, -1, 1))
        z = ca.vertcat(z_rho, z_v, z_w, z_u)
        pvec = ca.vertcat(p_rho0, p_v0, p_w0, p_d, p_down, p_r, p_b, p_uprev)
        self.n_dyn = int(dyn_size(k, n))
        self.nlp = {"x": z, "p": pvec, "f": cost, "g": ca.vertcat(*g)}
        self.constraints = constraints
        self.params = params
        self._solvers: dict[tuple[int, float], Any] = {}

    def solver(self, limits: SolverLimits) -> Any:
        key = (limits.max_iter, limits.max_cpu_s)
        if key not in self._solvers:
            opts = ipopt_options(limits, objective_scale(self.params), prefix="ipopt.")
            self._solvers[key] = ca.nlpsol("window", "ipopt", self.nlp, opts)
        return self._solvers[key]


def dyn_size(k: int, n: int) -> int:
    return k * (2 * n + 1)


class CasadiWindowSolver:
    name = "casadi"

    def __init__(self, formulation: str = "cap-inequality", eps: float = SMOOTH_EPS) -> None:
        uses_cap_rows(formulation)  # validates the name
        self.formulation = formulation
        self.eps = eps
        self._built: dict[int, _BuiltWindow] = {}

    def _window(self, problem: WindowProblem) -> _BuiltWindow:
        """The NLP for this window length, built once per run (params and constraints are fixed)."""
        bw = self._built.get(problem.steps)
        if bw is None or bw.params is not problem.params or bw.constraints != problem.constraints:
            bw = _BuiltWindow(problem.params, problem.steps, problem.constraints, self.eps, self.formulation)
            self._built[problem.steps] = bw
        return bw

    def solve(self, problem: WindowProblem, start: WindowStart, limits: SolverLimits) -> WindowSolution:
        bw = self._window(problem)
        lay = bw.layout
        k, n, m = lay.k, lay.n, lay.m
        p = problem.params
        exo = problem.exo
        u_prev = problem.u_prev if problem.u_prev is not None else np.zeros(m)
        pval = np.concatenate([
            problem.rho0, problem.v0, [problem.w0], exo.demand, exo.rho_downstream,
            exo.ramp_inflow.ravel(), exo.split_ratio.ravel(), u_prev,
        ])
        u_lo, u_hi = decision_bounds(self.formulation, problem.constraints)
        lbx = lay.pack(np.zeros((k, n)), np.zeros((k, n)), np.zeros(k), np.full((k, m), u_lo))
        ubx = lay.pack(np.full((k, n), p.rho_max), np.full((k, n), SPEED_UPPER_KMH), np.full(k, np.inf),
                       np.full((k, m), u_hi))
        db = difference_bounds(problem.constraints, k, m, problem.t_start, problem.u_prev is not None)
        lbg = [np.zeros(bw.n_dyn), bw.cap_lb]
        ubg = [np.zeros(bw.n_dyn), bw.cap_ub]
        if bw.temporal:
            assert db.temporal_lb is not None and db.temporal_ub is not None
            lbg.append(db.temporal_lb.ravel())
            ubg.append(db.temporal_ub.ravel())
        if bw.spatial:
            assert db.spatial_lb is not None and db.spatial_ub is not None
            lbg.append(db.spatial_lb.ravel())
            ubg.append(db.spatial_ub.ravel())
        args: dict[str, Any] = dict(p=pval, lbx=lbx, ubx=ubx, lbg=np.concatenate(lbg), ubg=np.concatenate(ubg))
        if start.traj is not None:
            tr = start.traj
            decided = start_decision(self.formulation, p, tr.rho[:-1], start.u)
            args["x0"] = np.clip(lay.pack(tr.rho[1:], tr.v[1:], tr.w[1:], decided), lbx, ubx)
        solver = bw.solver(limits)
        t0 = time.perf_counter()
        out = solver(**args)
        seconds = time.perf_counter() - t0
        stats = solver.stats()
        z = np.asarray(out["x"]).ravel()
        rho, v, w, u = lay.unpack(z)
        status = str(stats.get("return_status", "unknown"))
        return WindowSolution(
            outcome=outcome_of(status),
            status=status,
            iterations=int(stats.get("iter_count", 0)),
            seconds=seconds,
            objective=float(out["f"]),
            u=plan_from_decision(problem.constraints, u),
            rho=np.vstack([problem.rho0, rho]),
            v=np.vstack([problem.v0, v]),
            w=np.concatenate([[problem.w0], w]),
        )
