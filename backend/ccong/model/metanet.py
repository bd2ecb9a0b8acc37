"""The METANET equations, written once (paper, section "Preliminaries: METANET").

Every engine calls :func:`step`: the exact plant (numpy, ``min``), the smoothed plant used to make
warm starts consistent (numpy, ``sm``), the CasADi and Pyomo window NLPs (object arrays, ``sm``) and
the calibration NLP. Units: km, h, veh/h, veh/km/lane, km/h; ``step_h`` is delta in hours.

Boundary conventions (those of the paper's code):
- the origin feeds segment 0 with the served inflow q_O; the speed "upstream" of segment 0 is v(0),
  so segment 0 has no convection term;
- the density "downstream" of the last segment is the downstream boundary density (0 = free outflow).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ccong.model.ops import Ops


@dataclass(frozen=True)
class Params:
    """Per-segment parameters (arrays of length n) and corridor constants."""

    length_km: np.ndarray
    lanes: np.ndarray
    v_free_kmh: Any
    rho_cr: Any  # veh/km/lane
    alpha: Any
    tau_h: Any  # relaxation time in hours
    nu_km2_h: Any
    kappa: Any  # veh/km/lane
    capacity_veh_h_lane: float
    rho_max: float  # veh/km/lane
    step_h: float
    control_first: int  # first controlled segment
    control_last: int  # last controlled segment (inclusive)

    @property
    def n(self) -> int:
        return len(self.length_km)

    @property
    def n_controlled(self) -> int:
        return self.control_last - self.control_first + 1

    def replace(self, **kw: Any) -> Params:
        d = dict(self.__dict__)
        d.update(kw)
        return Params(**d)


def params_from_arrays(a: Any) -> Params:
    """Build :class:`Params` from :class:`ccong.scenario.ScenarioArrays`."""
    idx = np.flatnonzero(a.control_mask)
    first, last = (int(idx[0]), int(idx[-1])) if idx.size else (0, -1)
    return Params(
        length_km=a.length_km,
        lanes=a.lanes,
        v_free_kmh=a.v_free_kmh,
        rho_cr=a.rho_cr_veh_km_lane,
        alpha=a.alpha,
        tau_h=a.tau_s / 3600.0,
        nu_km2_h=a.nu_km2_h,
        kappa=a.kappa_veh_km_lane,
        capacity_veh_h_lane=a.capacity_veh_h_lane,
        rho_max=a.rho_max_veh_km_lane,
        step_h=a.step_h,
        control_first=first,
        control_last=last,
    )


def equilibrium_speed(ops: Ops, p: Params, rho: Any) -> Any:
    """Fundamental diagram V(rho) = v_free exp(-(1/alpha) (rho/rho_cr)^alpha), km/h (paper, eq. V)."""
    return p.v_free_kmh * ops.exp(-((rho / p.rho_cr) ** p.alpha) / p.alpha)


def desired_speed(ops: Ops, p: Params, rho: Any, u: Any) -> Any:
    """V capped by the speed limit on the control zone, uncapped elsewhere (paper, eqs. V, V-smooth).

    ``u`` holds the limits of the controlled segments only (length ``p.n_controlled``).
    """
    fd = equilibrium_speed(ops, p, rho)
    a, b = p.control_first, p.control_last + 1
    if b <= a:
        return fd
    return ops.concat(fd[:a], ops.cap(fd[a:b], u), fd[b:])


def origin_inflow(ops: Ops, p: Params, rho_first: Any, w: Any, demand: Any) -> Any:
    """Served inflow q_O = min(d + w/delta, lambda Q, lambda Q (rho_max - rho)/(rho_max - rho_cr)), veh/h.

    Smoothed as sm(sm(congestion term, d + w/delta), lambda Q) (paper, eq. merge-smooth).
    """
    lam_q = p.lanes[0] * p.capacity_veh_h_lane
    rho_cr0 = p.rho_cr[0]
    supply = lam_q * (p.rho_max - rho_first) / (p.rho_max - rho_cr0)
    return ops.min(ops.min(supply, demand + w / p.step_h), lam_q)


def step(
    ops: Ops,
    p: Params,
    rho: Any,
    v: Any,
    w: Any,
    u: Any,
    demand: Any,
    rho_downstream: Any,
    ramp_inflow: Any,
    split_ratio: Any,
) -> tuple[Any, Any, Any, Any, Any]:
    """One METANET step (paper, eqs. density-queuing).

    Returns (rho_next, v_next, w_next, q, q_origin): next densities (veh/km/lane), speeds (km/h),
    origin queue (veh), and this step's flows q = rho v lambda (veh/h) and served inflow (veh/h).
    """
    dt = p.step_h
    q = rho * v * p.lanes
    q_origin = origin_inflow(ops, p, rho[0], w, demand)
    q_in = ops.concat(q_origin, q[:-1])
    v_up = ops.concat(v[0], v[:-1])
    rho_down = ops.concat(rho[1:], rho_downstream)

    rho_next = rho + dt / (p.length_km * p.lanes) * (q_in - q / (1 - split_ratio) + ramp_inflow)
    v_next = (
        v
        + dt / p.tau_h * (desired_speed(ops, p, rho, u) - v)
        + dt / p.length_km * v * (v_up - v)
        - p.nu_km2_h * dt / (p.tau_h * p.length_km) * (rho_down - rho) / (rho + p.kappa)
    )
    w_next = w + dt * (demand - q_origin)
    return rho_next, v_next, w_next, q, q_origin
