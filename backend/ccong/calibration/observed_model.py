"""The model of an observed day: boundary series (optionally smoothed), the parameter file's ramp series
(one T-or-T-1 rule), the data's warm-up rows, the exact-plant run from the observed first row with its
divergence and CFL messages, and the fit errors and report."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from ccong.io.errors import DataFormatError
from ccong.io.observed import ObservedFields
from ccong.io.params import CalibratedParams
from ccong.model.metanet import Params, State
from ccong.model.simulate import Exogenous, Trajectory, simulate


def moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """Moving average over ``window`` steps with edge padding (window 2: (x[t-1] + x[t]) / 2, x[0] kept),
    the smoothing metanet-calibration applies to its boundary series."""
    if window <= 1:
        return np.asarray(x, dtype=float).copy()
    left = window // 2
    padded = np.pad(np.asarray(x, dtype=float), (left, window - left - 1), mode="edge")
    return np.convolve(padded, np.ones(window) / window, mode="valid")


def _boundaries(obs: ObservedFields, window: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Upstream demand (veh/h, all lanes of cell 0) and downstream density (veh/km/lane of the last cell)."""
    return (moving_average(obs.flow_veh_h[:, 0], window),
            moving_average(obs.density_veh_km[:, -1] / obs.lanes[-1], window))


def _numeric_params(obs: ObservedFields, cp: CalibratedParams) -> Params:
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


def _exogenous(obs: ObservedFields, cp: CalibratedParams) -> Exogenous:
    """The series of the observed day, T = ``obs.steps`` rows."""
    n, steps = obs.n_segments, obs.steps
    demand, down = _boundaries(obs, cp.boundary_moving_average)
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


