"""A fit's stability: does the exact model survive small changes of what the calibration fitted?

A fit can meet every error goal and still sit on a stability edge: on I-24 11/30 the shipped fit
(before METANET's speed floor) diverged under 91 of the 168 single-parameter changes of +-2 %
(14 segments x 6 parameters x 2 signs). A planner's analysis runs that model under control, far from
the fitted trajectory, so a fit that breaks under a 2 % change is not one to trust. :func:`stability`
moves each fitted parameter of each segment, and each ramp series as a whole, by -``perturbation`` and
+``perturbation`` (one at a time, everything else held), re-simulates the observed day on the exact
plant and counts the runs that diverge (density outside [0, rho_max] or not finite, the rule of
:func:`ccong.calibration.observed_model.check_divergence`).
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass
from typing import Any

import numpy as np

from ccong.calibration.observed_model import check_divergence, first_divergence
from ccong.calibration.options import PARAM_NAMES
from ccong.io.observed import ObservedFields
from ccong.io.observed_inputs import observed_day, observed_exogenous, observed_params
from ccong.io.params import CalibratedParams
from ccong.model.batch import simulate_runs
from ccong.model.metanet import Params, State
from ccong.model.simulate import Exogenous, simulate

#: the change each fitted quantity is moved by, as a share of its value (the issue's +-2 %)
STABILITY_PERTURBATION = 0.02
#: the numeric model's field of each fitted parameter (tau and nu are stored per hour there)
_FIELDS = {"tau_s": "tau_h", "nu_km2_h": "nu_km2_h", "kappa_veh_km_lane": "kappa",
           "rho_cr_veh_km_lane": "rho_cr", "v_free_kmh": "v_free_kmh", "alpha": "alpha"}
#: the changed runs simulated together (``ccong.model.batch``: 25-28x less CPU on I-24, the same report); False is
#: the baseline of one simulation per run, which ``bench/bench_batch.py`` measures against
RUNS_AT_ONCE = True
#: the names the report gives the ramp series' perturbations
ON_RAMP, OFF_RAMP = "on_ramp_inflow", "off_ramp_split"


@dataclass(frozen=True)
class Perturbation:
    segment: int
    parameter: str  # one of PARAM_NAMES, ON_RAMP or OFF_RAMP
    sign: int  # -1 or +1


def perturbations(n: int, on_segments: list[int], off_segments: list[int]) -> list[Perturbation]:
    """Every single change the check tries: each parameter of each segment, then each ramp series."""
    out = [Perturbation(i, name, sign) for name in PARAM_NAMES for i in range(n) for sign in (-1, 1)]
    out += [Perturbation(i, ON_RAMP, sign) for i in on_segments for sign in (-1, 1)]
    out += [Perturbation(i, OFF_RAMP, sign) for i in off_segments for sign in (-1, 1)]
    return out


def _moved(p: Params, exo: Exogenous, change: Perturbation, rel: float) -> tuple[Params, Exogenous]:
    factor = 1.0 + change.sign * rel
    if change.parameter in _FIELDS:
        field = _FIELDS[change.parameter]
        values = np.array(getattr(p, field), dtype=float, copy=True)
        values[change.segment] *= factor
        return p.replace(**{field: values}), exo
    if change.parameter == ON_RAMP:
        inflow = exo.ramp_inflow.copy()
        inflow[:, change.segment] *= factor
        return p, Exogenous(exo.demand, exo.rho_downstream, inflow, exo.split_ratio, exo.ramp_demand)
    split = exo.split_ratio.copy()
    split[:, change.segment] = np.clip(split[:, change.segment] * factor, 0.0, 0.999)
    return p, Exogenous(exo.demand, exo.rho_downstream, exo.ramp_inflow, split, exo.ramp_demand)


def stability(obs: ObservedFields, cp: CalibratedParams, perturbation: float = STABILITY_PERTURBATION,
              speed_floor: bool = True, at_once: bool | None = None) -> dict[str, Any]:
    """The stability report of the fit ``cp`` of the day ``obs`` (the whole file, as
    :func:`ccong.calibration.observed_model.simulate_observed` takes it).

    ``tried`` runs, ``diverged`` of them diverged; ``stable`` when none did. ``worst``: the diverging
    change whose run broke first (segment, parameter, sign, and where: ``step``, ``at_segment``,
    ``density``); when none diverged, the change that moved the model's TTS most (``tts_change``, a
    share). ``diverged_by_parameter`` counts the divergences per parameter; ``diverging`` lists them
    (segment, parameter, sign); ``wall_s`` the check's time. ``speed_floor=False`` runs the paper's METANET
    (no speed floor): how far the fit itself is from the edge the floor now catches (a measurement; the
    check a fit's report carries is with the floor). ``at_once`` (default :data:`RUNS_AT_ONCE`): every changed
    run in one batched simulation (``ccong.model.batch``, the same trajectories); False runs them one by one."""
    started = time.perf_counter()
    exo_day = observed_exogenous(obs, cp)
    day = observed_day(obs, cp)
    p = observed_params(day, cp)
    if not speed_floor:
        p = p.replace(v_min_kmh=None)
    exo = exo_day.window(cp.first_step, day.steps - 1)
    start = State(np.minimum(day.density_per_lane[0, 1:-1], cp.rho_max_veh_km_lane), day.speed_kmh[0, 1:-1], 0.0)
    with np.errstate(all="ignore"):
        base = simulate(p, start, None, exo)
    check_divergence(base, p, exo)  # the fit itself must run: its message names where it breaks
    base_tts = base.tts_veh_h(p)
    changes = perturbations(day.n_segments, sorted({r.segment for r in cp.on_ramps}),
                            sorted({o.segment for o in cp.off_ramps}))
    broke: list[tuple[Perturbation, int, int, float]] = []
    moved_most: tuple[Perturbation, float] | None = None
    moved = [_moved(p, exo, change, perturbation) for change in changes]
    with np.errstate(all="ignore"):  # a diverging run is what is counted, not warned about
        if RUNS_AT_ONCE if at_once is None else at_once:
            runs = simulate_runs([m[0] for m in moved], start, [m[1] for m in moved])
        else:
            runs = [simulate(p2, start, None, exo2) for p2, exo2 in moved]
    for change, (p2, _), traj in zip(changes, moved, runs, strict=True):
        where = first_divergence(traj, p2)
        if where is not None:
            broke.append((change, *where, float(traj.rho[where])))
            continue
        tts_change = float(traj.tts_veh_h(p2) / base_tts - 1.0) if base_tts > 0 else 0.0
        if moved_most is None or abs(tts_change) > abs(moved_most[1]):
            moved_most = (change, tts_change)
    worst: dict[str, Any] | None = None
    if broke:
        change, k, i, rho = min(broke, key=lambda b: b[1])
        worst = {**_named(change), "step": k, "at_segment": i, "density": rho if np.isfinite(rho) else None}
    elif moved_most is not None:
        worst = {**_named(moved_most[0]), "tts_change": moved_most[1]}
    return {
        "perturbation": perturbation,
        "tried": len(changes),
        "diverged": len(broke),
        "stable": not broke,
        "worst": worst,
        "diverged_by_parameter": dict(Counter(b[0].parameter for b in broke)),
        "diverging": [_named(b[0]) for b in broke],
        "wall_s": time.perf_counter() - started,
    }


def _named(change: Perturbation) -> dict[str, Any]:
    return {"segment": change.segment, "parameter": change.parameter, "sign": "+" if change.sign > 0 else "-"}


def stability_line(report: dict[str, Any]) -> str:
    """One line for a person: how many changes diverged, and the first to break."""
    pct = f"{100 * report['perturbation']:g} %"
    if report["stable"]:
        return f"stable: none of {report['tried']} changes of +-{pct} diverges"
    w = report["worst"]
    return (f"UNSTABLE: {report['diverged']} of {report['tried']} changes of +-{pct} diverge the model (first: "
            f"{w['parameter']} of segment {w['segment']} {w['sign']}{pct}, segment {w['at_segment']} at step "
            f"{w['step']})")
