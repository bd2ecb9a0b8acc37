"""The window NLP in CasADi: built once per window length with the window's data as parameters,
re-solved per window by IPOPT (exact Hessian, multiple shooting: every state is a variable).

The decision vector z holds the states of steps 1..K (densities, speeds, origin queue, ramp queues) and
then, for each selected control kind in registry order, its decisions of the K - 1 decision steps. The
parameter vector holds the measured state, the window's series, each control's value applied just before
the window, and the speed limits' binding pattern (binding-set)."""

from __future__ import annotations

import ctypes
import os
import time
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from ccong.analysis.options import AnalysisOptions, SolverLimits
from ccong.interventions import CONTROLS, interventions_of
from ccong.measures import measure_of
from ccong.model.metanet import Params, State, StepExogenous, step
from ccong.model.ops import SMOOTH_EPS, as_objects, casadi_ops
from ccong.model.simulate import Trajectory
from ccong.optimize.constraints import difference_bounds
from ccong.optimize.formulation import (
    Round,
    cap_mode,
    decision_steps,
    solve_in_rounds,
)
from ccong.optimize.ipopt import (
    BLAS_THREADS,
    cold_profile,
    ipopt_options,
    objective_scale,
    profile_options,
    solver_profile,
    warm_profile,
)
from ccong.optimize.window import (
    WindowProblem,
    WindowSolution,
    WindowStart,
    ipopt_solution,
    outcome_of,
)
from ccong.optimize.window_controls import WindowControl, max_ramp_queue, window_controls

#: states stay inside these bounds (speeds in km/h); never active at a sensible optimum
SPEED_UPPER_KMH = 250.0


@dataclass
class _Layout:
    """Where each quantity sits in the decision vector z (rows = steps)."""

    k: int
    n: int
    r: int
    sizes: tuple[int, ...]  # decisions per step of each control, in order

    @property
    def kd(self) -> int:
        return decision_steps(self.k)

    def unpack(self, z: np.ndarray) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], list[np.ndarray]]:
        """Split z into ((K, n) densities, speeds, (K,) origin queue, (K, r) ramp queues) and the (kd, m)
        decisions of each control."""
        k, n, r = self.k, self.n, self.r
        at = 0

        def take(size: int, shape: tuple[int, ...]) -> np.ndarray:
            nonlocal at
            out = z[at : at + size].reshape(shape)
            at += size
            return out

        rho = take(k * n, (k, n))
        v = take(k * n, (k, n))
        w = take(k, (k,))
        wr = take(k * r, (k, r))
        decisions = [take(self.kd * m, (self.kd, m)) for m in self.sizes]
        return (rho, v, w, wr), decisions

    def pack(self, states: tuple[np.ndarray, ...], decisions: list[np.ndarray]) -> np.ndarray:
        return np.concatenate([np.ravel(x) for x in (*states, *decisions)])


def _objects(x: ca.SX) -> np.ndarray:
    return as_objects(ca.vertsplit(x))


