"""The METANET equations, written once (paper, section "Preliminaries: METANET").

Every engine calls :func:`step`: the exact plant (numpy, ``min``), the smoothed plant used to make
warm starts consistent (numpy, ``sm``), the CasADi and Pyomo window NLPs (object arrays, ``sm``) and
the calibration NLP. Units: km, h, veh/h, veh/km/lane, km/h; ``step_h`` is delta in hours.

    step(ops, params, state, controls, exogenous) -> (next state, this step's flows)

``controls`` maps a control's *input* name to its values this step; each control kind
(``ccong.interventions``) declares the input it feeds. The equations read two:

- ``"speed_limit"`` (km/h, one per controlled segment) caps the desired speed of the speed equation;
- ``"ramp_rate"`` (veh/h, one per metered on-ramp) caps the served flow of those ramps, which enters
  the density equation of their merge segment.

A missing input means that control is absent (no cap, rates at ramp capacity).

Boundary conventions (those of the paper's code):
- the origin feeds segment 0 with the served inflow q_O; the speed "upstream" of segment 0 is v(0),
  so segment 0 has no convection term;
- the density "downstream" of the last segment is the downstream boundary density (0 = free outflow).

The speed floor: each new speed is max(v_next, v_min) (``V_MIN_KMH``; the smoothed engines take the
same family's smooth maximum, ``ops.max``). The paper's METANET has none; without it the anticipation
term at a jam front can drive a speed below zero, flows run backwards and the explicit update diverges
(docs/engine.md, "The speed floor").

On-ramps come in two kinds. A *fixed-inflow* ramp (no capacity given) adds its series directly to its
segment, as the paper does (``StepExogenous.ramp_inflow``). A *queued* ramp (capacity given) has a queue
w_r and serves min(d_r + w_r/delta, rate, C_r (rho_max - rho)/(rho_max - rho_cr)) like the origin
(Kotsialos et al.'s METANET on-ramp; smoothed the same way); only queued ramps can be metered.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ccong.model.ops import Ops

#: control inputs the equations read (see the module doc)
SPEED_LIMIT = "speed_limit"
RAMP_RATE = "ramp_rate"

#: the speed floor v_min, km/h: no speed update goes below it. sym-metanet's ``positive_next_speed``
#: (max(0, v_next)) and the METANET tool's v_min do the same; 0 (not the tool's few km/h) because the
#: I-24 11/30 data has speeds down to 3.1 km/h and its fit down to 2.75 km/h: a 7 km/h floor moved that
#: fit's TTS error from 0.36 to 18.4 %, while 0 already keeps all 168 +-2 % perturbations of it finite
#: (91 diverged without a floor). Runs whose speeds stay >= 0 are unchanged (docs/engine.md, "The speed floor")
V_MIN_KMH = 0.0


def _no_ramps() -> np.ndarray:
    return np.zeros(0)


@dataclass(frozen=True)
class Params:
    """Per-segment parameters (arrays of length n), corridor constants and the queued on-ramps."""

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
    control_first: int  # first segment with a speed limit
    control_last: int  # last segment with a speed limit (inclusive)
    ramp_segment: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))  # (r,) queued on-ramps
    ramp_capacity_veh_h: np.ndarray = field(default_factory=_no_ramps)  # (r,)
    ramp_metered: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))  # (r,)
    ramp_max_queue_veh: np.ndarray = field(default_factory=_no_ramps)  # (r,) inf = no limit (a metering rule)
    v_min_kmh: float | None = V_MIN_KMH  # the speed floor; None = none (the paper's model, for comparisons)

    @property
    def n(self) -> int:
        return len(self.length_km)

    @property
    def n_controlled(self) -> int:
        return self.control_last - self.control_first + 1

    @property
    def n_ramps(self) -> int:
        """Queued on-ramps (each has a queue state)."""
        return len(self.ramp_segment)

    @property
    def n_metered(self) -> int:
        return int(np.count_nonzero(self.ramp_metered))

    def replace(self, **kw: Any) -> Params:
        d = dict(self.__dict__)
        d.update(kw)
        return Params(**d)


@dataclass
class State:
    """The model state at one step: densities and speeds per segment, the origin queue, ramp queues."""

    rho: Any  # (n,) veh/km/lane
    v: Any  # (n,) km/h
    w: Any = 0.0  # veh waiting at the mainline origin
    ramp_queue: Any = field(default_factory=_no_ramps)  # (r,) veh waiting at the queued on-ramps


@dataclass
class StepExogenous:
    """The series that drive one step."""

    demand: Any  # veh/h at the mainline origin
    rho_downstream: Any  # veh/km/lane beyond the last segment (0 = free outflow)
    ramp_inflow: Any  # (n,) veh/h entering directly (fixed-inflow on-ramps)
    split_ratio: Any  # (n,) share of each segment's outflow leaving by an off-ramp
    ramp_demand: Any = field(default_factory=_no_ramps)  # (r,) veh/h arriving at the queued on-ramps


@dataclass
class StepFlows:
    """Flows during one step, veh/h."""

    q: Any  # (n,) rho v lambda
    q_origin: Any  # served at the origin
    q_ramp: Any  # (r,) served by the queued on-ramps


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
        ramp_segment=a.ramp_segment,
        ramp_capacity_veh_h=a.ramp_capacity_veh_h,
        ramp_metered=a.ramp_metered,
        ramp_max_queue_veh=a.ramp_max_queue_veh,
    )


def equilibrium_speed(ops: Ops, p: Params, rho: Any) -> Any:
    """Fundamental diagram V(rho) = v_free exp(-(1/alpha) (rho/rho_cr)^alpha), km/h (paper, eq. V)."""
    return p.v_free_kmh * ops.exp(-((rho / p.rho_cr) ** p.alpha) / p.alpha)


def desired_speed(ops: Ops, p: Params, rho: Any, u: Any | None) -> Any:
    """V capped by the speed limit on the control zone, uncapped elsewhere (paper, eqs. V, V-smooth).

    ``u`` holds the limits of the controlled segments only (length ``p.n_controlled``); None = no limit.
    """
    fd = equilibrium_speed(ops, p, rho)
    a, b = p.control_first, p.control_last + 1
    if u is None or b <= a:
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


def ramp_outflow(ops: Ops, p: Params, rho: Any, queue: Any, demand: Any, rates: Any | None) -> list[Any]:
    """Served flow of each queued on-ramp, veh/h: min(d + w/delta, rate, C (rho_max - rho)/(rho_max - rho_cr))
    at its merge segment; the rate is the ramp capacity C where the ramp is not metered (or no rates)."""
    served: list[Any] = []
    metered = 0
    for j in range(p.n_ramps):
        seg = int(p.ramp_segment[j])
        cap = float(p.ramp_capacity_veh_h[j])
        supply = cap * (p.rho_max - rho[seg]) / (p.rho_max - p.rho_cr[seg])
        available = demand[j] + queue[j] / p.step_h
        if p.ramp_metered[j] and rates is not None:
            served.append(ops.meter(available, supply, rates[metered]))
        else:
            served.append(ops.min(ops.min(supply, available), cap))
        metered += int(bool(p.ramp_metered[j]))
    return served


def _with_ramps(ops: Ops, p: Params, direct: Any, served: list[Any]) -> Any:
    """Per-segment on-ramp inflow: the fixed series plus what each queued ramp serves at its segment."""
    if not served:
        return direct
    # a copy with the served flows added in place (concatenating n scalar parts per step was most of the exact
    # plant's time on a corridor with queued ramps); a symbolic engine's flows need an object array, also where
    # the fixed series are numbers (Pyomo's windows)
    out = np.array(list(direct), dtype=object) if ops.symbolic else np.array(direct, dtype=float)
    for j, flow in enumerate(served):
        seg = int(p.ramp_segment[j])
        out[seg] = out[seg] + flow
    return out


def step(
    ops: Ops, p: Params, state: State, controls: Mapping[str, Any], exo: StepExogenous
) -> tuple[State, StepFlows]:
    """One METANET step (paper, eqs. density-queuing). Returns the next state and this step's flows."""
    dt = p.step_h
    rho, v = state.rho, state.v
    q = rho * v * p.lanes
    q_origin = origin_inflow(ops, p, rho[0], state.w, exo.demand)
    served = ramp_outflow(ops, p, rho, state.ramp_queue, exo.ramp_demand, controls.get(RAMP_RATE))
    q_in = ops.concat(q_origin, q[:-1])
    v_up = ops.concat(v[0], v[:-1])
    rho_down = ops.concat(rho[1:], exo.rho_downstream)
    ramp_in = _with_ramps(ops, p, exo.ramp_inflow, served)

    rho_next = rho + dt / (p.length_km * p.lanes) * (q_in - q / (1 - exo.split_ratio) + ramp_in)
    v_next = (
        v
        + dt / p.tau_h * (desired_speed(ops, p, rho, controls.get(SPEED_LIMIT)) - v)
        + dt / p.length_km * v * (v_up - v)
        - p.nu_km2_h * dt / (p.tau_h * p.length_km) * (rho_down - rho) / (rho + p.kappa)
    )
    if p.v_min_kmh is not None:
        v_next = ops.max(v_next, p.v_min_kmh)
    w_next = state.w + dt * (exo.demand - q_origin)
    if served:
        queue_next = ops.concat(*[state.ramp_queue[j] + dt * (exo.ramp_demand[j] - s) for j, s in enumerate(served)])
        q_ramp = ops.concat(*served)
    else:
        queue_next = state.ramp_queue
        q_ramp = state.ramp_queue
    return State(rho_next, v_next, w_next, queue_next), StepFlows(q, q_origin, q_ramp)
