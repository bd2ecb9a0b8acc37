"""The window NLP condensed (single shooting): the screen's window solver (issue 30).

The multiple-shooting NLP of ``casadi_backend`` makes every state of the window a variable, solved with the
exact Hessian; this one keeps only the controls as variables, held over blocks of ``block_steps`` steps
aligned to the global step count, and runs METANET's ``step`` (the same one, smoothed by the symbolic ops)
forward inside the objective, so a window is a problem of a few hundred bounded variables, solved by IPOPT
with a limited-memory Hessian (L-BFGS). Each evaluation is one forward run of the window (and its adjoint),
no factorisation of a large KKT matrix.

What it gives up: the blocks post a limit for ``block_steps`` steps at a time (a hold of the screen's own,
whole multiples of the analysis's hold, so a hold is obeyed by construction), and L-BFGS stops near, not
at, a local optimum. The MPC driver judges its plan as every plan: re-simulated on the exact model against
the window's start plans, and the analysis's plan is re-simulated over the whole period before a number is
reported. The delay measure (TTS) is the objective; other measures are optimised by the multiple-shooting
windows (``ccong.analysis.screen``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
from scipy.optimize import Bounds, minimize
from threadpoolctl import threadpool_limits

from ccong.analysis.options import AnalysisOptions, SolverLimits
from ccong.interventions import interventions_of
from ccong.interventions.base import DifferenceRules
from ccong.model.metanet import Params
from ccong.optimize.casadi_backend import _params_key, one_step_function, set_blas_threads
from ccong.optimize.compiled import compiled
from ccong.optimize.constraints import difference_bounds
from ccong.optimize.formulation import free_speed
from ccong.optimize.window import WindowProblem, WindowSolution, WindowStart, ipopt_solution
from ccong.optimize.window_controls import WindowControl, max_ramp_queue, window_controls

#: the screen's control block, steps (100 s at 10 s steps): measured on the synthetic bottleneck at peak
#: 5500 with Np 60 / Nc 30, blocks of 10 steps reached CC 54.10 % against 53.66 % with blocks of 5 in
#: the same iteration budget (fewer, better-scaled variables for L-BFGS); docs/results/screen.md
BLOCK_STEPS = 10
#: L-BFGS iterations per window solve (measured at peaks 5100 and 6500: 50 kept CC within 0.1 points of
#: 100 iterations; 30 lost 47 points at 6500); the window's point at the budget is judged like any plan
MAX_ITER = 50
TOL = 1e-6
ACCEPTABLE_TOL = 1e-6
ACCEPTABLE_ITER = 15
#: the smoothing of sm(a, b) in the condensed windows, (km/h)^2 and (veh/h)^2: sqrt(eps)/2 = 0.5 off the exact
#: minimum at a tie. The paper's 1e-4 is nearly a kink, on which L-BFGS stalled: at peak 6000 the windows with
#: eps 1e-4 reached CC 4.2 % against 55.46 % with eps 1 (full MPC 55.36 %); the plan is re-simulated on the exact model
CONDENSED_EPS = 1.0
#: L-BFGS memory (IPOPT's default 6 converged slower on the jam windows of peak 6000)
LBFGS_HISTORY = 20
#: the window optimizer where a window has bounds only (no rule rows, no queue rows): "lbfgsb" = scipy's
#: L-BFGS-B on the compiled value and gradient (its iterations cost ~0.05 ms besides the function, IPOPT's
#: limited-memory iterations ~1 ms here); "ipopt" = the windows before (kept selectable, the baseline)
OPTIMIZERS = ("lbfgsb", "ipopt")
WINDOW_OPTIMIZER = "lbfgsb"
LBFGSB_ITER = 50
LBFGSB_FTOL = 1e-12
LBFGSB_STOPPED = "Stopped_By_Budget_Or_Line_Search"


def block_steps_for(options: AnalysisOptions, n_c: int) -> int:
    """The control block: ``BLOCK_STEPS``, rounded to a whole number of hold blocks (a hold of H steps
    posts at multiples of H; a block of kH steps changes only there), and dividing the control horizon so
    that every window starts on a block boundary. With a temporal bound (S per step) a block is one hold
    block (or one step): a longer block could change only once per block, by S, and its limits would ramp
    k times slower than the rule allows (at S = 2 km/h per step, blocks of 10 steps left CC 1.1 % where
    one-step blocks reached 54.0 %, peak 5500)."""
    rules = [kind.rules(options) for kind in interventions_of(options.interventions)]
    hold = max([r.hold_steps for r in rules if r.hold_steps] or [1])
    if any(r.max_temporal_step is not None for r in rules):
        return hold if n_c % hold == 0 else 1
    block = max(hold, BLOCK_STEPS // hold * hold)
    while n_c % block and block > hold:
        block -= hold
    return block if n_c % block == 0 else hold


@dataclass
class _Built:
    """One window length's condensed NLP and its IPOPT solver."""

    controls: list[WindowControl]
    blocks: int
    block: int
    solver: Any
    states: ca.Function  # (x0, decisions, exogenous) -> states of steps 1..K
    cost: ca.Function  # (x0, decisions, exogenous) -> the window's TTS, veh-h
    queue_rows: bool
    #: (vec(decisions), x0, exogenous) -> (TTS, its gradient), compiled: the bound-only windows' L-BFGS-B
    value_and_gradient: ca.Function | None = None