def one_step_function(
    params: Params, options: AnalysisOptions, eps: float, formulation: str, controls: list[WindowControl],
    extra_inputs: tuple[ca.SX, ...] = (),
) -> tuple[ca.Function, np.ndarray, np.ndarray, int]:
    """METANET's ``step`` traced once into a CasADi function of (state, decisions, pattern, exogenous
    inputs); it returns the next state and the formulation's rows (with their bounds), the speed limits'
    cap rows first (their count is returned for the binding-set multipliers). Windows of any length call
    it per step, so the Python-level expression building happens once per scenario. ``extra_inputs``: the
    symbols of any symbolic entries of ``params`` (the screen's fitted parameters), last inputs."""
    n, r, m = params.n, params.n_ramps, params.n_controlled
    rho, v, w, wr = ca.SX.sym("rho", n), ca.SX.sym("v", n), ca.SX.sym("w"), ca.SX.sym("wr", r)
    decided = [ca.SX.sym(c.kind.key, c.size) for c in controls]
    bind = ca.SX.sym("bind", max(m, 0))
    d, down = ca.SX.sym("d"), ca.SX.sym("down")
    ramp, beta, rd = ca.SX.sym("ramp", n), ca.SX.sym("beta", n), ca.SX.sym("rd", r)
    ops = casadi_ops(cap_mode(formulation), controls_meter_mode(controls))
    ops.eps = eps
    ops.binding = _objects(bind)
    state = State(_objects(rho), _objects(v), w, _objects(wr))
    inputs = {c.kind.input: _objects(x) for c, x in zip(controls, decided, strict=True)}
    nxt, _ = step(ops, params, state, inputs, StepExogenous(d, down, _objects(ramp), _objects(beta), _objects(rd)))
    rows: list[tuple[Any, float, float]] = []
    n_cap = 0
    for c in controls:
        mine = c.rows(ops)
        if c.caps_speed:
            n_cap = len(mine)
        rows += mine
    f = ca.Function(
        "metanet_step", [rho, v, w, wr, *decided, bind, d, down, ramp, beta, rd, *extra_inputs],
        [ca.vertcat(*nxt.rho), ca.vertcat(*nxt.v), nxt.w, ca.vertcat(*nxt.ramp_queue) if r else ca.SX(0, 1),
         ca.vertcat(*[row[0] for row in rows]) if rows else ca.SX(0, 1)],
    )
    return f, np.array([row[1] for row in rows]), np.array([row[2] for row in rows]), n_cap


def controls_meter_mode(controls: list[WindowControl]) -> str:
    modes = [c.meter_mode for c in controls if c.meter_mode is not None]
    return modes[0] if modes else "smooth"


@dataclass
class _WindowSymbols:
    """The window NLP's symbols: the decided states (column t = step t + 1) and each control's decisions
    (column t = decision step t), and the parameters (the measured state, the window's series, each
    control's value applied just before the window, the speed limits' binding pattern)."""

    rho: ca.SX  # (n, K)
    v: ca.SX
    w: ca.SX  # (1, K)
    wr: ca.SX  # (r, K)
    decisions: list[ca.SX]  # (size, kd) per control
    bind: ca.SX  # (m, kd)
    rho0: ca.SX
    v0: ca.SX
    w0: ca.SX
    wr0: ca.SX
    demand: ca.SX  # (1, K)
    down: ca.SX
    ramp: ca.SX  # (n, K)
    beta: ca.SX
    ramp_demand: ca.SX  # (r, K)
    previous: list[ca.SX]  # (size,) per control

    @property
    def states(self) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
        return self.rho, self.v, self.w, self.wr

    @property
    def initial(self) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
        return self.rho0, self.v0, self.w0, self.wr0

    def z(self) -> ca.SX:
        """The decision vector, in :class:`_Layout`'s order."""
        return ca.vertcat(*[ca.vec(x) for x in (*self.states, *self.decisions)])

    def p(self) -> ca.SX:
        """The parameter vector, in the order ``CasadiWindowSolver.solve`` fills it."""
        return ca.vertcat(*self.initial, ca.vec(self.demand), ca.vec(self.down), ca.vec(self.ramp),
                          ca.vec(self.beta), ca.vec(self.ramp_demand), *self.previous, ca.vec(self.bind))


def _window_symbols(layout: _Layout, controls: list[WindowControl], m: int) -> _WindowSymbols:
    n, k, r, kd = layout.n, layout.k, layout.r, layout.kd
    states = ca.SX.sym("rho", n, k), ca.SX.sym("v", n, k), ca.SX.sym("w", 1, k), ca.SX.sym("wr", r, k)
    decisions = [ca.SX.sym(c.kind.key, c.size, kd) for c in controls]
    bind = ca.SX.sym("bind", max(m, 0), kd)
    initial = ca.SX.sym("rho0", n), ca.SX.sym("v0", n), ca.SX.sym("w0"), ca.SX.sym("wr0", r)
    demand, down = ca.SX.sym("d", 1, k), ca.SX.sym("down", 1, k)
    ramp, beta, ramp_demand = ca.SX.sym("ramp", n, k), ca.SX.sym("beta", n, k), ca.SX.sym("rd", r, k)
    previous = [ca.SX.sym(f"prev_{c.kind.key}", c.size) for c in controls]
    return _WindowSymbols(*states, decisions, bind, *initial, demand, down, ramp, beta, ramp_demand, previous)