def warmup_rows(obs: ObservedFields, window: int = 30, share: float = 0.9) -> int:
    """Leading rows that are the data's warm-up, not traffic: the first row whose vehicle count on the
    modelled cells reaches ``share`` of the median over the next ``window`` rows (5 min at 10 s). On
    I-24 MOTION 11/30 row 0 holds 27 % of the vehicles of the following minutes and 100 s later the
    corridor is full, an inflow no boundary supplies (trajectories entering the record, not vehicles
    entering the road); 7 rows are skipped. Searched within the first tenth of the day."""
    vehicles = obs.density_veh_km[:, 1:-1].sum(axis=1)
    for t in range(max(obs.steps // 10, 1)):
        if vehicles[t] >= share * np.median(vehicles[t : t + window]):
            return t
    return 0


def observed_day(obs: ObservedFields, cp: CalibratedParams) -> ObservedFields:
    """The rows the parameters model: from ``cp.first_step`` (the data's warm-up rows dropped). The ramp
    series of ``cp`` still count from the file's row 0 (T or T - 1 values of the whole file)."""
    if cp.first_step == 0:
        return obs
    if cp.first_step >= obs.steps - 1:
        raise DataFormatError("parameter file", f"first_step = {cp.first_step} leaves no step of the {obs.steps} "
                              "observed", f"give first_step below {obs.steps - 1}", column="first_step")
    return observed_rows(obs, cp.first_step, obs.steps)


def simulate_observed(obs: ObservedFields, cp: CalibratedParams) -> Trajectory:
    """Exact-plant run over the modelled period (from ``cp.first_step``: T - 1 steps) from its first row."""
    exo_day = _exogenous(obs, cp)  # ramp series count from the observed file's row 0
    obs = observed_day(obs, cp)
    p = _numeric_params(obs, cp)
    exo = exo_day.window(cp.first_step, obs.steps - 1)
    rho0 = np.minimum(obs.density_per_lane[0, 1:-1], cp.rho_max_veh_km_lane)
    v0 = obs.speed_kmh[0, 1:-1]
    with np.errstate(invalid="ignore", over="ignore"):  # a diverging run is reported below, not warned
        traj = simulate(p, State(rho0, v0, 0.0), None, exo)
    check_divergence(traj, p, exo)
    return traj


def first_divergence(traj: Trajectory, p: Params) -> tuple[int, int] | None:
    """(step, segment) of the first state whose density leaves [0, rho_max] or turns non-finite (or whose
    speed does), or None: the one rule of a diverged run."""
    bad = ~np.isfinite(traj.rho) | (traj.rho < -1e-6) | (traj.rho > p.rho_max + 1e-6) | ~np.isfinite(traj.v)
    if not bad.any():
        return None
    k, i = (int(x) for x in np.argwhere(bad)[0])
    return k, i


def check_divergence(traj: Trajectory, p: Params, exo: Exogenous) -> None:
    """Refuse a run whose density leaves [0, rho_max] or turns non-finite, naming where and what to do."""
    where = first_divergence(traj, p)
    if where is None:
        return
    k, i = where
    value = traj.rho[k, i]
    split = float(np.max(exo.split_ratio[:k, i])) if k else 0.0
    anticipation = float(p.nu_km2_h[i] * p.step_h**2 / (p.tau_h[i] * p.length_km[i] ** 2))
    causes = []
    if split > 0.5:
        causes.append(f"its off-ramp split reaches {split:.2f} (the exit drains the segment; above ~0.5 is rare)")
    if p.tau_h[i] < p.step_h:
        causes.append(f"tau = {p.tau_h[i] * 3600:.1f} s is below the {p.step_h * 3600:.0f} s step")
    if anticipation > 0.35:
        causes.append(f"the anticipation number nu delta^2/(tau L^2) = {anticipation:.2f} is above 0.35")
    raise DataFormatError(
        "parameter file", f"the model diverges: segment {i} at step {k} has density {value:.1f} veh/km/lane, "
        f"outside [0, rho_max = {p.rho_max:g}]" + (f"; {'; '.join(causes)}" if causes else ""),
        "bound that segment's parameters and ramp series (tau above the step, the anticipation number below "
        "0.35, v_free below L/delta, splits well below 1) and re-calibrate (`ccong calibrate`)",
        column=f"segments[{i}]")


def fit_errors(obs: ObservedFields, traj: Trajectory, p: Params) -> dict[str, float]:
    """MAPE of speed and density (fractions) over steps 1..T-1 and the relative TTS error."""
    v_obs = obs.speed_kmh[1:, 1:-1]
    k_obs = obs.density_per_lane[1:, 1:-1]
    v_sim = traj.v[1 : obs.steps]
    k_sim = traj.rho[1 : obs.steps]
    tts_obs = obs.tts_veh_h(first_step=1)
    tts_sim = traj.tts_veh_h(p)
    return {
        "mape_speed": float(np.mean(np.abs(v_sim - v_obs) / v_obs)),
        "mape_density": float(np.mean(np.abs(k_sim - k_obs) / k_obs)),
        "tts_error": float(abs(tts_sim - tts_obs) / tts_obs),
        "tts_observed_veh_h": tts_obs,
        "tts_simulated_veh_h": tts_sim,
    }


def fit_report(obs: ObservedFields, cp: CalibratedParams,
               params_source: str = "parameter file") -> tuple[dict[str, Any], Trajectory]:
    """The uncontrolled model of an observed day against the day: the three errors, per-segment speed and
    density MAPE, observed vs model TTS, and the exact-plant trajectory (T rows, from the observed first row).
    Errors in the parameters name ``params_source``. (``ccong.calibrate.fit_report`` adds the fit's
    stability: :func:`ccong.calibration.report.fit_report`.)"""
    try:
        traj = simulate_observed(obs, cp)
        obs = observed_day(obs, cp)
        p = _numeric_params(obs, cp)
    except DataFormatError as e:
        raise DataFormatError(params_source, e.problem, e.fix, e.row, e.column) from e
    report: dict[str, Any] = fit_errors(obs, traj, p)
    v_obs, k_obs = obs.speed_kmh[1:, 1:-1], obs.density_per_lane[1:, 1:-1]
    report["segment_mape_speed"] = [float(x) for x in np.mean(np.abs(traj.v[1:] - v_obs) / v_obs, axis=0)]
    report["segment_mape_density"] = [float(x) for x in np.mean(np.abs(traj.rho[1:] - k_obs) / k_obs, axis=0)]
    report["steps"] = obs.steps
    report["first_step"] = cp.first_step
    report["segments"] = obs.n_segments
    return report, traj


def observed_rows(obs: ObservedFields, first: int, last: int) -> ObservedFields:
    """The observed fields of steps ``first`` .. ``last`` - 1 (same cells and meta)."""
    sl = slice(first, last)
    return replace(obs, flow_veh_h=obs.flow_veh_h[sl], density_veh_km=obs.density_veh_km[sl],
                   speed_kmh=obs.speed_kmh[sl], meta=dict(obs.meta))


