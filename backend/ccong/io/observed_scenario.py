"""An observed day and its calibrated parameters -> the scenario the engine runs, with the observed fields
beside it (``ccong run --observed``, ``ccong simulate --observed``, the service's observed-day upload)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ccong.io.errors import DataFormatError
from ccong.io.observed import ObservedFields, load_observed
from ccong.io.observed_inputs import observed_day, observed_exogenous, observed_params
from ccong.io.params import CalibratedParams, load_params
from ccong.scenario import ControlZone, InitialState, OffRamp, OnRamp, Scenario, Segment


def scenario_from_observed(
    observed_dir: str | Path, params_path: str | Path
) -> tuple[Scenario, dict[str, np.ndarray]]:
    """The scenario of an observed day and its observed fields.

    Modelled segments are the cells between the two boundary cells; the first cell's flow becomes the
    demand series, the last cell's density the downstream density series; the initial state is the
    observed first row; the first ``uncontrolled_segments`` (default 2) segments are left uncontrolled.
    The scenario runs T - 1 steps, so its states are the T observed rows. The observed dict holds
    ``speed`` (km/h), ``density`` (veh/km/lane) and ``flow`` (veh/h), each (T, n) over the modelled
    segments.
    """
    obs = load_observed(observed_dir)
    cp = load_params(params_path)
    return scenario_from_fields(obs, cp, params_source=str(params_path))


def scenario_from_fields(
    obs: ObservedFields, cp: CalibratedParams, params_source: str = "parameter file"
) -> tuple[Scenario, dict[str, np.ndarray]]:
    try:
        exo_day = observed_exogenous(obs, cp)  # ramp series count from the observed file's row 0
        obs = observed_day(obs, cp)
        p = observed_params(obs, cp)
        # T observed rows are T - 1 transitions: the scenario covers what was observed and what was fitted,
        # not one step more driven by boundary values held past the data (a fit on a stability edge
        # diverged there)
        exo = exo_day.window(cp.first_step, obs.steps - 1)
    except DataFormatError as e:
        raise DataFormatError(params_source, e.problem, e.fix, e.row, e.column) from e
    n, T = obs.n_segments, obs.steps - 1
    segs = cp.segment_list(n)
    if cp.uncontrolled_segments >= n:
        raise DataFormatError(params_source, f"uncontrolled_segments = {cp.uncontrolled_segments} leaves no "
                              f"segment to control ({n} modelled)", f"give a value below {n}",
                              column="uncontrolled_segments")
    rho0 = np.minimum(obs.density_per_lane[0, 1:-1], cp.rho_max_veh_km_lane)
    scenario = Scenario(
        name=str(obs.meta.get("name") or cp.name or Path(obs.source).name or "observed corridor"),
        segments=[Segment(length_km=obs.cell_km, lanes=float(p.lanes[i]), **segs[i].model_dump()) for i in range(n)],
        capacity_veh_h_lane=cp.capacity_veh_h_lane,
        rho_max_veh_km_lane=cp.rho_max_veh_km_lane,
        step_s=obs.step_s,
        steps=T,
        demand_veh_h=[float(x) for x in exo.demand],
        downstream=[float(x) for x in exo.rho_downstream],
        on_ramps=[OnRamp(segment=i, inflow_veh_h=[float(x) for x in exo.ramp_inflow[:, i]])
                  for i in sorted({r.segment for r in cp.on_ramps})],
        off_ramps=[OffRamp(segment=i, split_ratio=[float(x) for x in exo.split_ratio[:, i]])
                   for i in sorted({r.segment for r in cp.off_ramps})],
        control_zone=ControlZone(first_segment=cp.uncontrolled_segments, last_segment=n - 1),
        initial_state=InitialState(density_veh_km_lane=[float(x) for x in rho0],
                                   speed_kmh=[float(x) for x in obs.speed_kmh[0, 1:-1]], queue_veh=0.0),
        posted_speed_limit_kmh=cp.posted_speed_limit_kmh or obs.meta.get("posted_speed_limit_kmh"),
    )
    observed = {
        "speed": obs.speed_kmh[:, 1:-1].copy(),
        "density": obs.density_per_lane[:, 1:-1].copy(),
        "flow": obs.flow_veh_h[:, 1:-1].copy(),
    }
    return scenario, observed