def _window_steps(f_step: ca.Function, sym: _WindowSymbols, layout: _Layout) -> tuple[ca.SX, ca.SX]:
    """The one-step function over the K steps, each from the state before (the measured one first): the
    dynamics defects (a column per step) and the formulation's rows of the kd decision steps."""
    k, kd = layout.k, layout.kd

    def all_steps(x: ca.SX) -> ca.SX:  # the last step repeats the one before
        return ca.horzcat(x, x[:, kd - 1]) if kd < k else x

    before = [ca.horzcat(x0, x[:, :-1]) for x0, x in zip(sym.initial, sym.states, strict=True)]
    rho_n, v_n, w_n, wr_n, rows = f_step.map(k)(
        *before, *[all_steps(x) for x in sym.decisions], all_steps(sym.bind),
        sym.demand, sym.down, sym.ramp, sym.beta, sym.ramp_demand)
    dyn = ca.vertcat(sym.rho - rho_n, sym.v - v_n, sym.w - w_n, sym.wr - wr_n)
    return dyn, rows[:, :kd]


@dataclass
class _WindowRows:
    """The constraint vector g in blocks: the dynamics, the formulation's rows, each control's temporal and
    spatial difference rows (their bounds depend on the window: ``CasadiWindowSolver.solve``)."""

    g: list[ca.SX] = field(default_factory=list)
    #: (rows, steps) of each block of g, flattened column-major (a column per step)
    blocks: list[tuple[int, int]] = field(default_factory=list)
    fixed_lbg: list[np.ndarray] = field(default_factory=list)  # of the dynamics and formulation rows
    fixed_ubg: list[np.ndarray] = field(default_factory=list)
    cap_rows: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    differences: list[tuple[WindowControl, bool, bool]] = field(default_factory=list)


def _window_rows(dyn: ca.SX, rows: ca.SX, row_bounds: tuple[np.ndarray, np.ndarray], n_cap: int,
                 sym: _WindowSymbols, controls: list[WindowControl], kd: int) -> _WindowRows:
    out = _WindowRows(g=[ca.vec(dyn)], blocks=[(dyn.shape[0], dyn.shape[1])],
                      fixed_lbg=[np.zeros(dyn.numel())], fixed_ubg=[np.zeros(dyn.numel())])
    n_rows = rows.shape[0]
    # the speed limits' cap rows in g, column-major (row, step): their multipliers update the pattern
    if n_cap:
        at = [dyn.numel() + t * n_rows + np.arange(n_cap) for t in range(kd)]
        out.cap_rows = np.concatenate(at).astype(int)
    if rows.numel():
        out.g.append(ca.vec(rows))
        out.blocks.append((n_rows, kd))
        out.fixed_lbg.append(np.tile(row_bounds[0], kd))
        out.fixed_ubg.append(np.tile(row_bounds[1], kd))
    for c, x, prev in zip(controls, sym.decisions, sym.previous, strict=True):
        u_mat = x.T  # rows = steps
        temporal, spatial = c.rules.temporal_rows, c.rules.spatial_rows and c.size > 1
        if temporal:
            before = ca.vertcat(prev.T, u_mat[:-1, :])
            out.g.append(ca.reshape((u_mat - before).T, -1, 1))
            out.blocks.append((c.size, kd))
        if spatial:
            out.g.append(ca.reshape((u_mat[:, :-1] - u_mat[:, 1:]).T, -1, 1))
            out.blocks.append((c.size - 1, kd))
        out.differences.append((c, temporal, spatial))
    return out


