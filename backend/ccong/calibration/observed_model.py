"""The model of an observed day: the data's warm-up rows, the exact-plant run from the observed first row
(on the inputs of :mod:`ccong.io.observed_inputs`) with its divergence messages, and the fit errors and
report."""

from __future__ import annotations

from typing import Any

import numpy as np

from ccong.io.errors import DataFormatError
from ccong.io.observed import ObservedFields
from ccong.io.observed_inputs import observed_day, observed_exogenous, observed_params
from ccong.io.params import CalibratedParams
from ccong.model.metanet import Params, State
from ccong.model.simulate import Exogenous, Trajectory, simulate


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


def simulate_observed(obs: ObservedFields, cp: CalibratedParams) -> Trajectory:
    """Exact-plant run over the modelled period (from ``cp.first_step``: T - 1 steps) from its first row."""
    exo_day = observed_exogenous(obs, cp)  # ramp series count from the observed file's row 0
    obs = observed_day(obs, cp)
    p = observed_params(obs, cp)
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
    Errors in the parameters name ``params_source``. (``ccong.calibration.fit.fit_report`` adds the fit's
    stability: :func:`ccong.calibration.report.fit_report`.)"""
    try:
        traj = simulate_observed(obs, cp)
        obs = observed_day(obs, cp)
        p = observed_params(obs, cp)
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


