"""The window NLP condensed (single shooting): the screen's window solver (issue 30).

The multiple-shooting NLP of ``casadi_backend`` makes every state of the window a variable, solved with the
exact Hessian; this one keeps only the controls as variables, held over blocks of ``block_steps`` steps
aligned to the global step count, and runs METANET's ``step`` (the same one, smoothed by the symbolic ops)
forward inside the objective, so a window is a problem of a few hundred bounded variables. Where it has
bounds only (no posting rule rows, no ramp queue limit) scipy's L-BFGS-B solves it on the window's value and
gradient compiled to machine code (``ccong.optimize.compiled``); otherwise IPOPT with a limited-memory Hessian.
Each evaluation is one forward run of the window (and its adjoint), no factorisation of a large KKT matrix.

What it gives up: the blocks post a limit for ``block_steps`` steps at a time (a hold of the screen's own,
whole multiples of the analysis's hold, so a hold is obeyed by construction), and L-BFGS stops near, not
at, a local optimum. The MPC driver judges its plan as every plan: re-simulated on the exact model against
the window's start plans, and the analysis's plan is re-simulated over the whole period before a number is
reported. The delay measure (TTS) is the objective; other measures are optimised by the multiple-shooting
windows (``ccong.analysis.screen``).

The parameters a calibration fits per day (``FITTED``) are inputs of the window functions, not constants
in them, and a window shorter than the prediction horizon (the period's last ones) is the horizon's window
with its later steps weighted 0: so one compiled function serves every window of every day of a corridor
(``ccong.optimize.compiled`` keeps it on disk).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
from scipy.optimize import Bounds, minimize

from ccong.analysis.options import AnalysisOptions, SolverLimits
from ccong.interventions import interventions_of
from ccong.interventions.base import DifferenceRules
from ccong.model.metanet import Params
from ccong.model.ops import as_objects
from ccong.optimize.casadi_backend import _params_key, one_step_function, set_blas_threads
from ccong.optimize.compiled import compiled
from ccong.optimize.constraints import difference_bounds
from ccong.optimize.formulation import free_speed
from ccong.optimize.threads import one_blas_thread
from ccong.optimize.window import WindowProblem, WindowSolution, WindowStart, ipopt_solution
from ccong.optimize.window_controls import WindowControl, max_ramp_queue, window_controls

#: the screen's control block, steps (50 s at 10 s steps). Measured with the L-BFGS-B windows (2026-12-24, Np 60 /
#: Nc 30), CC against the full MPC: blocks of 5 on I-24 11/30 -0.77 points (10: -1.44, 2: -0.40), on the three
#: generated I-24-like days the screen missed most with 10 (-2.49, -2.36, -2.27) -1.89, -1.60, -0.98 (2: -0.84,
#: -1.27, -1.66), the peaks 5100/5500/6000/6500 +0.17/+0.05/+0.08/-0.33 (10: +0.14/-0.08/-0.09/+0.09), at about
#: the cost of 10 (2: 15-20 % more). With IPOPT's limited-memory windows 10 had been better (peak 5500: 54.10
#: against 53.66 % with 5); docs/results/screen.md
BLOCK_STEPS = 5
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
#: the parameters a calibration fits (``calibration``): inputs of the window functions, so one function
#: (compiled once) serves every calibrated day of a corridor; the geometry and the ramps are its structure
FITTED = ("v_free_kmh", "rho_cr", "alpha", "tau_h", "nu_km2_h", "kappa", "capacity_veh_h_lane", "rho_max")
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
    """One window length's condensed NLP: its IPOPT solver (None where the windows are L-BFGS-B's), its
    states and cost, and the horizon's compiled value and gradient for the bound-only windows."""

    controls: list[WindowControl]
    blocks: int
    block: int
    solver: Any
    states: ca.Function  # (x0, decisions, exogenous, fitted) -> states of steps 1..K
    cost: ca.Function  # (x0, decisions, exogenous, fitted) -> the window's TTS, veh-h
    queue_rows: bool
    #: (vec(decisions), x0, exogenous, fitted, step weights) -> (TTS, its gradient) over the prediction
    #: horizon's steps, compiled: the bound-only windows' L-BFGS-B (a shorter window weights its later steps 0)
    value_and_gradient: ca.Function | None = None
    horizon_blocks: int = 0


def fitted_values(p: Params) -> np.ndarray:
    """The fitted parameters of ``p`` as one vector, in ``FITTED`` order."""
    return np.concatenate([np.ravel(np.asarray(getattr(p, name), dtype=float)) for name in FITTED])


def _symbolic_params(p: Params) -> tuple[Params, ca.SX]:
    """``p`` with each fitted parameter a CasADi symbol of its shape, and the vector of those symbols."""
    symbols: list[ca.SX] = []
    replaced: dict[str, Any] = {}
    for name in FITTED:
        shape = np.shape(getattr(p, name))
        sym = ca.SX.sym(name, int(np.prod(shape)) if shape else 1)
        symbols.append(sym)
        replaced[name] = sym if not shape else as_objects(ca.vertsplit(sym)).reshape(shape)
    return p.replace(**replaced), ca.vertcat(*symbols)