class _BuiltWindow:
    """The NLP of one window length, built once: symbols, the K steps, the measure as its cost, the
    constraint rows; IPOPT solvers of it per limits and profile."""

    def __init__(self, f_step: ca.Function, params: Params, k: int, options: AnalysisOptions,
                 controls: list[WindowControl], row_bounds: tuple[np.ndarray, np.ndarray], n_cap: int) -> None:
        self.controls = controls
        self.layout = _Layout(k, params.n, params.n_ramps, tuple(c.size for c in controls))
        sym = _window_symbols(self.layout, controls, params.n_controlled)
        dyn, rows = _window_steps(f_step, sym, self.layout)
        measure = measure_of(options.measure)
        cost = measure.value(casadi_ops(), params, _symbolic_fields(params, sym.initial, sym.states))
        g = _window_rows(dyn, rows, row_bounds, n_cap, sym, controls, self.layout.kd)
        self.g_blocks, self.cap_rows, self.differences = g.blocks, g.cap_rows, g.differences
        self.fixed_lbg = np.concatenate(g.fixed_lbg)
        self.fixed_ubg = np.concatenate(g.fixed_ubg)
        n, r, kd = params.n, params.n_ramps, self.layout.kd
        self.x_blocks: list[tuple[int, int]] = [(n, k), (n, k), (1, k), (r, k),
                                                *[(c.size, kd) for c in controls]]
        self.nlp = {"x": sym.z(), "p": sym.p(), "f": cost, "g": ca.vertcat(*g.g)}
        self.params = params
        self.obj_scale = objective_scale(params) / measure.per_veh_h
        self._solvers: dict[tuple[int, float, str], Any] = {}

    def solver(self, limits: SolverLimits, profile: str = "baseline") -> Any:
        key = (limits.max_iter, limits.max_cpu_s, profile)
        if key not in self._solvers:
            opts = {**ipopt_options(limits, self.obj_scale, prefix="ipopt."), **profile_options(profile, "ipopt.")}
            self._solvers[key] = ca.nlpsol("window", "ipopt", self.nlp, opts)
        return self._solvers[key]


def _symbolic_fields(params: Params, initial: tuple[ca.SX, ...], states: tuple[ca.SX, ...]) -> Trajectory:
    """The window's states (steps 0..K, rows = steps) and flows as object arrays of SX, shaped like a
    ``Trajectory`` so that a measure's value is its NLP objective."""
    p_rho0, p_v0, p_w0, p_wr0 = initial
    z_rho, z_v, z_w, z_wr = states

    def rows(first: ca.SX, rest: ca.SX) -> np.ndarray:
        cols = [first, *ca.horzsplit(rest)]
        out = np.empty((len(cols), first.numel()), dtype=object)
        for t, col in enumerate(cols):
            out[t, :] = _objects(col)
        return out

    rho = rows(p_rho0, z_rho)
    v = rows(p_v0, z_v)
    w = as_objects([p_w0, *ca.horzsplit(z_w)])
    wr = rows(p_wr0, z_wr) if params.n_ramps else np.zeros((rho.shape[0], 0), dtype=object)
    q = rho[:-1] * v[:-1] * params.lanes
    return Trajectory(rho=rho, v=v, w=w, q=q, q_origin=np.zeros(len(q), dtype=object), ramp_queue=wr,
                      q_ramp=np.zeros((len(q), params.n_ramps), dtype=object))


