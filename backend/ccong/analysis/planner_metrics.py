"""Planner metrics beside controllable congestion, computed from the same fields.

For fields rho (veh/km/lane), v (km/h), q (veh/h, all lanes) over the segments of a scenario, with
cell length L_i, lanes lambda_i and step delta:

- VHT = delta sum rho L lambda (+ queue) [veh-h] (= TTS of the paper when given states 1..T);
- VKT = delta sum q L [veh-km], VMT = VKT / 1.609344 [veh-mi];
- free-flow time T_FF = delta sum q L / v_free [veh-h]; delay = VHT - T_FF (the paper's T_UC - T_FF);
- travel time index TTI = VHT / T_FF (the corridor's mean travel time over its free-flow time);
- PHED threshold speed = max(20 mph, 0.6 x posted limit); excessive delay = delta sum over cells whose
  speed is below the threshold of (rho L lambda - q L / v_threshold) [veh-h]; PHED = excessive delay x
  vehicle occupancy [person-h] (FHWA's peak-hour excessive delay, for this period).

All inputs are metric; miles appear only in the ``*_mi`` / ``*_mph`` outputs.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ccong.scenario import Scenario
from ccong.units import KM_PER_MI

PHED_FLOOR_MPH = 20.0
PHED_FRACTION_OF_LIMIT = 0.6


def phed_threshold_kmh(posted_limit_kmh: float) -> float:
    """FHWA excessive-delay threshold: 20 mph or 60 % of the posted limit, the greater (km/h)."""
    return max(PHED_FLOOR_MPH * KM_PER_MI, PHED_FRACTION_OF_LIMIT * posted_limit_kmh)


def planner_metrics(
    scenario: Scenario,
    rho: np.ndarray,
    v: np.ndarray,
    q: np.ndarray,
    queue: np.ndarray | None = None,
    vehicle_occupancy: float = 1.0,
) -> dict[str, Any]:
    """VHT, VMT, delay, travel time index and PHED of fields over the scenario's segments.

    ``rho`` and ``v`` may have one more row than ``q`` (states 0..T with flows 0..T-1, as the engine
    stores them): then states 1..T are used, as in the paper's TTS. ``queue`` (veh, one per state row)
    adds the origin queue to VHT and delay. Speeds of 0 count as fully delayed.
    """
    rho = np.asarray(rho, dtype=float)
    v = np.asarray(v, dtype=float)
    q = np.asarray(q, dtype=float)
    n = scenario.n_segments
    for name, arr in (("rho", rho), ("v", v), ("q", q)):
        if arr.ndim != 2 or arr.shape[1] != n:
            raise ValueError(f"{name} must be (steps, {n}) for this scenario's {n} segments; got {arr.shape}")
    if rho.shape != v.shape:
        raise ValueError(f"rho {rho.shape} and v {v.shape} must have the same shape")
    w = None if queue is None else np.asarray(queue, dtype=float)
    if rho.shape[0] == q.shape[0] + 1:
        rho, v = rho[1:], v[1:]
        w = None if w is None else w[1:]
    elif rho.shape[0] != q.shape[0]:
        raise ValueError(f"q has {q.shape[0]} rows; rho and v need the same number or one more")
    a = scenario.arrays
    dt = scenario.step_h
    length, lanes, v_free = a.length_km, a.lanes, a.v_free_kmh
    veh_on_road = rho * length * lanes  # veh per cell
    queue_vh = 0.0 if w is None else float(dt * np.sum(w))
    vht = float(dt * veh_on_road.sum()) + queue_vh
    vkt = float(dt * np.sum(q * length))
    t_ff = float(dt * np.sum(q * length / v_free))
    posted = scenario.posted_speed_limit_kmh or float(np.min(v_free))
    thr = phed_threshold_kmh(posted)
    slow = v < thr
    excess_cell = np.where(slow, veh_on_road - q * length / thr, 0.0)
    excessive = float(dt * np.sum(np.maximum(excess_cell, 0.0))) + queue_vh
    hours = scenario.steps * dt if q.shape[0] == scenario.steps else q.shape[0] * dt
    return {
        "vht_veh_h": vht,
        "vkt_veh_km": vkt,
        "vmt_veh_mi": vkt / KM_PER_MI,
        "free_flow_time_veh_h": t_ff,
        "delay_veh_h": vht - t_ff,
        "travel_time_index": vht / t_ff if t_ff > 0 else float("nan"),
        "mean_speed_kmh": vkt / (vht - queue_vh) if vht - queue_vh > 0 else float("nan"),
        "phed_threshold_kmh": thr,
        "phed_threshold_mph": thr / KM_PER_MI,
        "posted_speed_limit_kmh": posted,
        "excessive_delay_veh_h": excessive,
        "phed_person_h": excessive * vehicle_occupancy,
        "vehicle_occupancy": vehicle_occupancy,
        "period_h": hours,
    }