def _exogenous_matrix(problem: WindowProblem) -> np.ndarray:
    exo = problem.exo
    return np.column_stack([exo.demand, exo.rho_downstream, exo.ramp_inflow, exo.split_ratio, exo.ramp_demand]).T


def _build(p: Params, options: AnalysisOptions, k: int, block: int, eps: float, max_iter: int,
           optimizer: str) -> _Built:
    controls = window_controls(interventions_of(options.interventions), p, options, "smooth")
    f_step, _, _, _ = one_step_function(p, options, eps, "smooth", controls)
    n, r = p.n, p.n_ramps
    nx, ne = 2 * n + 1 + r, 2 + 2 * n + r
    sizes = [c.size for c in controls]
    x, e = ca.SX.sym("x", nx), ca.SX.sym("e", ne)
    u = [ca.SX.sym(c.kind.key, c.size) for c in controls]
    out = f_step(x[:n], x[n:2 * n], x[2 * n], x[2 * n + 1:], *u, ca.SX.zeros(max(p.n_controlled, 0)),
                 e[0], e[1], e[2:2 + n], e[2 + n:2 + 2 * n], e[2 + 2 * n:])
    one = ca.Function("condensed_step", [x, ca.vertcat(*u), e], [ca.vertcat(*out[:4])])
    blocks = -(-k // block)
    expand = np.zeros((blocks, k))
    for t in range(k):
        expand[t // block, t] = 1.0
    z = ca.MX.sym("z", sum(sizes), blocks)  # column b = block b, rows = the controls' elements in order
    x0, ex = ca.MX.sym("x0", nx), ca.MX.sym("E", ne, k)
    states = one.mapaccum("window", k)(x0, ca.mtimes(z, ca.DM(expand)), ex)  # (nx, K): steps 1..K
    rho, w, wr = states[:n, :], states[2 * n, :], states[2 * n + 1:, :]
    # model.simulate.total_time_spent over the window's (column-per-step) states: the same sum, written on MX
    # matrices (tests/unit/test_screen.py checks the two equal)
    seg = ca.DM(p.length_km * p.lanes).T
    cost = p.step_h * (ca.sum2(ca.mtimes(seg, rho)) + ca.sum2(w) + (ca.sum1(ca.sum2(wr)) if r else 0))
    g: list[ca.MX] = []
    prev = ca.MX.sym("prev", sum(sizes))
    at = 0
    for c, size in zip(controls, sizes, strict=True):
        zc, pc = z[at:at + size, :], prev[at:at + size]
        at += size
        rules = _block_rules(c.rules)
        if rules.temporal_rows:
            g.append(ca.vec(zc - ca.horzcat(pc, zc[:, :-1])))
        if rules.spatial_rows and size > 1:
            g.append(ca.vec(zc[:-1, :] - zc[1:, :]))
    queue_rows = bool(r) and bool(np.isfinite(max_ramp_queue(p, options)).any())
    if queue_rows:
        g.append(ca.vec(wr))
    nlp: dict[str, Any] = {"x": ca.vec(z), "p": ca.vertcat(x0, ca.vec(ex), prev), "f": cost,
                           "g": ca.vertcat(*g) if g else ca.MX(0, 1)}
    opts: dict[str, Any] = {
        "ipopt.hessian_approximation": "limited-memory", "ipopt.limited_memory_max_history": LBFGS_HISTORY,
        "ipopt.tol": TOL, "ipopt.acceptable_tol": ACCEPTABLE_TOL, "ipopt.acceptable_iter": ACCEPTABLE_ITER,
        "ipopt.max_iter": max_iter, "ipopt.print_level": 0, "ipopt.sb": "yes", "ipopt.linear_solver": "mumps",
        "print_time": False, "error_on_fail": False}
    solver = ca.nlpsol("condensed_window", "ipopt", nlp, opts)
    fg = None
    if optimizer == "lbfgsb" and not g:
        zv = ca.vec(z)
        fg = compiled(ca.Function(f"condensed_fg_{k}", [zv, x0, ex], [cost, ca.gradient(cost, zv)]))
    return _Built(controls, blocks, block, solver, ca.Function("states", [x0, z, ex], [states]),
                  ca.Function("cost", [x0, z, ex], [cost]), queue_rows, fg)


_BLAS_LIMITED: list[Any] = []


def _one_blas_thread() -> None:
    """scipy's and numpy's BLAS on one thread in this process, once: L-BFGS-B's vector operations are tiny,
    and OpenBLAS's threads only spun another core and changed the summation order (CC 54.2923 % against
    54.2856 % on one thread at peak 5500), so a result must not depend on the machine's core count."""
    if not _BLAS_LIMITED:
        _BLAS_LIMITED.append(threadpool_limits(limits=1, user_api="blas"))


def _lbfgsb(fg: ca.Function, z0: np.ndarray, lo: np.ndarray, hi: np.ndarray, x0: np.ndarray, ex: np.ndarray,
            max_iter: int) -> tuple[np.ndarray, float, dict[str, Any]]:
    """A bound-only window by scipy's L-BFGS-B on the compiled value and gradient. Returns the point, its
    (smoothed) TTS and IPOPT-like stats. L-BFGS-B never returns a point worse than its start; a stop by its
    iteration budget or in a line search is ``LBFGSB_STOPPED`` (judged like any plan by the MPC driver)."""
    _one_blas_thread()

    def value_and_gradient(z: np.ndarray) -> tuple[float, np.ndarray]:
        f, g = fg(z, x0, ex)
        return float(f), np.asarray(g).ravel()

    res = minimize(value_and_gradient, z0, jac=True, method="L-BFGS-B", bounds=Bounds(lo, hi),
                   options={"maxiter": max_iter, "maxcor": LBFGS_HISTORY, "ftol": LBFGSB_FTOL, "gtol": TOL})
    status = "Solve_Succeeded" if res.success else LBFGSB_STOPPED
    if not np.all(np.isfinite(res.x)) or not np.isfinite(res.fun):
        status = "Invalid_Number_Detected"
    return np.asarray(res.x, dtype=float), float(res.fun), {
        "return_status": status, "iter_count": int(res.nit), "message": str(res.message)}


def _block_rules(rules: DifferenceRules) -> DifferenceRules:
    """The rules between blocks: a hold is met by the blocks themselves; a temporal bound applies to each
    block's change (made in one step), a spatial bound to each block."""
    return DifferenceRules(None, rules.max_temporal_step, rules.max_spatial_step)


_CACHE: dict[tuple[Any, ...], _Built] = {}
_CACHE_SIZE = 16


class CondensedWindowSolver:
    """A ``WindowSolver`` of the condensed window NLP (``block_steps`` per control block)."""

    name = "casadi-condensed"
    profile = "fast"  # the free-flow screen of the MPC driver applies (``optimize.ipopt.SCREENS_FREE_FLOW``)

    def __init__(self, block_steps: int = BLOCK_STEPS, eps: float = CONDENSED_EPS, max_iter: int = MAX_ITER,
                 optimizer: str = WINDOW_OPTIMIZER, lbfgsb_iter: int = LBFGSB_ITER) -> None:
        if optimizer not in OPTIMIZERS:
            raise ValueError(f"optimizer {optimizer!r}: use one of {', '.join(OPTIMIZERS)}")
        self.block_steps = block_steps
        self.eps = eps
        self.max_iter = max_iter
        self.optimizer = optimizer
        self.lbfgsb_iter = lbfgsb_iter

    def _built(self, problem: WindowProblem) -> _Built:
        opts = problem.options
        key = (_params_key(problem.params), opts.model_dump_json(exclude={"np", "nc", "fidelity"}), problem.steps,
               self.block_steps, self.eps, self.max_iter, self.optimizer)
        built = _CACHE.get(key)
        if built is None:
            if len(_CACHE) >= _CACHE_SIZE:
                _CACHE.pop(next(iter(_CACHE)))
            built = _CACHE[key] = _build(problem.params, opts, problem.steps, self.block_steps, self.eps, self.max_iter,
                                         self.optimizer)
        return built

    def solve(self, problem: WindowProblem, start: WindowStart, limits: SolverLimits) -> WindowSolution:
        b = self._built(problem)
        p, s0, k = problem.params, problem.start, problem.steps
        x0 = np.concatenate([s0.rho, s0.v, [s0.w], np.asarray(s0.ramp_queue, dtype=float)])
        ex = _exogenous_matrix(problem)
        prev_parts, lo, hi, z0 = [], [], [], []
        for c in b.controls:
            before = problem.previous_of(c.kind)
            d_lo, d_hi = c.decision_bounds()
            prev_parts.append(before if before is not None else np.zeros(c.size))
            lo.append(np.tile(np.asarray(d_lo, float).reshape(-1, 1), (1, b.blocks)))
            hi.append(np.tile(np.asarray(d_hi, float).reshape(-1, 1), (1, b.blocks)))
            values = np.asarray(start.plan[c.kind.input], float)[::b.block][:b.blocks]
            if c.caps_speed:  # a limit above V(rho) has no gradient in sm(V, u): start from the cap's edge
                values = np.minimum(values, free_speed(p, np.atleast_2d(s0.rho))[0])
            z0.append(values.T)
        lbx, ubx = np.vstack(lo).ravel(order="F"), np.vstack(hi).ravel(order="F")
        lbg, ubg = self._row_bounds(problem, b)
        z_start = np.clip(np.vstack(z0).ravel(order="F"), lbx, ubx)
        t0 = time.perf_counter()
        if b.value_and_gradient is not None:
            z_vec, objective, stats = _lbfgsb(b.value_and_gradient, z_start, lbx, ubx, x0, ex, self.lbfgsb_iter)
        else:
            set_blas_threads(1)
            out = b.solver(x0=z_start, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg,
                           p=np.concatenate([x0, ex.ravel(order="F"), *prev_parts]))
            stats = dict(b.solver.stats())
            z_vec, objective = np.asarray(out["x"]).ravel(), float(out["f"])
        seconds = time.perf_counter() - t0
        z = z_vec.reshape((-1, b.blocks), order="F")
        states = np.asarray(b.states(x0, z, ex))  # (nx, K)
        n, r = p.n, p.n_ramps
        plan, at = {}, 0
        for c in b.controls:
            per_step = np.repeat(z[at:at + c.size, :].T, b.block, axis=0)[:k]
            at += c.size
            plan[c.kind.input] = c.entry.plan_from_decision(c, per_step)
        st = (states[:n].T, states[n:2 * n].T, states[2 * n], states[2 * n + 1:].T.reshape(k, r))
        solution = ipopt_solution(problem, stats, objective, seconds, st, plan)
        if solution.status in ("Maximum_Iterations_Exceeded", LBFGSB_STOPPED):
            # the screen's stopping rule is its iteration budget, so its point counts as converged (the status
            # keeps IPOPT's words); the MPC driver judges it like any plan, on the exact model against the
            # window's start plans
            solution.outcome = "acceptable"
        return solution

    def _row_bounds(self, problem: WindowProblem, b: _Built) -> tuple[np.ndarray, np.ndarray]:
        lbg: list[np.ndarray] = []
        ubg: list[np.ndarray] = []
        for c in b.controls:
            rules = _block_rules(c.rules)
            before = problem.previous_of(c.kind)
            db = difference_bounds(rules, b.blocks, c.size, problem.t_start, before is not None)
            if db.temporal_lb is not None and db.temporal_ub is not None:
                lbg.append(db.temporal_lb.ravel())  # (blocks, size) row-major = the column-major vec of (size, blocks)
                ubg.append(db.temporal_ub.ravel())
            if db.spatial_lb is not None and db.spatial_ub is not None and c.size > 1:
                lbg.append(db.spatial_lb.ravel())
                ubg.append(db.spatial_ub.ravel())
        if b.queue_rows:
            cap = max_ramp_queue(problem.params, problem.options)
            lbg.append(np.zeros(problem.steps * len(cap)))
            ubg.append(np.tile(cap, problem.steps))
        if not lbg:
            return np.zeros(0), np.zeros(0)
        return np.concatenate(lbg), np.concatenate(ubg)

