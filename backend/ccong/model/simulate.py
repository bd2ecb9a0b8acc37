"""Forward simulation of METANET over a horizon (exact plant, or the smoothed model for warm starts)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ccong.model.metanet import Params, step
from ccong.model.ops import EXACT, Ops


@dataclass
class Exogenous:
    """Series that drive the model over a horizon of K steps (rows = steps)."""

    demand: np.ndarray  # (K,) veh/h
    rho_downstream: np.ndarray  # (K,) veh/km/lane
    ramp_inflow: np.ndarray  # (K, n) veh/h
    split_ratio: np.ndarray  # (K, n)

    @property
    def steps(self) -> int:
        return len(self.demand)

    def window(self, start: int, length: int) -> Exogenous:
        sl = slice(start, start + length)
        return Exogenous(self.demand[sl], self.rho_downstream[sl], self.ramp_inflow[sl], self.split_ratio[sl])


@dataclass
class Trajectory:
    """States at steps 0..K (K+1 rows) and flows at steps 0..K-1 (K rows)."""

    rho: np.ndarray  # (K+1, n) veh/km/lane
    v: np.ndarray  # (K+1, n) km/h
    w: np.ndarray  # (K+1,) veh
    q: np.ndarray  # (K, n) veh/h
    q_origin: np.ndarray  # (K,) veh/h

    def tts_veh_h(self, p: Params) -> float:
        """Total time spent over steps 1..K: delta * sum(rho L lambda + w), veh-h (paper, T_C)."""
        on_road = self.rho[1:] @ (p.length_km * p.lanes)
        return float(p.step_h * np.sum(on_road + self.w[1:]))

    def vehicles_present(self, p: Params) -> np.ndarray:
        """Vehicles on the road plus in the origin queue at each step (K+1,)."""
        return self.rho @ (p.length_km * p.lanes) + self.w


def simulate(
    p: Params,
    rho0: np.ndarray,
    v0: np.ndarray,
    w0: float,
    limits: np.ndarray | None,
    exo: Exogenous,
    ops: Ops = EXACT,
) -> Trajectory:
    """Run K = ``exo.steps`` steps from the given state under ``limits`` (K, n_controlled) km/h.

    ``limits=None`` means no speed limit (every limit at the upper bound, above every v_free).
    """
    k_steps, n = exo.steps, p.n
    if limits is None:
        limits = np.full((k_steps, max(p.n_controlled, 0)), 1e6)
    rho = np.empty((k_steps + 1, n))
    v = np.empty((k_steps + 1, n))
    w = np.empty(k_steps + 1)
    q = np.empty((k_steps, n))
    qo = np.empty(k_steps)
    rho[0], v[0], w[0] = rho0, v0, w0
    for k in range(k_steps):
        rho[k + 1], v[k + 1], w[k + 1], q[k], qo[k] = step(
            ops, p, rho[k], v[k], w[k], limits[k],
            exo.demand[k], exo.rho_downstream[k], exo.ramp_inflow[k], exo.split_ratio[k],
        )
    return Trajectory(rho=rho, v=v, w=w, q=q, q_origin=qo)


def vehicle_balance(p: Params, traj: Trajectory, exo: Exogenous) -> float:
    """Entered - left - (change in vehicles present), veh: zero up to rounding (conservation)."""
    dt = p.step_h
    entered = dt * (exo.demand.sum() + exo.ramp_inflow.sum())
    beta = exo.split_ratio
    off = traj.q * beta / (1 - beta)
    left = dt * (traj.q[:, -1].sum() + off.sum())
    present = traj.vehicles_present(p)
    return float(entered - left - (present[-1] - present[0]))