class CasadiWindowSolver:
    name = "casadi"

    def __init__(self, formulation: str = "cap-inequality", eps: float = SMOOTH_EPS, profile: str | None = None) -> None:
        cap_mode(formulation)  # validates the name
        self.formulation = formulation
        self.eps = eps
        self.profile = solver_profile(profile)  # read once: CCONG_SOLVER_PROFILE, or the default
        self._last: dict[str, Any] | None = None  # the warm profile's last window point

    def _window(self, problem: WindowProblem) -> _BuiltWindow:
        return _cached_window(problem.params, problem.options, problem.steps, self.eps, self.formulation)

    def solve(self, problem: WindowProblem, start: WindowStart, limits: SolverLimits) -> WindowSolution:
        bw = self._window(problem)
        lay = bw.layout
        k, n, r, kd = lay.k, lay.n, lay.r, lay.kd
        p = problem.params
        exo = problem.exo
        s0 = problem.start
        prev = [problem.previous_of(c.kind) for c in bw.controls]
        p_fixed = np.concatenate([
            s0.rho, s0.v, [s0.w], np.asarray(s0.ramp_queue, dtype=float), exo.demand, exo.rho_downstream,
            exo.ramp_inflow.ravel(), exo.split_ratio.ravel(), exo.ramp_demand.ravel(),
            *[x if x is not None else np.zeros(c.size) for c, x in zip(bw.controls, prev, strict=True)],
        ])  # (K, n) row-major = the column-major vec of the (n, K) parameter matrices
        dec_bounds = [c.decision_bounds() for c in bw.controls]
        max_queue = np.tile(c_max_queue(problem), (k, 1))
        lbx = lay.pack((np.zeros((k, n)), np.zeros((k, n)), np.zeros(k), np.zeros((k, r))),
                       [np.tile(lo, (kd, 1)) for lo, _ in dec_bounds])
        ubx = lay.pack((np.full((k, n), p.rho_max), np.full((k, n), SPEED_UPPER_KMH), np.full(k, np.inf), max_queue),
                       [np.tile(hi, (kd, 1)) for _, hi in dec_bounds])
        lbg = [bw.fixed_lbg]
        ubg = [bw.fixed_ubg]
        for (c, temporal, spatial), before in zip(bw.differences, prev, strict=True):
            db = difference_bounds(c.rules, kd, c.size, problem.t_start, before is not None)
            if temporal:
                assert db.temporal_lb is not None and db.temporal_ub is not None
                lbg.append(db.temporal_lb.ravel())
                ubg.append(db.temporal_ub.ravel())
            if spatial:
                assert db.spatial_lb is not None and db.spatial_ub is not None
                lbg.append(db.spatial_lb.ravel())
                ubg.append(db.spatial_ub.ravel())
        args: dict[str, Any] = dict(lbx=lbx, ubx=ubx, lbg=np.concatenate(lbg), ubg=np.concatenate(ubg))
        binding = self.formulation == "binding-set" and any(c.caps_speed for c in bw.controls)
        m = max(p.n_controlled, 0)
        pattern = np.zeros((kd, m))
        if start.traj is not None:
            tr = start.traj
            if binding:
                pattern = next(c for c in bw.controls if c.caps_speed).start_pattern(tr, start.plan)
            decided = [c.start_decision(tr, start.plan, pattern) for c in bw.controls]
            x0 = lay.pack((tr.rho[1:], tr.v[1:], tr.w[1:], tr.ramp_queue[1:]), decided)
            args["x0"] = np.clip(x0, lbx, ubx)
        keeps_multipliers = warm_profile(self.profile) and not binding
        warm = self._warm_point(problem, bw, start) if keeps_multipliers else None
        if warm is not None:
            args["lam_x0"], args["lam_g0"] = warm
        solver = bw.solver(limits, self.profile if warm is not None else cold_profile(self.profile))
        set_blas_threads(BLAS_THREADS[self.profile])
        t0 = time.perf_counter()

        def solve_once(new_pattern: np.ndarray | None, point: Any) -> Round:
            used = pattern if new_pattern is None else new_pattern
            if point is not None:
                args["x0"] = point
            out = solver(p=np.concatenate([p_fixed, used.ravel()]), **args)
            solved = dict(solver.stats())
            if keeps_multipliers:
                self._remember(problem, float(out["f"]), solved, out)
            lam = np.asarray(out["lam_g"]).ravel()[bw.cap_rows]
            lam_cap = lam.reshape(kd, m) if binding else np.zeros((kd, m))
            return Round(float(out["f"]), solved, used, lam_cap, np.asarray(out["x"]).ravel())

        best, total_iter = solve_in_rounds(solve_once, binding)
        seconds = time.perf_counter() - t0
        stats = {**best.stats, "iter_count": total_iter}
        states, decisions = lay.unpack(best.point)
        plan = {c.kind.input: c.plan_from_decision(x, k) for c, x in zip(bw.controls, decisions, strict=True)}
        return ipopt_solution(problem, stats, best.objective, seconds, states, plan)

    def _remember(self, problem: WindowProblem, objective: float, stats: dict[str, Any], out: Any) -> None:
        """Keep the best converged primal-dual point of the current window (by its smoothed objective)."""
        if outcome_of(str(stats.get("return_status", ""))) not in ("optimal", "acceptable"):
            return
        kept = self._last
        if kept is None or kept["t"] != problem.t_start or objective < kept["f"]:
            self._last = {"t": problem.t_start, "k": problem.steps, "f": objective,
                          "lam_x": np.asarray(out["lam_x"]).ravel(), "lam_g": np.asarray(out["lam_g"]).ravel()}

    def _warm_point(self, problem: WindowProblem, bw: _BuiltWindow,
                    start: WindowStart) -> tuple[np.ndarray, np.ndarray] | None:
        """The previous window's multipliers shifted to this window, for its "previous" start only (the
        other starts are other points, whose multipliers these are not)."""
        kept = self._last
        if start.name != "previous" or start.traj is None or kept is None or kept["k"] != problem.steps:
            return None
        shift = problem.t_start - kept["t"]
        if shift <= 0:
            return None
        return shift_blocks(kept["lam_x"], bw.x_blocks, shift), shift_blocks(kept["lam_g"], bw.g_blocks, shift)


