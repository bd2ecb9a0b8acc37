"""The calibration NLP (CasADi + IPOPT): the states at every step are decision variables, the METANET update
:func:`ccong.model.metanet.step` (the one source of the equations, smoothed ops) links consecutive steps
as equality constraints; :func:`build_nlp` -> :func:`ccong.calibration.solve.solve_nlp` -> :func:`unpack`
over a named :class:`VariableLayout`."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ccong.calibration.options import CAPACITY, PARAM_NAMES, RHO_MAX, SOLVER_SETTINGS, CalibrationOptions
from ccong.io.observed import ObservedFields
from ccong.io.observed_inputs import moving_average, observed_boundaries
from ccong.io.params import CalibratedParams, OffRampFit, OnRampFit
from ccong.model.metanet import Params, State, StepExogenous, step
from ccong.model.ops import as_objects, casadi_ops
from ccong.scenario import SegmentParams


@dataclass(frozen=True)
class VariableLayout:
    """Where each block of the NLP's decision vector lies, in order: the segment parameters (per name,
    n values or one shared), densities and speeds (n x K, column k = step k + 1), the origin queue (K),
    on-ramp inflows (n_on x blocks, in 1000 veh/h), off-ramp splits (n_off x blocks), the model's TTS."""

    n: int
    steps: int  # K transitions fitted
    param_sizes: tuple[int, ...]  # per PARAM_NAMES: n, or 1 when shared
    on_segments: tuple[int, ...]
    off_segments: tuple[int, ...]
    ramp_block_steps: int

    @property
    def blocks(self) -> int:
        return -(-self.steps // self.ramp_block_steps)

    def sizes(self) -> dict[str, int]:
        n, k, b = self.n, self.steps, self.blocks
        return {"params": sum(self.param_sizes), "rho": n * k, "v": n * k, "w": k,
                "r_on": len(self.on_segments) * b, "b_off": len(self.off_segments) * b, "tts": 1}

    def slices(self) -> dict[str, slice]:
        out, at = {}, 0
        for name, size in self.sizes().items():
            out[name] = slice(at, at + size)
            at += size
        return out

    @property
    def size(self) -> int:
        return sum(self.sizes().values())

    def param_slices(self) -> dict[str, slice]:
        out, at = {}, 0
        for name, size in zip(PARAM_NAMES, self.param_sizes, strict=True):
            out[name] = slice(at, at + size)
            at += size
        return out

    def block_expansion(self) -> np.ndarray:
        """(blocks, K) 0/1 matrix: ramp block b drives steps b*M .. (b+1)*M - 1."""
        e = np.zeros((self.blocks, self.steps))
        e[np.arange(self.steps) // self.ramp_block_steps, np.arange(self.steps)] = 1.0
        return e

    def segment_values(self, x: np.ndarray) -> np.ndarray:
        """(6, n) parameter values of a decision vector (shared ones repeated)."""
        p = x[self.slices()["params"]]
        return np.vstack([np.broadcast_to(p[sl], (self.n,)) for sl in self.param_slices().values()])

    def states(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(K, n) densities and speeds at steps 1..K, and the (K,) origin queue."""
        s = self.slices()
        return (x[s["rho"]].reshape(self.steps, self.n), x[s["v"]].reshape(self.steps, self.n), x[s["w"]])

    def ramps(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(n_on, K) on-ramp inflows (veh/h) and (n_off, K) splits, blocks expanded to steps."""
        s, e = self.slices(), self.block_expansion()
        r = x[s["r_on"]].reshape(self.blocks, len(self.on_segments)).T @ e * 1000.0
        b = x[s["b_off"]].reshape(self.blocks, len(self.off_segments)).T @ e
        return r, b


@dataclass
class CalibrationNLP:
    """The built problem: CasADi's NLP dict, start and bounds, and the layout to read a solution with."""

    nlp: dict[str, Any]
    x0: np.ndarray
    lbx: np.ndarray
    ubx: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    layout: VariableLayout
    lower: np.ndarray  # (6, n) parameter bounds, to report which sit on them
    upper: np.ndarray
    #: the constraint Jacobian and the Lagrangian's Hessian assembled step by step
    #: (``calibration.derivatives``); None: CasADi's own
    jac_g: Any = None
    hess_lag: Any = None
    #: the Gauss-Newton Hessian (the objective's and the anticipation rows' only), for solver "fast"
    hess_gauss_newton: Any = None


#: the speed variables' upper bound (km/h), where no outflow limit is tighter
V_MAX = 200.0
#: the speed variables' lower bound (km/h) without a stability margin (``CalibrationOptions.speed_margin_kmh``)
V_MIN_VARIABLE = 0.5


def _step_function(obs: ObservedFields, rho_max: float, capacity: float) -> Any:
    """CasADi Function (rho, v, w, theta, demand, rho_down, r, beta) -> (rho+, v+, w+), built by `step`."""
    import casadi as ca

    n = obs.n_segments
    rho = ca.SX.sym("rho", n)
    v = ca.SX.sym("v", n)
    w = ca.SX.sym("w")
    theta = ca.SX.sym("theta", 6 * n)  # tau_s, nu, kappa, rho_cr, v_free, alpha, each n
    demand = ca.SX.sym("d")
    rho_down = ca.SX.sym("rho_down")
    r = ca.SX.sym("r", n)
    beta = ca.SX.sym("beta", n)

    def objs(x: Any) -> np.ndarray:
        return as_objects([x[i] for i in range(x.shape[0])])

    th = [objs(theta[k * n : (k + 1) * n]) for k in range(6)]
    p = Params(
        length_km=np.full(n, obs.cell_km), lanes=obs.lanes[1:-1].astype(float), v_free_kmh=th[4], rho_cr=th[3],
        alpha=th[5], tau_h=th[0] / 3600.0, nu_km2_h=th[1], kappa=th[2], capacity_veh_h_lane=capacity,
        rho_max=rho_max, step_h=obs.step_s / 3600.0, control_first=0, control_last=-1,
    )
    nxt, _ = step(casadi_ops(), p, State(objs(rho), objs(v), w), {},
                  StepExogenous(demand, rho_down, objs(r), objs(beta)))
    return ca.Function(
        "metanet_step", [rho, v, w, theta, demand, rho_down, r, beta],
        [ca.vertcat(*nxt.rho), ca.vertcat(*nxt.v), nxt.w],
    )


def _parameter_bounds(obs: ObservedFields, opt: CalibrationOptions) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(6, n) lower, upper and start values of the segment parameters."""
    n, b = obs.n_segments, opt.bounds
    lower = np.array([np.full(n, getattr(b, nm)[0]) for nm in PARAM_NAMES], dtype=float)
    upper = np.array([np.full(n, getattr(b, nm)[1]) for nm in PARAM_NAMES], dtype=float)
    # v_free must respect the CFL speed L / delta, which the scenario checks (2 % margin)
    vf = PARAM_NAMES.index("v_free_kmh")
    cfl_kmh = 0.98 * obs.cell_km / (obs.step_s / 3600.0)
    upper[vf] = np.minimum(upper[vf], cfl_kmh)
    # only where the CFL cap leaves no room above the given lower bound: a user's range stays as given
    lower[vf] = np.where(lower[vf] >= upper[vf], 0.9 * upper[vf], lower[vf])
    v_obs = obs.speed_kmh[:, 1:-1]
    mid = {"tau_s": 20.0, "nu_km2_h": 20.0, "kappa_veh_km_lane": 30.0, "rho_cr_veh_km_lane": 30.0,
           "v_free_kmh": float(np.percentile(v_obs, 95)), "alpha": 1.5}
    start = np.array([np.full(n, mid[nm]) for nm in PARAM_NAMES], dtype=float)
    if opt.start_segments is not None:
        start = np.array([[getattr(s, nm) for s in opt.start_segments] for nm in PARAM_NAMES], dtype=float)
    if opt.fixed_segments is not None:
        start = np.array([[getattr(s, nm) for s in opt.fixed_segments] for nm in PARAM_NAMES], dtype=float)
        lower, upper = start.copy(), start.copy()
    return lower, upper, np.clip(start, lower, upper)


def fundamental_diagram_start(obs: ObservedFields, opt: CalibrationOptions) -> np.ndarray:
    """(3, n) start values of v_free, rho_cr and alpha per segment: V(rho) fitted by least squares to
    the segment's observed (density, speed) pairs on a grid of the three, within the bounds (the
    equilibrium the dynamics relax to; metanet-calibration fits an FD the same way first)."""
    b = opt.bounds
    k = obs.density_per_lane[:, 1:-1]
    v = obs.speed_kmh[:, 1:-1]
    cfl = 0.98 * obs.cell_km / (obs.step_s / 3600.0)
    vf = np.linspace(b.v_free_kmh[0], min(b.v_free_kmh[1], cfl), 9)
    rc = np.linspace(b.rho_cr_veh_km_lane[0], b.rho_cr_veh_km_lane[1], 19)
    al = np.linspace(b.alpha[0], b.alpha[1], 9)
    F, R, A = np.meshgrid(vf, rc, al, indexing="ij")
    out = np.empty((3, obs.n_segments))
    for i in range(obs.n_segments):
        pred = F[..., None] * np.exp(-((k[None, None, None, :, i] / R[..., None]) ** A[..., None]) / A[..., None])
        err = np.mean(((pred - v[None, None, None, :, i]) / np.maximum(v[:, i], opt.speed_floor_kmh)) ** 2, axis=-1)
        j = np.unravel_index(int(np.argmin(err)), err.shape)
        out[:, i] = F[j], R[j], A[j]
    return out


def ramp_start(obs: ObservedFields, on_idx: tuple[int, ...], off_idx: tuple[int, ...],
               steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Start values of the ramp series from vehicle conservation in the observed fields: what the cell
    gained beyond its mainline in- and outflow (on-ramps, veh/h) or lost (off-ramps, as a split),
    averaged over 1 min; (n_on, K) and (n_off, K)."""
    dt_h = obs.step_s / 3600.0
    gain = np.diff(obs.density_veh_km, axis=0) * obs.cell_km / dt_h  # veh/h, (T-1, C)
    q = obs.flow_veh_h
    on = np.array([moving_average(np.clip(gain[:, i + 1] - q[:-1, i] + q[:-1, i + 1], 0.0, 2000.0), 6)[:steps]
                   for i in on_idx]).reshape(len(on_idx), -1)
    exits = [np.clip(q[:-1, i] - q[:-1, i + 1] - gain[:, i + 1], 0.0, None) for i in off_idx]
    off = np.array([moving_average(np.clip(e / np.maximum(q[:-1, i + 1] + e, 1.0), 0.0, 0.5), 6)[:steps]
                    for e, i in zip(exits, off_idx, strict=True)]).reshape(len(off_idx), -1)
    return on, off


class ConstraintRows:
    """The NLP's constraint rows g as named blocks with their bounds, in the order added. A block is found
    by its name (:meth:`slices`), not by counting the blocks added before it: the rows' counterpart of
    :class:`VariableLayout`."""

    def __init__(self) -> None:
        self._blocks: list[tuple[str, Any, np.ndarray, np.ndarray]] = []

    def add(self, name: str, rows: Any, lower: np.ndarray, upper: np.ndarray) -> None:
        self._blocks.append((name, rows, lower, upper))

    def slices(self) -> dict[str, slice]:
        out, at = {}, 0
        for name, _, lower, _ in self._blocks:
            out[name] = slice(at, at + len(lower))
            at += len(lower)
        return out

    def g(self) -> Any:
        import casadi as ca

        return ca.vertcat(*[rows for _, rows, _, _ in self._blocks])

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return (np.concatenate([lower for _, _, lower, _ in self._blocks]),
                np.concatenate([upper for _, _, _, upper in self._blocks]))


#: the rows of the METANET update, one block per state (n K densities, n K speeds, K origin queues),
#: first in g
DYNAMICS_ROWS = ("rho", "v", "w")


@dataclass
class _Symbols:
    """The decision vector x and the model quantities it holds, as CasADi matrices (column k = step k + 1)."""

    x: Any
    theta: Any  # (6 n,) segment parameters per PARAM_NAMES, shared ones repeated
    rho: Any  # (n, K)
    v: Any  # (n, K)
    w: Any  # (1, K)
    r_on: Any  # (n_on, blocks), 1000 veh/h
    b_off: Any  # (n_off, blocks)
    r_full: Any  # (n, K) on-ramp inflow per cell and step, veh/h
    b_full: Any  # (n, K) split per cell and step


def _layout(obs: ObservedFields, opt: CalibrationOptions) -> VariableLayout:
    """Where each block of the decision vector lies: ramp cells from the fields, shared parameters from
    ``opt``."""
    n, K = obs.n_segments, obs.steps - 1
    on_idx = tuple(i - 1 for i in range(1, obs.cells - 1) if obs.on_ramp[i])
    off_idx = tuple(i - 1 for i in range(1, obs.cells - 1) if obs.off_ramp[i])
    shared = set(opt.shared_params) if opt.fixed_segments is None else set()
    unknown = shared - set(PARAM_NAMES)
    if unknown:
        raise ValueError(f"shared_params: unknown {sorted(unknown)}; choose from {', '.join(PARAM_NAMES)}")
    return VariableLayout(n=n, steps=K, param_sizes=tuple(1 if nm in shared else n for nm in PARAM_NAMES),
                          on_segments=on_idx, off_segments=off_idx,
                          ramp_block_steps=max(1, min(opt.ramp_block_steps, K)))


def _symbols(layout: VariableLayout) -> _Symbols:
    import casadi as ca

    n, K, nb = layout.n, layout.steps, layout.blocks
    on_idx, off_idx = layout.on_segments, layout.off_segments
    n_on, n_off = len(on_idx), len(off_idx)
    x = ca.MX.sym("x", layout.size)
    s = layout.slices()
    params = x[s["params"]]
    theta = ca.vertcat(*[ca.repmat(params[sl], n // (sl.stop - sl.start), 1)
                         for sl in layout.param_slices().values()])
    R_on = ca.reshape(x[s["r_on"]], n_on, nb)
    B_off = ca.reshape(x[s["b_off"]], n_off, nb)
    expand = ca.DM(layout.block_expansion())
    m_on = np.zeros((n, n_on))
    m_on[list(on_idx), range(n_on)] = 1.0
    m_off = np.zeros((n, n_off))
    m_off[list(off_idx), range(n_off)] = 1.0
    return _Symbols(
        x=x, theta=theta, rho=ca.reshape(x[s["rho"]], n, K), v=ca.reshape(x[s["v"]], n, K),
        w=ca.reshape(x[s["w"]], 1, K), r_on=R_on, b_off=B_off,
        r_full=ca.mtimes(ca.mtimes(ca.DM(m_on), R_on), expand) * 1000.0 if n_on else ca.DM.zeros(n, K),
        b_full=ca.mtimes(ca.mtimes(ca.DM(m_off), B_off), expand) if n_off else ca.DM.zeros(n, K),
    )


def _dynamics_rows(rows: ConstraintRows, obs: ObservedFields, opt: CalibrationOptions, sym: _Symbols
                   ) -> tuple[Any, tuple[Any, ...]]:
    """The METANET update from each step's state to the next as equality rows (speeds scaled by 1/10); the
    first step starts from the observed first row. Returns the one-step function and its K steps' inputs."""
    import casadi as ca

    n, K = obs.n_segments, obs.steps - 1
    demand, down = observed_boundaries(obs, opt.boundary_moving_average)
    k_obs = obs.density_per_lane[:, 1:-1]
    v_obs = obs.speed_kmh[:, 1:-1]
    step_fn = _step_function(obs, RHO_MAX, CAPACITY)
    rho_prev = ca.horzcat(ca.DM(np.minimum(k_obs[0], RHO_MAX)), sym.rho[:, : K - 1])
    v_prev = ca.horzcat(ca.DM(v_obs[0]), sym.v[:, : K - 1])
    w_prev = ca.horzcat(ca.DM(0.0), sym.w[:, : K - 1])
    step_inputs = (rho_prev, v_prev, w_prev, sym.theta, ca.DM(demand[:K]).T, ca.DM(down[:K]).T, sym.r_full,
                   sym.b_full)
    rho_next, v_next, w_next = step_fn.map(K)(*step_inputs)
    rows.add("rho", ca.vec(sym.rho - rho_next), np.zeros(n * K), np.zeros(n * K))
    rows.add("v", ca.vec((sym.v - v_next) / 10.0), np.zeros(n * K), np.zeros(n * K))
    rows.add("w", ca.vec(sym.w - w_next), np.zeros(K), np.zeros(K))
    return step_fn, step_inputs


def _tts_row(rows: ConstraintRows, obs: ObservedFields, sym: _Symbols, tts_obs: float, s_tts: Any) -> None:
    """The model's TTS as one auxiliary variable tied by a linear row (keeps the Hessian sparse)."""
    import casadi as ca

    lam_l = ca.DM(obs.cell_km * obs.lanes[1:-1])
    tts_model = obs.step_s / 3600.0 * (ca.sum2(ca.mtimes(lam_l.T, sym.rho)) + ca.sum2(sym.w))
    rows.add("tts", (s_tts - tts_model) / tts_obs, np.zeros(1), np.zeros(1))


def _anticipation_rows(rows: ConstraintRows, obs: ObservedFields, opt: CalibrationOptions,
                       sym: _Symbols) -> None:
    """Per segment, the anticipation number nu delta^2 / (tau L^2) rho_max / (rho_max + kappa) at most
    ``opt.anticipation_limit``."""
    n = obs.n_segments
    theta = sym.theta
    tau_s, nu, kappa = (theta[PARAM_NAMES.index(nm) * n : (PARAM_NAMES.index(nm) + 1) * n]
                        for nm in ("tau_s", "nu_km2_h", "kappa_veh_km_lane"))
    dt_h = obs.step_s / 3600.0
    rows.add("anticipation", nu * dt_h**2 / (tau_s / 3600.0) / obs.cell_km**2 * RHO_MAX / (RHO_MAX + kappa),
             np.full(n, -np.inf), np.full(n, opt.anticipation_limit))


def _outflow_rows(rows: ConstraintRows, obs: ObservedFields, opt: CalibrationOptions, sym: _Symbols,
                  layout: VariableLayout, outflow_as_speed_bounds: bool) -> None:
    import casadi as ca

    assert opt.outflow_limit is not None
    n, K, nb = layout.n, layout.steps, layout.blocks
    off_idx, n_off = layout.off_segments, len(layout.off_segments)
    # the explicit update keeps a density >= 0 only while a step's outflow, v delta / L / (1 - beta) of
    # the content, stays below 1; the NLP's trajectory keeps a margin, so that the exact plant, which
    # drifts a little from it, does not empty a cell (linear in v and beta: v delta / L + c beta <= c)
    courant = obs.step_s / 3600.0 / obs.cell_km
    # with settings.outflow_as_speed_bounds a cell without an off-ramp gets the limit as a bound on its
    # speeds (v_max of _variable_bounds) instead of rows: 4224 of 4928 rows and their slacks fewer on 11/30
    row_cells = list(off_idx) if outflow_as_speed_bounds else list(range(n))
    if row_cells:
        outflow = ca.vec(sym.v[row_cells, :] * courant + opt.outflow_limit * sym.b_full[row_cells, :])
        rows.add("outflow", outflow, np.full(len(row_cells) * K, -np.inf), np.full(len(row_cells) * K, opt.outflow_limit))
    if n_off:
        # the same at each off-ramp cell's free speed, the fastest its traffic goes once speed limits
        # clear a jam: the fitted trajectory's speeds say nothing of a controlled run's (a fit whose split
        # of 0.24 sat beside v_free 120 km/h emptied that cell, 1.2 of its content a step, in an MPC
        # window of 11/30 when the limits upstream let it run free)
        v_free = sym.theta[[PARAM_NAMES.index("v_free_kmh") * n + i for i in off_idx]]
        at_free_speed = ca.vec(ca.repmat(v_free * courant, 1, nb) + opt.outflow_limit * sym.b_off)
        rows.add("outflow_at_free_speed", at_free_speed, np.full(n_off * nb, -np.inf), np.full(n_off * nb, opt.outflow_limit))


def _objective(obs: ObservedFields, opt: CalibrationOptions, sym: _Symbols, layout: VariableLayout,
               tts_obs: float, s_tts: Any) -> Any:
    """The weighted least-squares error on speed and density (relative to the observed values or to their
    maxima), the ramp series' roughness and size, and the TTS term."""
    import casadi as ca

    n, K, nb = layout.n, layout.steps, layout.blocks
    k_obs = obs.density_per_lane[:, 1:-1]
    v_obs = obs.speed_kmh[:, 1:-1]
    v_scale: Any
    k_scale: Any
    if opt.error_scale == "observed":
        v_scale = ca.DM(np.maximum(v_obs[1:], opt.speed_floor_kmh).T)
        k_scale = ca.DM(np.maximum(k_obs[1:], opt.density_floor_veh_km_lane).T)
    else:
        v_scale, k_scale = float(np.max(v_obs[1:])), float(np.max(k_obs[1:]))
    m = n * K
    obj = (opt.weight_speed * ca.sumsqr((sym.v - ca.DM(v_obs[1:].T)) / v_scale)
           + opt.weight_density * ca.sumsqr((sym.rho - ca.DM(k_obs[1:].T)) / k_scale)) / m
    for series, count in ((sym.r_on, len(layout.on_segments)), (sym.b_off, len(layout.off_segments))):
        if count and opt.weight_ramp_smoothness > 0 and nb > 1:
            obj += opt.weight_ramp_smoothness * ca.sumsqr(series[:, 1:] - series[:, :-1]) / (count * nb)
        if count and opt.weight_ramp_size > 0:
            obj += opt.weight_ramp_size * ca.sumsqr(series) / (count * nb)
    if opt.weight_tts > 0:
        obj += opt.weight_tts * ((s_tts - tts_obs) / tts_obs) ** 2
    return obj


def _variable_bounds(obs: ObservedFields, opt: CalibrationOptions, layout: VariableLayout,
                     outflow_as_speed_bounds: bool, tts_obs: float
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(x0, lbx, ubx, and the (6, n) lower and upper parameter bounds): the start from the data (the
    observed states, the fundamental diagram's and the ramp series' fits) clipped to the bounds."""
    n, K, nb, b = layout.n, layout.steps, layout.blocks, opt.bounds
    on_idx, off_idx = layout.on_segments, layout.off_segments
    n_on, n_off = len(on_idx), len(off_idx)
    k_obs = obs.density_per_lane[:, 1:-1]
    v_obs = obs.speed_kmh[:, 1:-1]
    m = n * K
    lower, upper, start = _parameter_bounds(obs, opt)
    if opt.data_start and opt.start_segments is None and opt.fixed_segments is None:
        fd = fundamental_diagram_start(obs, opt)
        for row, name in enumerate(("v_free_kmh", "rho_cr_veh_km_lane", "alpha")):
            start[PARAM_NAMES.index(name)] = np.clip(fd[row], lower[PARAM_NAMES.index(name)],
                                                     upper[PARAM_NAMES.index(name)])
    r0, b0 = np.full((n_on, K), 300.0), np.full((n_off, K), 0.1)
    if opt.data_start:
        r0, b0 = ramp_start(obs, on_idx, off_idx, K)
    blocks_of = layout.block_expansion() / np.maximum(layout.block_expansion().sum(axis=1, keepdims=True), 1.0)
    r0_blocks = (r0 @ blocks_of.T) / 1000.0  # (n_on, blocks), 1000 veh/h
    b0_blocks = b0 @ blocks_of.T
    shared_cols = [0 if (sl.stop - sl.start) == 1 else slice(None) for sl in layout.param_slices().values()]

    def pack(values: np.ndarray, reduce: Any) -> np.ndarray:
        return np.concatenate([np.atleast_1d(reduce(values[k]) if c == 0 else values[k])
                               for k, c in enumerate(shared_cols)])

    v_min = V_MIN_VARIABLE
    if opt.speed_margin_kmh is not None and opt.fixed_segments is None:
        v_min = max(V_MIN_VARIABLE, float(opt.speed_margin_kmh))
    lbx = np.concatenate([pack(lower, np.max), np.full(m, 1e-3), np.full(m, v_min), np.zeros(K),
                          np.full(n_on * nb, b.on_ramp_veh_h[0] / 1000.0), np.full(n_off * nb, b.split_ratio[0]),
                          [0.0]])
    v_max = np.full((K, n), V_MAX)
    if opt.outflow_limit is not None and outflow_as_speed_bounds:
        v_max[:, [i for i in range(n) if i not in off_idx]] = min(
            V_MAX, opt.outflow_limit * obs.cell_km * 3600.0 / obs.step_s)
    ubx = np.concatenate([pack(upper, np.min), np.full(m, RHO_MAX), v_max.ravel(), np.full(K, np.inf),
                          np.full(n_on * nb, b.on_ramp_veh_h[1] / 1000.0), np.full(n_off * nb, b.split_ratio[1]),
                          [np.inf]])
    x0 = np.concatenate([pack(start, np.median), np.minimum(k_obs[1:], RHO_MAX).ravel(), v_obs[1:].ravel(),
                         np.zeros(K), r0_blocks.T.ravel(), b0_blocks.T.ravel(), [tts_obs]])
    return np.clip(x0, lbx, ubx), lbx, ubx, lower, upper


def build_nlp(obs: ObservedFields, opt: CalibrationOptions) -> CalibrationNLP:
    """The calibration NLP of ``obs`` (boundary cells first and last) under ``opt``: the decision vector
    (:func:`_layout`, :func:`_symbols`), the named rows (dynamics, TTS, anticipation, outflow), the
    objective, the variables' bounds and start, and the derivatives the solver settings ask for."""
    settings = SOLVER_SETTINGS[opt.solver]
    if opt.speed_margin_kmh is not None and not 0.0 <= opt.speed_margin_kmh < V_MAX / 2:
        raise ValueError(f"speed_margin_kmh {opt.speed_margin_kmh}: give a speed in km/h from 0 to below "
                         f"{V_MAX / 2:g}, or None for no margin")
    layout = _layout(obs, opt)
    sym = _symbols(layout)
    s_tts = sym.x[layout.slices()["tts"]]
    tts_obs = obs.tts_veh_h(first_step=1)

    rows = ConstraintRows()
    step_fn, step_inputs = _dynamics_rows(rows, obs, opt, sym)
    _tts_row(rows, obs, sym, tts_obs, s_tts)
    if opt.anticipation_limit is not None and opt.fixed_segments is None:
        _anticipation_rows(rows, obs, opt, sym)
    if opt.outflow_limit is not None:
        _outflow_rows(rows, obs, opt, sym, layout, settings.outflow_as_speed_bounds)
    obj = _objective(obs, opt, sym, layout, tts_obs, s_tts)
    x0, lbx, ubx, lower, upper = _variable_bounds(obs, opt, layout, settings.outflow_as_speed_bounds, tts_obs)

    blocks = rows.slices()
    antic = blocks.get("anticipation")
    jac_g = hess_lag = hess_gn = None
    if opt.derivatives == "assembled":
        jac_g, hess_lag, hess_gn = _assembled_derivatives(sym.x, obj, rows.g(), blocks, step_fn, step_inputs,
                                                          layout)
    if settings.hessian != "gauss-newton":
        hess_gn = None
    elif hess_gn is None:  # derivatives="casadi": the objective's Hessian from CasADi as well
        hess_gn = _gauss_newton_hessian(sym.x, obj, rows.g(), antic)
    lbg, ubg = rows.bounds()
    return CalibrationNLP(
        nlp={"x": sym.x, "f": obj, "g": rows.g()}, x0=x0, lbx=lbx, ubx=ubx, jac_g=jac_g, hess_lag=hess_lag,
        hess_gauss_newton=hess_gn, lbg=lbg, ubg=ubg, layout=layout, lower=lower, upper=upper,
    )


def step_variables(layout: VariableLayout) -> tuple[np.ndarray, np.ndarray]:
    """(K, 10 n + 3) decision variable (-1: a constant) and scale of each entry of step k's input
    z = (rho, v, w of step k - 1, theta, demand, rho_down, on-ramp inflow, split): what
    ``calibration.derivatives`` assembles the NLP's derivatives with."""
    n, K, s = layout.n, layout.steps, layout.slices()
    index = np.full((K, 10 * n + 3), -1, dtype=np.int64)
    scale = np.ones((K, 10 * n + 3))
    k = np.arange(K)
    prev = np.where(k > 0, k - 1, -1)
    for part, start in ((0, s["rho"].start), (1, s["v"].start)):
        cols = part * n + np.arange(n)
        index[1:, cols] = start + np.arange(n)[None, :] + n * prev[1:, None]
    index[1:, 2 * n] = s["w"].start + prev[1:]
    at = 2 * n + 1
    for name_slice, size in zip(layout.param_slices().values(), layout.param_sizes, strict=True):
        index[:, at : at + n] = s["params"].start + name_slice.start + (np.arange(n) if size == n else 0)
        at += n
    at += 2  # demand and rho_down: data
    block = k // layout.ramp_block_steps
    for j, i in enumerate(layout.on_segments):
        index[:, at + i] = s["r_on"].start + j + len(layout.on_segments) * block
        scale[:, at + i] = 1000.0
    at += n
    for j, i in enumerate(layout.off_segments):
        index[:, at + i] = s["b_off"].start + j + len(layout.off_segments) * block
    return index, scale


def _objective_hessian(x: Any, obj: Any, g: Any, antic: slice | None, xs: Any = None, g_sx: Any = None) -> Any:
    """SX Function (x, lam_f, lam_g) -> the upper triangle of the Hessian of lam_f f + the anticipation rows'
    part of lam_g g: the Lagrangian's Hessian without the dynamics rows' curvature (``xs``, ``g_sx``: x and g
    expanded to SX already)."""
    import casadi as ca

    if xs is None:
        xs = ca.SX.sym("x", x.shape[0])
        g_sx = ca.Function("g", [x], [g]).expand()(xs)
    lam_f_sx, lam_g_sx = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", g.shape[0])
    obj_sx = ca.Function("f", [x], [obj]).expand()(xs)
    rest = lam_f_sx * obj_sx + (ca.dot(lam_g_sx[antic], g_sx[antic]) if antic is not None else 0)
    return ca.Function("rest_hess", [xs, lam_f_sx, lam_g_sx], [ca.triu(ca.hessian(rest, xs)[0])])


def _gauss_newton_hessian(x: Any, obj: Any, g: Any, antic: slice | None) -> Any:
    """``nlp_hess_l`` of the Gauss-Newton variant with CasADi's own derivatives (``derivatives="casadi"``)."""
    import casadi as ca

    lam_f, lam_g, p = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", g.shape[0]), ca.MX.sym("p", 0)
    rest_h = _objective_hessian(x, obj, g, antic)
    return ca.Function("nlp_hess_l", [x, p, lam_f, lam_g], [rest_h(x, lam_f, lam_g)],
                       ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])


def _assembled_derivatives(x: Any, obj: Any, g: Any, blocks: dict[str, slice], step_fn: Any,
                           step_inputs: tuple[Any, ...], layout: VariableLayout) -> tuple[Any, Any, Any]:
    """(``nlp_jac_g``, ``nlp_hess_l``, the Gauss-Newton ``nlp_hess_l``): the constraint Jacobian and the
    upper triangle of the Lagrangian's Hessian, assembled from one step's (``calibration.derivatives``); the
    dynamics rows (``blocks``' DYNAMICS_ROWS, g's first 2 n K + K) are assembled, the rest (TTS, anticipation,
    outflow) and the objective get
    CasADi's own derivatives. The Gauss-Newton Hessian leaves out the dynamics rows' curvature (the
    objective's and the anticipation rows' only)."""
    import casadi as ca

    from ccong.calibration.derivatives import assembly_matrix, jacobian_assembly, step_hessian, step_jacobian

    n, K, s = layout.n, layout.steps, layout.slices()
    rho_rows, v_rows, w_rows = (blocks[name] for name in DYNAMICS_ROWS)
    dyn = w_rows.stop
    assert rho_rows.start == 0 and v_rows.start == rho_rows.stop and w_rows.start == v_rows.stop == 2 * n * K
    antic = blocks.get("anticipation")
    lam_f, lam_g, p = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", g.shape[0]), ca.MX.sym("p", 0)
    index, scale = step_variables(layout)
    xs = ca.SX.sym("x", x.shape[0])
    g_sx = ca.Function("g", [x], [g]).expand()(xs)

    k = np.arange(K)
    rows_of = np.concatenate([rho_rows.start + np.arange(n)[None, :] + n * k[:, None],
                              v_rows.start + np.arange(n)[None, :] + n * k[:, None], (w_rows.start + k)[:, None]],
                             axis=1)
    jl, jl_sp = step_jacobian(step_fn, n)
    jm, j_pattern = jacobian_assembly(jl_sp, rows_of, index, scale, dyn, layout.size)
    state_cols = np.concatenate([s["rho"].start + np.arange(n * K), s["v"].start + np.arange(n * K),
                                 s["w"].start + np.arange(K)])
    identity = ca.DM.triplet(list(range(dyn)), state_cols.tolist(), [1.0] * (n * K) + [0.1] * (n * K) + [1.0] * K,
                             dyn, layout.size)
    jac_dyn = ca.MX(j_pattern, ca.mtimes(ca.DM(jm), ca.vec(jl.map(K)(*step_inputs)))) + identity
    jac_rest = ca.Function("jac_rest", [xs], [ca.jacobian(g_sx[dyn:], xs)])(x)
    jac_g = ca.Function("nlp_jac_g", [x, p], [ca.Function("g", [xs], [g_sx])(x), ca.vertcat(jac_dyn, jac_rest)],
                        ["x", "p"], ["g", "jac_g_x"])

    # the objective (quadratic) and the anticipation rows (parameters only): small, CasADi's own Hessian
    rest = _objective_hessian(x, obj, g, antic, xs, g_sx)(x, lam_f, lam_g)
    h, local = step_hessian(step_fn, n)
    m, pattern = assembly_matrix(local, index, scale, layout.size)
    lam_rho = ca.reshape(lam_g[rho_rows], n, K)
    lam_v = ca.reshape(lam_g[v_rows], n, K)
    lam_w = ca.reshape(lam_g[w_rows], 1, K)
    dynamics = ca.MX(pattern, ca.mtimes(ca.DM(m), ca.vec(h.map(K)(*step_inputs, lam_rho, lam_v, lam_w))))
    hess_lag, hess_gn = (ca.Function("nlp_hess_l", [x, p, lam_f, lam_g], [hessian], ["x", "p", "lam_f", "lam_g"],
                                     ["triu_hess_gamma_x_x"]) for hessian in (rest + dynamics, rest))
    return jac_g, hess_lag, hess_gn


def unpack(obs: ObservedFields, problem: CalibrationNLP, xs: np.ndarray, opt: CalibrationOptions) -> CalibratedParams:
    """The parameter file of a solution (ramp series one value per transition, T - 1)."""
    lay = problem.layout
    th = lay.segment_values(xs)
    r_on, b_off = lay.ramps(xs)
    segs = [SegmentParams(**{nm: float(th[k, i]) for k, nm in enumerate(PARAM_NAMES)}) for i in range(lay.n)]
    return CalibratedParams(
        name=obs.meta.get("name"),
        capacity_veh_h_lane=CAPACITY, rho_max_veh_km_lane=RHO_MAX, segments=segs,
        on_ramps=[OnRampFit(segment=i, inflow_veh_h=[float(x) for x in np.clip(r_on[j], 0, None)])
                  for j, i in enumerate(lay.on_segments)],
        off_ramps=[OffRampFit(segment=i, split_ratio=[float(x) for x in np.clip(b_off[j], 0, 0.999)])
                   for j, i in enumerate(lay.off_segments)],
        uncontrolled_segments=opt.uncontrolled_segments,
        posted_speed_limit_kmh=obs.meta.get("posted_speed_limit_kmh"),
        boundary_moving_average=opt.boundary_moving_average,
    )


def parameters_on_bounds(problem: CalibrationNLP, cp: CalibratedParams, rel: float = 1e-3) -> dict[str, list[int]]:
    """Segments whose fitted value sits on a bound (within ``rel`` of the range), per parameter."""
    out: dict[str, list[int]] = {}
    segs = cp.segment_list(problem.layout.n)
    for k, nm in enumerate(PARAM_NAMES):
        lo, hi = problem.lower[k], problem.upper[k]
        vals = np.array([getattr(s, nm) for s in segs])
        tol = rel * np.maximum(hi - lo, 1e-9)
        hit = [i for i in range(len(vals)) if hi[i] > lo[i] and (vals[i] - lo[i] < tol[i] or hi[i] - vals[i] < tol[i])]
        if hit:
            out[nm] = hit
    return out