def _structure_key(p: Params) -> tuple[Any, ...]:
    """What a window function depends on besides its inputs: the corridor's geometry and ramps, the fitted
    parameters' shapes (not their values)."""
    return _params_key(p.replace(**{name: np.shape(getattr(p, name)) for name in FITTED}))


def _exogenous_matrix(problem: WindowProblem) -> np.ndarray:
    exo = problem.exo
    return np.column_stack([exo.demand, exo.rho_downstream, exo.ramp_inflow, exo.split_ratio, exo.ramp_demand]).T


def _window(one: ca.Function, nx: int, ne: int, n_fit: int, n_dec: int, k: int, block: int
            ) -> tuple[ca.MX, ca.MX, ca.MX, ca.MX, ca.MX, np.ndarray]:
    """The window's MX graph: decisions z (one column per block), start x0, exogenous E (a column per step),
    fitted parameters; returns them, the states of steps 1..K and the (blocks, K) map of blocks to steps."""
    blocks = -(-k // block)
    expand = np.zeros((blocks, k))
    for t in range(k):
        expand[t // block, t] = 1.0
    z = ca.MX.sym("z", n_dec, blocks)  # column b = block b, rows = the controls' elements in order
    x0, ex, fit = ca.MX.sym("x0", nx), ca.MX.sym("E", ne, k), ca.MX.sym("fit", n_fit)
    states = one.mapaccum("window", k)(x0, ca.mtimes(z, ca.DM(expand)), ex, ca.repmat(fit, 1, k))  # (nx, K)
    return z, x0, ex, fit, states, expand


def _build(p: Params, options: AnalysisOptions, k: int, block: int, eps: float, max_iter: int,
           optimizer: str, horizon: int | None = None) -> _Built:
    controls = window_controls(interventions_of(options.interventions), p, options, "smooth")
    p_sym, fit_sym = _symbolic_params(p)
    f_step, _, _, _ = one_step_function(p_sym, options, eps, "smooth", controls, (fit_sym,))
    n, r = p.n, p.n_ramps
    nx, ne, n_fit = 2 * n + 1 + r, 2 + 2 * n + r, int(fit_sym.numel())
    sizes = [c.size for c in controls]
    x, e, th = ca.SX.sym("x", nx), ca.SX.sym("e", ne), ca.SX.sym("th", n_fit)
    u = [ca.SX.sym(c.kind.key, c.size) for c in controls]
    out = f_step(x[:n], x[n:2 * n], x[2 * n], x[2 * n + 1:], *u, ca.SX.zeros(max(p.n_controlled, 0)),
                 e[0], e[1], e[2:2 + n], e[2 + n:2 + 2 * n], e[2 + 2 * n:], th)
    one = ca.Function("condensed_step", [x, ca.vertcat(*u), e, th], [ca.vertcat(*out[:4])])
    seg = ca.DM(p.length_km * p.lanes).T

    def time_spent(states: ca.MX) -> ca.MX:
        # model.simulate.total_time_spent per step over the (column-per-step) states: the same sum, written
        # on MX matrices (tests/unit/test_screen.py checks the two equal)
        per = ca.mtimes(seg, states[:n, :]) + states[2 * n, :]
        queued = ca.sum1(states[2 * n + 1:, :]) if r else 0
        return p.step_h * (per + queued)

    z, x0, ex, fit, states, expand = _window(one, nx, ne, n_fit, sum(sizes), k, block)
    blocks = expand.shape[0]
    cost = ca.sum2(time_spent(states))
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
        g.append(ca.vec(states[2 * n + 1:, :]))
    fg, horizon_blocks, solver = None, 0, None
    if optimizer == "lbfgsb" and not g:
        # the prediction horizon's window, its steps weighted (1 inside this window, 0 after): one function
        # for every window length, compiled once per corridor
        kh = max(horizon or k, k)
        zh, x0h, exh, fith, states_h, expand_h = _window(one, nx, ne, n_fit, sum(sizes), kh, block)
        weights = ca.MX.sym("weights", kh)
        cost_h = ca.mtimes(time_spent(states_h), weights)
        zv = ca.vec(zh)
        fg = compiled(ca.Function(f"condensed_fg_{kh}", [zv, x0h, exh, fith, weights],
                                  [cost_h, ca.gradient(cost_h, zv)]))
        horizon_blocks = expand_h.shape[0]
    else:
        nlp: dict[str, Any] = {"x": ca.vec(z), "p": ca.vertcat(x0, ca.vec(ex), prev, fit), "f": cost,
                               "g": ca.vertcat(*g) if g else ca.MX(0, 1)}
        opts: dict[str, Any] = {
            "ipopt.hessian_approximation": "limited-memory", "ipopt.limited_memory_max_history": LBFGS_HISTORY,
            "ipopt.tol": TOL, "ipopt.acceptable_tol": ACCEPTABLE_TOL, "ipopt.acceptable_iter": ACCEPTABLE_ITER,
            "ipopt.max_iter": max_iter, "ipopt.print_level": 0, "ipopt.sb": "yes", "ipopt.linear_solver": "mumps",
            "print_time": False, "error_on_fail": False}
        solver = ca.nlpsol("condensed_window", "ipopt", nlp, opts)
    return _Built(controls, blocks, block, solver, ca.Function("states", [x0, z, ex, fit], [states]),
                  ca.Function("cost", [x0, z, ex, fit], [cost]), queue_rows, fg, horizon_blocks)


def _lbfgsb(fg: ca.Function, z0: np.ndarray, lo: np.ndarray, hi: np.ndarray, max_iter: int,
            *inputs: np.ndarray) -> tuple[np.ndarray, float, dict[str, Any]]:
    """A bound-only window by scipy's L-BFGS-B on the compiled value and gradient ``fg(z, *inputs)``. Returns
    the point, its (smoothed) TTS and IPOPT-like stats. L-BFGS-B never returns a point worse than its start; a
    stop by its iteration budget or in a line search is ``LBFGSB_STOPPED`` (judged like any plan by the MPC
    driver). BLAS is on one thread already (``ccong.optimize.threads``, when the solver was made)."""

    def value_and_gradient(z: np.ndarray) -> tuple[float, np.ndarray]:
        f, g = fg(z, *inputs)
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
        if optimizer == "lbfgsb":
            one_blas_thread()

    def prepare(self, problem: WindowProblem) -> None:
        """Build (and compile) the window functions of ``problem``'s corridor and length ahead of a solve."""
        self._built(problem)

    def _built(self, problem: WindowProblem) -> _Built:
        opts = problem.options
        horizon = opts.horizons[0]
        key = (_structure_key(problem.params), opts.model_dump_json(exclude={"np", "nc", "fidelity"}), problem.steps,
               horizon, self.block_steps, self.eps, self.max_iter, self.optimizer)
        built = _CACHE.get(key)
        if built is None:
            if len(_CACHE) >= _CACHE_SIZE:
                _CACHE.pop(next(iter(_CACHE)))
            built = _CACHE[key] = _build(problem.params, opts, problem.steps, self.block_steps, self.eps, self.max_iter,
                                         self.optimizer, horizon)
        return built

    def solve(self, problem: WindowProblem, start: WindowStart, limits: SolverLimits) -> WindowSolution:
        b = self._built(problem)
        p, s0, k = problem.params, problem.start, problem.steps
        # this day's controls (their bounds are this day's); the built window has the corridor's structure
        controls = window_controls(interventions_of(problem.options.interventions), p, problem.options, "smooth")
        x0 = np.concatenate([s0.rho, s0.v, [s0.w], np.asarray(s0.ramp_queue, dtype=float)])
        ex, fit = _exogenous_matrix(problem), fitted_values(p)
        prev_parts, lo, hi, z0 = [], [], [], []
        for c in controls:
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
        z_start = np.clip(np.vstack(z0).ravel(order="F"), lbx, ubx)
        t0 = time.perf_counter()
        if b.value_and_gradient is not None:
            z_vec, objective, stats = self._solve_bound_only(b, z_start, lbx, ubx, x0, ex, fit)
        else:
            lbg, ubg = self._row_bounds(problem, b)
            set_blas_threads(1)
            out = b.solver(x0=z_start, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg,
                           p=np.concatenate([x0, ex.ravel(order="F"), *prev_parts, fit]))
            stats = dict(b.solver.stats())
            z_vec, objective = np.asarray(out["x"]).ravel(), float(out["f"])
        seconds = time.perf_counter() - t0
        z = z_vec.reshape((-1, b.blocks), order="F")
        states = np.asarray(b.states(x0, z, ex, fit))  # (nx, K)
        n, r = p.n, p.n_ramps
        plan, at = {}, 0
        for c in controls:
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

    def _solve_bound_only(self, b: _Built, z_start: np.ndarray, lbx: np.ndarray, ubx: np.ndarray, x0: np.ndarray,
                          ex: np.ndarray, fit: np.ndarray) -> tuple[np.ndarray, float, dict[str, Any]]:
        """The window as the prediction horizon's window: its steps after this window's weighted 0, its
        exogenous series held at their last value there, its blocks after this window's fixed (no gradient)."""
        assert b.value_and_gradient is not None
        k = ex.shape[1]
        kh = int(b.value_and_gradient.size_in(2)[1])
        extra = b.horizon_blocks - b.blocks
        n_dec = len(z_start) // b.blocks
        ex_h = np.hstack([ex, np.repeat(ex[:, -1:], kh - k, axis=1)]) if kh > k else ex
        weights = np.concatenate([np.ones(k), np.zeros(kh - k)])
        tail = np.tile(z_start[-n_dec:], extra)
        z_h, lo_h, hi_h = (np.concatenate([v, tail]) for v in (z_start, lbx, ubx))
        z_vec, objective, stats = _lbfgsb(b.value_and_gradient, z_h, lo_h, hi_h, self.lbfgsb_iter,
                                          x0, ex_h, fit, weights)
        return z_vec[:len(z_start)], objective, stats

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

