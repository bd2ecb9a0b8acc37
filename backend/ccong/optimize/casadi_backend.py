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
    def kd(self) -> int:
        return decision_steps(self.k)

    @property
    def n_state(self) -> int:
        return self.k * (2 * self.n + 1)

    def unpack(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Split z into (K, n) densities and speeds, (K,) queues, (K, m) decisions (rows = steps)."""
        k, n, m = self.k, self.n, self.m
        rho = z[: k * n].reshape(k, n)
        v = z[k * n : 2 * k * n].reshape(k, n)
        w = z[2 * k * n : 2 * k * n + k]
        u = z[2 * k * n + k :].reshape(self.kd, m)
        return rho, v, w, u

    def pack(self, rho: np.ndarray, v: np.ndarray, w: np.ndarray, u: np.ndarray) -> np.ndarray:
        return np.concatenate([rho.ravel(), v.ravel(), w.ravel(), u.ravel()])


def one_step_function(
    params: Params, constraints: ConstraintOptions, eps: float, formulation: str
) -> tuple[ca.Function, np.ndarray, np.ndarray]:
    """METANET's ``step`` traced once into a CasADi function of (state, decision, exogenous inputs);
    it returns the next state and the formulation's cap rows (with their bounds). Windows of any length
    call it per step, so the Python-level expression building happens once per scenario. ``bind`` is the
    binding pattern of the binding-set formulation (unused by the others)."""
    n, m = params.n, params.n_controlled
    rho, v, w = ca.SX.sym("rho", n), ca.SX.sym("v", n), ca.SX.sym("w")
    u, bind = ca.SX.sym("u", m), ca.SX.sym("bind", m)
    d, down = ca.SX.sym("d"), ca.SX.sym("down")
    ramp, beta = ca.SX.sym("ramp", n), ca.SX.sym("beta", n)
    ops = casadi_ops(cap_mode(formulation))
    ops.eps = eps
    ops.binding = as_objects(ca.vertsplit(bind))

    def obj(x: ca.SX) -> np.ndarray:
        return as_objects(ca.vertsplit(x))

    rho_n, v_n, w_n, _, _ = step(ops, params, obj(rho), obj(v), w, obj(u), d, down, obj(ramp), obj(beta))
    rows = cap_rows(ops, constraints)
    f = ca.Function(
        "metanet_step", [rho, v, w, u, bind, d, down, ramp, beta],
        [ca.vertcat(*rho_n), ca.vertcat(*v_n), w_n, ca.vertcat(*[r[0] for r in rows]) if rows else ca.SX(0, 1)],
    )
    return f, np.array([r[1] for r in rows]), np.array([r[2] for r in rows])


class _BuiltWindow:
    def __init__(self, f_step: ca.Function, params: Params, k: int, constraints: ConstraintOptions,
                 cap_bounds: tuple[np.ndarray, np.ndarray]) -> None:
        n, m = params.n, params.n_controlled
        self.layout = _Layout(k, n, m)
        z_rho = ca.SX.sym("rho", n, k)  # column t = step t+1
        z_v = ca.SX.sym("v", n, k)
        z_w = ca.SX.sym("w", 1, k)
        kd = self.layout.kd
        z_u = ca.SX.sym("u", m, kd)  # column t = step t; the last step repeats the one before
        u_all = ca.horzcat(z_u, z_u[:, kd - 1]) if kd < k else z_u
        p_bind = ca.SX.sym("bind", m, kd)
        bind_all = ca.horzcat(p_bind, p_bind[:, kd - 1]) if kd < k else p_bind
        p_rho0, p_v0, p_w0 = ca.SX.sym("rho0", n), ca.SX.sym("v0", n), ca.SX.sym("w0")
        p_d, p_down = ca.SX.sym("d", 1, k), ca.SX.sym("down", 1, k)
        p_r, p_b = ca.SX.sym("ramp", n, k), ca.SX.sym("beta", n, k)
        p_uprev = ca.SX.sym("uprev", m)
        rho_prev = ca.horzcat(p_rho0, z_rho[:, :-1])
        v_prev = ca.horzcat(p_v0, z_v[:, :-1])
        w_prev = ca.horzcat(p_w0, z_w[:, :-1])
        rho_n, v_n, w_n, caps = f_step.map(k)(rho_prev, v_prev, w_prev, u_all, bind_all, p_d, p_down, p_r, p_b)
        caps = caps[:, :kd]
        dyn = ca.vertcat(z_rho - rho_n, z_v - v_n, z_w - w_n)  # column per step
        seg_veh = ca.DM(params.length_km * params.lanes)
        cost = params.step_h * (ca.sum1(ca.sum2(z_rho * ca.repmat(seg_veh, 1, k))) + ca.sum2(z_w))
        g = [ca.vec(dyn)]
        lbg_parts = [np.zeros(dyn.numel())]
        ubg_parts = [np.zeros(dyn.numel())]
        self.cap_rows = slice(dyn.numel(), dyn.numel() + caps.numel())  # in g, column-major (row, step)
        if caps.numel():
            g.append(ca.vec(caps))
            lbg_parts.append(np.tile(cap_bounds[0], kd))
            ubg_parts.append(np.tile(cap_bounds[1], kd))
        u_mat = z_u.T  # rows = steps
        self.temporal = has_temporal_rows(constraints)
        self.spatial = has_spatial_rows(constraints) and m > 1
        if self.temporal:
            prev = ca.vertcat(p_uprev.T, u_mat[:-1, :])
            g.append(ca.reshape((u_mat - prev).T, -1, 1))
        if self.spatial:
            g.append(ca.reshape((u_mat[:, :-1] - u_mat[:, 1:]).T, -1, 1))
        self.fixed_lbg = np.concatenate(lbg_parts)
        self.fixed_ubg = np.concatenate(ubg_parts)
        z = ca.vertcat(ca.vec(z_rho), ca.vec(z_v), ca.vec(z_w), ca.vec(z_u))
        pvec = ca.vertcat(p_rho0, p_v0, p_w0, ca.vec(p_d), ca.vec(p_down), ca.vec(p_r), ca.vec(p_b), p_uprev,
                          ca.vec(p_bind))
        self.nlp = {"x": z, "p": pvec, "f": cost, "g": ca.vertcat(*g)}
        self.params = params
        self._solvers: dict[tuple[int, float], Any] = {}

    def solver(self, limits: SolverLimits) -> Any:
        key = (limits.max_iter, limits.max_cpu_s)
        if key not in self._solvers:
            opts = ipopt_options(limits, objective_scale(self.params), prefix="ipopt.")
            self._solvers[key] = ca.nlpsol("window", "ipopt", self.nlp, opts)
        return self._solvers[key]


class CasadiWindowSolver:
    name = "casadi"

    def __init__(self, formulation: str = "cap-inequality", eps: float = SMOOTH_EPS) -> None:
        cap_mode(formulation)  # validates the name
        self.formulation = formulation
        self.eps = eps

    def _window(self, problem: WindowProblem) -> _BuiltWindow:
        return _cached_window(problem.params, problem.constraints, problem.steps, self.eps, self.formulation)

    def solve(self, problem: WindowProblem, start: WindowStart, limits: SolverLimits) -> WindowSolution:
        bw = self._window(problem)
        lay = bw.layout
        k, n, m, kd = lay.k, lay.n, lay.m, lay.kd
        p = problem.params
        exo = problem.exo
        u_prev = problem.u_prev if problem.u_prev is not None else np.zeros(m)
        p_fixed = np.concatenate([
            problem.rho0, problem.v0, [problem.w0], exo.demand, exo.rho_downstream,
            exo.ramp_inflow.ravel(), exo.split_ratio.ravel(), u_prev,
        ])  # (K, n) row-major = the column-major vec of the (n, K) parameter matrices
        u_lo, u_hi = decision_bounds(self.formulation, problem.constraints)
        lbx = lay.pack(np.zeros((k, n)), np.zeros((k, n)), np.zeros(k), np.full((kd, m), u_lo))
        ubx = lay.pack(np.full((k, n), p.rho_max), np.full((k, n), SPEED_UPPER_KMH), np.full(k, np.inf),
                       np.full((kd, m), u_hi))
        db = difference_bounds(problem.constraints, kd, m, problem.t_start, problem.u_prev is not None)
        lbg = [bw.fixed_lbg]
        ubg = [bw.fixed_ubg]
        if bw.temporal:
            assert db.temporal_lb is not None and db.temporal_ub is not None
            lbg.append(db.temporal_lb.ravel())
            ubg.append(db.temporal_ub.ravel())
        if bw.spatial:
            assert db.spatial_lb is not None and db.spatial_ub is not None
            lbg.append(db.spatial_lb.ravel())
            ubg.append(db.spatial_ub.ravel())
        args: dict[str, Any] = dict(lbx=lbx, ubx=ubx, lbg=np.concatenate(lbg), ubg=np.concatenate(ubg))
        binding = self.formulation == "binding-set"
        pattern = np.zeros((kd, m))
        if start.traj is not None:
            tr = start.traj
            if binding:
                pattern = start_pattern(p, tr.rho[:kd], start.u[:kd])
            decided = start_decision(self.formulation, p, tr.rho[:kd], start.u[:kd], pattern)
            args["x0"] = np.clip(lay.pack(tr.rho[1:], tr.v[1:], tr.w[1:], decided), lbx, ubx)
        solver = bw.solver(limits)
        t0 = time.perf_counter()

        def solve_once(new_pattern: np.ndarray | None, point: Any) -> Round:
            used = pattern if new_pattern is None else new_pattern
            if point is not None:
                args["x0"] = point
            out = solver(p=np.concatenate([p_fixed, used.ravel()]), **args)
            lam = np.asarray(out["lam_g"]).ravel()[bw.cap_rows]
            lam_cap = lam.reshape(kd, m) if binding else np.zeros((kd, m))
            return Round(float(out["f"]), dict(solver.stats()), used, lam_cap, np.asarray(out["x"]).ravel())

        best, total_iter = solve_in_rounds(solve_once, binding)
        seconds = time.perf_counter() - t0
        stats = {**best.stats, "iter_count": total_iter}
        f_best, z = best.objective, best.point
        rho, v, w, u = lay.unpack(z)
        return ipopt_solution(problem, stats, f_best, seconds, rho, v, w, expand_decisions(u, k))


#: built NLPs and their IPOPT instances, reused by every analysis of the same corridor in a process
#: (sweeps, workers, tests); keyed by parameter values, not object identity
_CACHE: dict[tuple[Any, ...], tuple[tuple[ca.Function, np.ndarray, np.ndarray], dict[int, _BuiltWindow]]] = {}
_CACHE_SIZE = 8


def _params_key(p: Params) -> tuple[Any, ...]:
    return tuple(
        np.asarray(v, dtype=float).tobytes() if isinstance(v, np.ndarray) else v for v in p.__dict__.values()
    )


def _cached_window(p: Params, c: ConstraintOptions, k: int, eps: float, formulation: str) -> _BuiltWindow:
    key = (_params_key(p), c.model_dump_json(), eps, formulation)
    entry = _CACHE.get(key)
    if entry is None:
        if len(_CACHE) >= _CACHE_SIZE:
            _CACHE.pop(next(iter(_CACHE)))
        entry = (one_step_function(p, c, eps, formulation), {})
        _CACHE[key] = entry
    (f_step, lb, ub), windows = entry
    if k not in windows:
        windows[k] = _BuiltWindow(f_step, p, k, c, (lb, ub))
    return windows[k]
