"""The model inputs of an observed day from its fields and a parameter file: the numeric METANET
parameters, the boundary series (optionally smoothed), the ramp series (one T-or-T-1 rule), and the rows the
parameters model. Shared by the scenario of an observed day (:mod:`ccong.io.observed_scenario`) and the
calibration (:mod:`ccong.calibration`), which imports them from here: io imports nothing of the calibration."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ccong.io.errors import DataFormatError
from ccong.io.observed import ObservedFields
from ccong.io.params import CalibratedParams
from ccong.model.metanet import Params
from ccong.model.simulate import Exogenous


def moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """Moving average over ``window`` steps with edge padding (window 2: (x[t-1] + x[t]) / 2, x[0] kept),
    the smoothing metanet-calibration applies to its boundary series."""
    if window <= 1:
        return np.asarray(x, dtype=float).copy()
    left = window // 2
    padded = np.pad(np.asarray(x, dtype=float), (left, window - left - 1), mode="edge")
    return np.convolve(padded, np.ones(window) / window, mode="valid")


def observed_boundaries(obs: ObservedFields, window: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Upstream demand (veh/h, all lanes of cell 0) and downstream density (veh/km/lane of the last cell)."""
    return (moving_average(obs.flow_veh_h[:, 0], window),
            moving_average(obs.density_veh_km[:, -1] / obs.lanes[-1], window))


def observed_params(obs: ObservedFields, cp: CalibratedParams) -> Params:
    n = obs.n_segments
    segs = cp.segment_list(n)
    if len(segs) != n:
        raise DataFormatError(
            "parameter file", f"{len(segs)} segments but the observed fields have {n} modelled cells",
            f"give {n} entries in 'segments' (cells between the two boundary cells), or one object for all",
            column="segments",
        )

    limit = obs.cell_km / (obs.step_s / 3600.0)
    for i, seg in enumerate(segs):
        if seg.v_free_kmh > limit + 1e-9:
            raise DataFormatError(
                "parameter file", f"segment {i}: v_free = {seg.v_free_kmh:.1f} km/h is above the CFL speed L/delta = "
                f"{limit:.1f} km/h ({obs.cell_km * 1000:g} m cells, {obs.step_s:g} s steps): the explicit update "
                "would skip cells", f"cap v_free at {limit:.0f} km/h (`ccong import-params --cap-cfl`), or give fields "
                f"with a step <= {obs.cell_km / seg.v_free_kmh * 3600:.2f} s", column=f"segments[{i}].v_free_kmh")
    lanes = (cp.source or {}).get("num_lanes")
    if isinstance(lanes, list) and len(lanes) == n and not np.allclose(lanes, obs.lanes[1:-1], atol=0.01):
        i = int(np.argmax(~np.isclose(lanes, obs.lanes[1:-1], atol=0.01)))
        raise DataFormatError("parameter file", f"segment {i} was calibrated with {lanes[i]:g} lanes but the fields "
                              f"have {obs.lanes[i + 1]:g}", "give the fields the parameters were calibrated on",
                              column="source.num_lanes")

    def col(name: str) -> np.ndarray:
        return np.array([getattr(s, name) for s in segs], dtype=float)

    return Params(
        length_km=np.full(n, obs.cell_km), lanes=obs.lanes[1:-1].astype(float), v_free_kmh=col("v_free_kmh"),
        rho_cr=col("rho_cr_veh_km_lane"), alpha=col("alpha"), tau_h=col("tau_s") / 3600.0,
        nu_km2_h=col("nu_km2_h"), kappa=col("kappa_veh_km_lane"), capacity_veh_h_lane=cp.capacity_veh_h_lane,
        rho_max=cp.rho_max_veh_km_lane, step_h=obs.step_s / 3600.0, control_first=0, control_last=-1,
    )


def ramp_series(value: float | list[float], steps: int, what: str) -> np.ndarray:
    """One ramp series on a day of ``steps`` observed steps (T): a constant, T values (one per step;
    the last drives no transition of the observed period) or T - 1 (one per transition, as the
    calibration writes them; the last is held for step T). The one rule for every reader."""
    if isinstance(value, int | float):
        return np.full(steps, float(value))
    arr = np.asarray(value, dtype=float)
    if len(arr) == steps:
        return arr
    if len(arr) == steps - 1:
        return np.append(arr, arr[-1])
    raise DataFormatError("parameter file", f"{what} has {len(arr)} values but the fields have {steps} steps",
                          f"give {steps} or {steps - 1} values (one per step or per transition), or one constant",
                          column=what)


def observed_exogenous(obs: ObservedFields, cp: CalibratedParams) -> Exogenous:
    """The series of the observed day, T = ``obs.steps`` rows."""
    n, steps = obs.n_segments, obs.steps
    demand, down = observed_boundaries(obs, cp.boundary_moving_average)
    ramps = np.zeros((steps, n))
    split = np.zeros((steps, n))
    for j, r in enumerate(cp.on_ramps):
        if r.segment >= n:
            raise DataFormatError("parameter file", f"on_ramps[{j}].segment = {r.segment} is outside 0..{n - 1}",
                                  "count modelled segments from 0 (cell 1 of the fields)", column=f"on_ramps[{j}]")
        ramps[:, r.segment] += ramp_series(r.inflow_veh_h, steps, f"on_ramps[{j}].inflow_veh_h")
    for j, o in enumerate(cp.off_ramps):
        if o.segment >= n:
            raise DataFormatError("parameter file", f"off_ramps[{j}].segment = {o.segment} is outside 0..{n - 1}",
                                  "count modelled segments from 0 (cell 1 of the fields)", column=f"off_ramps[{j}]")
        split[:, o.segment] = ramp_series(o.split_ratio, steps, f"off_ramps[{j}].split_ratio")
    return Exogenous(demand, down, ramps, split)


def observed_day(obs: ObservedFields, cp: CalibratedParams) -> ObservedFields:
    """The rows the parameters model: from ``cp.first_step`` (the data's warm-up rows dropped). The ramp
    series of ``cp`` still count from the file's row 0 (T or T - 1 values of the whole file)."""
    if cp.first_step == 0:
        return obs
    if cp.first_step >= obs.steps - 1:
        raise DataFormatError("parameter file", f"first_step = {cp.first_step} leaves no step of the {obs.steps} "
                              "observed", f"give first_step below {obs.steps - 1}", column="first_step")
    return observed_rows(obs, cp.first_step, obs.steps)


def observed_rows(obs: ObservedFields, first: int, last: int) -> ObservedFields:
    """The observed fields of steps ``first`` .. ``last`` - 1 (same cells and meta)."""
    sl = slice(first, last)
    return replace(obs, flow_veh_h=obs.flow_veh_h[sl], density_veh_km=obs.density_veh_km[sl],
                   speed_kmh=obs.speed_kmh[sl], meta=dict(obs.meta))
