"""Shared data for the corridor tests: a synthetic observed day made by the exact model."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ccong.io.observed import ObservedFields
from ccong.io.params import CalibratedParams, OffRampFit, OnRampFit
from ccong.model.metanet import Params, State
from ccong.model.simulate import Exogenous, simulate
from ccong.scenario import SegmentParams

REPO = Path(__file__).resolve().parents[2]
I24 = REPO.parent / "shared" / "data" / "i24-westbound-2022-11-30"
EXAMPLES = REPO / "examples"

#: the true parameters of the synthetic day (within the calibration bounds)
TRUE = {"tau_s": 20.0, "nu_km2_h": 25.0, "kappa_veh_km_lane": 30.0, "rho_cr_veh_km_lane": 30.0,
        "v_free_kmh": 105.0, "alpha": 1.8}


def synthetic_day(steps: int = 150, n: int = 5) -> tuple[ObservedFields, dict[str, np.ndarray]]:
    """Fields of n modelled segments + 2 boundary cells, simulated by the exact plant.

    Cell 0 supplies the demand, the last cell a downstream density that rises mid-period (a jam that
    backs up); one on-ramp (cell 2) and one off-ramp (cell 4) with known series.
    """
    lanes = np.array([3.0] * n)
    lanes[-2:] = 2.0
    dt_h = 10.0 / 3600.0
    p = Params(
        length_km=np.full(n, 0.4), lanes=lanes, v_free_kmh=np.full(n, TRUE["v_free_kmh"]),
        rho_cr=np.full(n, TRUE["rho_cr_veh_km_lane"]), alpha=np.full(n, TRUE["alpha"]),
        tau_h=np.full(n, TRUE["tau_s"] / 3600.0), nu_km2_h=np.full(n, TRUE["nu_km2_h"]),
        kappa=np.full(n, TRUE["kappa_veh_km_lane"]), capacity_veh_h_lane=2400.0, rho_max=180.0, step_h=dt_h,
        control_first=0, control_last=-1,
    )
    t = np.arange(steps)
    demand = 3300.0 + 900.0 * np.sin(np.pi * t / steps)
    down = 25.0 + 35.0 * np.clip(np.minimum(t - steps * 0.3, steps * 0.7 - t) / 15.0, 0.0, 1.0)
    ramps = np.zeros((steps, n))
    ramps[:, 1] = 500.0 + 200.0 * np.cos(2 * np.pi * t / steps)
    split = np.zeros((steps, n))
    split[:, 3] = 0.15
    exo = Exogenous(demand, down, ramps, split)
    rho0 = np.full(n, 22.0)
    v0 = np.full(n, 95.0)
    traj = simulate(p, State(rho0, v0, 0.0), None, exo)
    c = n + 2
    all_lanes = np.concatenate([[3.0], lanes, [2.0]])
    v = np.empty((steps, c))
    k = np.empty((steps, c))
    v[:, 1:-1] = traj.v[:steps]
    k[:, 1:-1] = traj.rho[:steps] * lanes
    v[:, 0] = traj.v[:steps, 0]
    k[:, 0] = demand / v[:, 0]
    k[:, -1] = down * all_lanes[-1]
    v[:, -1] = traj.v[:steps, -1]
    q = k * v
    on = np.zeros(c, dtype=bool)
    on[2] = True
    off = np.zeros(c, dtype=bool)
    off[4] = True
    obs = ObservedFields(flow_veh_h=q, density_veh_km=k, speed_kmh=v, lanes=all_lanes, on_ramp=on, off_ramp=off,
                         cell_km=0.4, step_s=10.0, meta={"name": "synthetic"}, source="synthetic")
    return obs.validate(), {"ramp": ramps[:, 1], "split": split[:, 3]}


def true_params(obs: ObservedFields, truth: dict[str, np.ndarray], **segment: float) -> CalibratedParams:
    """The synthetic day's true parameter file, with ``segment``'s values on every segment instead."""
    seg = SegmentParams(**{**TRUE, **segment})
    return CalibratedParams(
        segments=[seg] * obs.n_segments,
        on_ramps=[OnRampFit(segment=1, inflow_veh_h=[float(x) for x in truth["ramp"][:-1]])],
        off_ramps=[OffRampFit(segment=3, split_ratio=[float(x) for x in truth["split"][:-1]])])


def edge_fit(obs: ObservedFields, truth: dict[str, np.ndarray]) -> CalibratedParams:
    """The true parameters with the shortest relaxation time (to 0.01 s) at which the synthetic day still runs
    on the exact model: near half the 10 s step the explicit speed update barely damps, so the fit runs but
    small changes of many parameters make it oscillate until a cell empties (found by bisection, so it holds
    whatever floor or detail of the model moves the edge: 6.25 s without a speed floor, 6.15 s with 7 km/h)."""
    from ccong.calibration.fit import simulate_observed
    from ccong.io.errors import DataFormatError

    def runs(tau: float) -> bool:
        try:
            simulate_observed(obs, true_params(obs, truth, tau_s=tau))
        except DataFormatError:
            return False
        return True

    lo, hi = 3.0, 10.0
    assert runs(hi) and not runs(lo)
    while hi - lo > 0.01:
        mid = (lo + hi) / 2
        lo, hi = (lo, mid) if runs(mid) else (mid, hi)
    return true_params(obs, truth, tau_s=hi)


@pytest.fixture(scope="session")
def synthetic() -> tuple[ObservedFields, dict[str, np.ndarray]]:
    return synthetic_day()