def shift_blocks(vec: np.ndarray, blocks: list[tuple[int, int]], shift: int) -> np.ndarray:
    """Shift each (rows, steps) block of a column-major vector ``shift`` steps earlier, repeating its last
    step (as the cascade shifts the previous plan)."""
    out, at = [], 0
    for rows, cols in blocks:
        m = vec[at : at + rows * cols].reshape((rows, cols), order="F")
        at += rows * cols
        if cols:
            kept = m[:, min(shift, cols):]
            m = np.hstack([kept, np.repeat(m[:, -1:], cols - kept.shape[1], axis=1)])
        out.append(m.ravel(order="F"))
    return np.concatenate(out) if out else vec[:0]


_BLAS: dict[str, Any] = {}


def set_blas_threads(threads: int | None) -> None:
    """Set the threads of the OpenBLAS bundled with casadi (MUMPS's BLAS); None = its own default. Read
    at run time, so each window solver may use its profile's; a wheel without that library is left as is."""
    if "lib" not in _BLAS:
        path = os.path.join(os.path.dirname(ca.__file__), "libcasadi-tp-openblas.so.0")
        try:
            lib = ctypes.CDLL(path)
            _BLAS.update(lib=lib, default=int(lib.openblas_get_num_threads()))
        except (OSError, AttributeError):
            _BLAS.update(lib=None, default=None)
    lib = _BLAS["lib"]
    if lib is None:
        return
    wanted = _BLAS["default"] if threads is None else threads
    if int(lib.openblas_get_num_threads()) != wanted:
        lib.openblas_set_num_threads(int(wanted))


def c_max_queue(problem: WindowProblem) -> np.ndarray:
    """(r,) upper bound of each ramp queue, veh (inf = none)."""
    return max_ramp_queue(problem.params, problem.options)


#: built NLPs and their IPOPT instances, reused by every analysis of the same corridor in a process
#: (sweeps, workers, tests); keyed by parameter values, not object identity
_CACHE: dict[tuple[Any, ...], tuple[tuple[ca.Function, np.ndarray, np.ndarray, int], list[WindowControl],
                                   dict[int, _BuiltWindow]]] = {}
_CACHE_SIZE = 8


def _params_key(p: Params) -> tuple[Any, ...]:
    return tuple(
        np.asarray(v, dtype=float).tobytes() if isinstance(v, np.ndarray) else v for v in p.__dict__.values()
    )


def _cached_window(p: Params, options: AnalysisOptions, k: int, eps: float, formulation: str) -> _BuiltWindow:
    key = (_params_key(p), _options_key(options), eps, formulation)
    entry = _CACHE.get(key)
    if entry is None:
        if len(_CACHE) >= _CACHE_SIZE:
            _CACHE.pop(next(iter(_CACHE)))
        controls = window_controls(interventions_of(options.interventions), p, options, formulation)
        entry = (one_step_function(p, options, eps, formulation, controls), controls, {})
        _CACHE[key] = entry
    (f_step, lb, ub, n_cap), controls, windows = entry  # a hit reuses the controls the step was built with
    if k not in windows:
        windows[k] = _BuiltWindow(f_step, p, k, options, controls, (lb, ub), n_cap)
    return windows[k]


def _options_key(options: AnalysisOptions) -> str:
    """What of the options shapes the NLP (not the horizons, starts or solver limits): the interventions,
    the measure and the options of every registered control kind, so a new kind cannot reuse a problem
    built under other values of its options."""
    return options.model_dump_json(include={"interventions", "measure", *(c.options_key for c in CONTROLS.values())})


