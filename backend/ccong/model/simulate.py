"""Forward simulation of METANET over a horizon (exact plant, or the smoothed model for warm starts)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ccong.model.metanet import Params, State, StepExogenous, step
from ccong.model.ops import EXACT, Ops

#: a control plan: the values of each control input (``metanet.SPEED_LIMIT``, ``metanet.RAMP_RATE``) per
#: step, rows = steps; an input that is missing is not controlled
Plan = Mapping[str, np.ndarray]


@dataclass
class Exogenous:
    """Series that drive the model over a horizon of K steps (rows = steps)."""

    demand: np.ndarray  # (K,) veh/h
    rho_downstream: np.ndarray  # (K,) veh/km/lane
    ramp_inflow: np.ndarray  # (K, n) veh/h entering directly (fixed-inflow on-ramps)
    split_ratio: np.ndarray  # (K, n)
    ramp_demand: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))  # (K, r) at queued on-ramps

    def __post_init__(self) -> None:
        if self.ramp_demand.shape[0] != len(self.demand):
            self.ramp_demand = np.zeros((len(self.demand), self.ramp_demand.shape[1] if self.ramp_demand.ndim == 2 else 0))

    @property
    def steps(self) -> int:
        return len(self.demand)

    def window(self, start: int, length: int) -> Exogenous:
        sl = slice(start, start + length)
        return Exogenous(self.demand[sl], self.rho_downstream[sl], self.ramp_inflow[sl], self.split_ratio[sl],
                         self.ramp_demand[sl])

    def at(self, k: int) -> StepExogenous:
        return StepExogenous(self.demand[k], self.rho_downstream[k], self.ramp_inflow[k], self.split_ratio[k],
                             self.ramp_demand[k])


@dataclass
class Trajectory:
    """States at steps 0..K (K+1 rows) and flows at steps 0..K-1 (K rows)."""

    rho: np.ndarray  # (K+1, n) veh/km/lane
    v: np.ndarray  # (K+1, n) km/h
    w: np.ndarray  # (K+1,) veh
    q: np.ndarray  # (K, n) veh/h
    q_origin: np.ndarray  # (K,) veh/h
    ramp_queue: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))  # (K+1, r) veh
    q_ramp: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))  # (K, r) veh/h served by queued ramps

    def __post_init__(self) -> None:
        if self.ramp_queue.shape[0] != len(self.w):
            self.ramp_queue = np.zeros((len(self.w), 0))
        if self.q_ramp.shape[0] != len(self.q_origin):
            self.q_ramp = np.zeros((len(self.q_origin), 0))

    @property
    def finite(self) -> bool:
        """Whether every density and speed is a number (a diverged METANET update leaves NaN or inf)."""
        return bool(np.isfinite(self.rho).all() and np.isfinite(self.v).all())

    @property
    def steps(self) -> int:
        return len(self.q_origin)

    def state(self, k: int) -> State:
        return State(self.rho[k].copy(), self.v[k].copy(), float(self.w[k]), self.ramp_queue[k].copy())

    def queued_veh(self) -> np.ndarray:
        """Vehicles waiting at the origin and every queued on-ramp at each step (K+1,)."""
        return self.w + self.ramp_queue.sum(axis=1)

    def tts_veh_h(self, p: Params) -> float:
        """Total time spent over steps 1..K, veh-h (``total_time_spent``)."""
        return float(total_time_spent(EXACT, p, self))

    def vehicles_present(self, p: Params) -> np.ndarray:
        """Vehicles on the road plus in the origin and ramp queues at each step (K+1,)."""
        return self.rho @ (p.length_km * p.lanes) + self.queued_veh()


def total_time_spent(ops: Ops, p: Params, f: Any) -> Any:
    """Total time spent (the paper's T_C), veh-h: delta * sum over steps 1..K of (rho L lambda + w + sum of
    the ramp queues). Written once for the exact plant, the TTS measure and the window NLP's objective:
    ``f`` has a ``Trajectory``'s rho, w and ramp_queue, as numeric or object arrays."""
    seg_veh = p.length_km * p.lanes
    on_road = np.sum(f.rho[1:] @ seg_veh)
    queued = np.sum(f.w[1:]) + (np.sum(f.ramp_queue[1:]) if np.size(f.ramp_queue) else 0.0)
    return p.step_h * (on_road + queued)


def simulate(p: Params, start: State, plan: Plan | None, exo: Exogenous, ops: Ops = EXACT) -> Trajectory:
    """Run K = ``exo.steps`` steps from ``start`` under ``plan`` (None = no control at all)."""
    k_steps, n, r = exo.steps, p.n, p.n_ramps
    plan = plan or {}
    rho = np.empty((k_steps + 1, n))
    v = np.empty((k_steps + 1, n))
    w = np.empty(k_steps + 1)
    wr = np.empty((k_steps + 1, r))
    q = np.empty((k_steps, n))
    qo = np.empty(k_steps)
    qr = np.empty((k_steps, r))
    rho[0], v[0], w[0] = start.rho, start.v, start.w
    wr[0] = np.asarray(start.ramp_queue, dtype=float) if r else wr[0]
    state = State(rho[0], v[0], w[0], wr[0])
    for k in range(k_steps):
        controls = {name: values[k] for name, values in plan.items()}
        state, flows = step(ops, p, state, controls, exo.at(k))
        rho[k + 1], v[k + 1], w[k + 1], q[k], qo[k] = state.rho, state.v, state.w, flows.q, flows.q_origin
        if r:
            wr[k + 1], qr[k] = state.ramp_queue, flows.q_ramp
    return Trajectory(rho=rho, v=v, w=w, q=q, q_origin=qo, ramp_queue=wr, q_ramp=qr)


def vehicle_balance(p: Params, traj: Trajectory, exo: Exogenous) -> float:
    """Entered - left - (change in vehicles present), veh: zero up to rounding (conservation)."""
    dt = p.step_h
    entered = dt * (exo.demand.sum() + exo.ramp_inflow.sum() + exo.ramp_demand.sum())
    beta = exo.split_ratio
    off = traj.q * beta / (1 - beta)
    left = dt * (traj.q[:, -1].sum() + off.sum())
    present = traj.vehicles_present(p)
    return float(entered - left - (present[-1] - present[0]))
