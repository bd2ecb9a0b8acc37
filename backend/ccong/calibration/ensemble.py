"""A calibration ensemble (issue 29): K fits of one observed day from different bound sets and starts, each
with its in-sample and hold-out errors and its stability (:mod:`ccong.calibration.stability`).

One fit of I-24 11/30 lands in one local optimum; equally good fits (every error goal met) of the same
day gave controllable congestion from 61.0 to 69.9 %. The ensemble makes that spread a result: the
members *kept* are those that meet the error goals in sample (:data:`ERROR_GOALS`) and pass the
stability check; an analysis runs its MPC on each of them (:mod:`ccong.analysis.ensemble_run`).

Members (:func:`member_specs`): member 0 is the default calibration (``ccong calibrate`` as it ships);
then the bound sets of the issue (tau >= 15 / 12 / 10 s, kappa >= 10 / 20 veh/km/lane) from the data
start; then, for K above those, the bound sets again from a start drawn at random within the bounds
(seeded by the member's index, so an ensemble is reproducible). The members are independent and run in
a process pool (``workers``).
"""

from __future__ import annotations

import json
import time
import traceback
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from ccong.calibration.options import PARAM_NAMES, CalibrationBounds, CalibrationOptions
from ccong.io.errors import DataFormatError
from ccong.io.observed import ObservedFields
from ccong.io.params import CalibratedParams, load_params, save_params
from ccong.scenario import SegmentParams

ENSEMBLE_FORMAT = "ccong-ensemble/1"
#: the in-sample goals a member must meet to be kept (fractions): the paper's TTS error and the product's
#: speed and density MAPE goals
ERROR_GOALS = {"tts_error": 0.023, "mape_speed": 0.20, "mape_density": 0.18}
#: (tau_s lower bound, kappa lower bound) of the members after member 0 (the defaults: 20 s, 5), in order
BOUND_SETS: tuple[tuple[float, float], ...] = ((20.0, 5.0), (15.0, 5.0), (20.0, 10.0), (20.0, 20.0), (15.0, 10.0),
                                               (15.0, 20.0), (12.0, 10.0), (10.0, 10.0))


@dataclass(frozen=True)
class MemberSpec:
    """One member: its bound overrides and its start ("data": the fundamental-diagram start of the
    calibration; "random": parameters drawn uniformly within the bounds, seeded by ``seed``)."""

    index: int
    tau_min_s: float
    kappa_min: float
    start: str = "data"
    seed: int | None = None

    @property
    def label(self) -> str:
        start = "data start" if self.start == "data" else f"random start {self.seed}"
        return f"tau >= {self.tau_min_s:g} s, kappa >= {self.kappa_min:g}, {start}"

    def options(self, base: CalibrationOptions, n_segments: int) -> CalibrationOptions:
        bounds = replace(base.bounds, tau_s=(self.tau_min_s, base.bounds.tau_s[1]),
                         kappa_veh_km_lane=(self.kappa_min, base.bounds.kappa_veh_km_lane[1]))
        opt = replace(base, bounds=bounds)
        if self.start == "random":
            opt = replace(opt, start_segments=random_start(bounds, self.seed or 0, n_segments))
        return opt

    def as_dict(self) -> dict[str, Any]:
        return {"member": self.index, "label": self.label, "tau_min_s": self.tau_min_s, "kappa_min": self.kappa_min,
                "start": self.start, "seed": self.seed}


def member_specs(k: int, base: CalibrationBounds | None = None) -> list[MemberSpec]:
    """The ``k`` members of an ensemble (see the module doc); member 0 keeps ``base``'s tau and kappa bounds."""
    if k < 1:
        raise ValueError(f"--ensemble {k}: give at least 1 member")
    b = base or CalibrationBounds()
    first = MemberSpec(0, b.tau_s[0], b.kappa_veh_km_lane[0])
    rest = [s for s in BOUND_SETS if s != (first.tau_min_s, first.kappa_min)]
    specs = [first] + [MemberSpec(i + 1, tau, kappa) for i, (tau, kappa) in enumerate(rest)]
    cycle = [(first.tau_min_s, first.kappa_min), *rest]
    for i in range(len(specs), k):
        tau, kappa = cycle[(i - len(cycle)) % len(cycle)]
        specs.append(MemberSpec(i, tau, kappa, "random", seed=i))
    return specs[:k]


def random_start(bounds: CalibrationBounds, seed: int, n: int) -> list[SegmentParams]:
    """Start values of ``n`` segments, each drawn uniformly within ``bounds`` (reproducible by ``seed``)."""
    rng = np.random.default_rng(seed)
    return [SegmentParams(**{name: float(rng.uniform(*getattr(bounds, name))) for name in PARAM_NAMES})
            for _ in range(n)]


def meets_goals(errors: dict[str, Any], goals: dict[str, float] = ERROR_GOALS) -> bool:
    return all(errors.get(key) is not None and float(errors[key]) <= goal for key, goal in goals.items())


def fit_member(obs: ObservedFields, spec: MemberSpec, base: CalibrationOptions, holdout: float) -> dict[str, Any]:
    """One member's fit (in a worker process): its row (errors in sample and out of sample, stability,
    goals met, kept) and its parameters as ccong-params/1 JSON (None when the fit failed)."""
    from ccong.calibration.fit import calibrate, calibrate_with_holdout

    started = time.perf_counter()
    opt = spec.options(base, obs.n_segments)
    row: dict[str, Any] = spec.as_dict()
    try:
        res = calibrate_with_holdout(obs, opt, holdout) if holdout > 0 else calibrate(obs, opt)
    except DataFormatError as e:
        row.update(error=e.problem, meets_goals=False, stable=False, kept=False, wall_s=time.perf_counter() - started)
        return {"row": row, "params": None}
    except Exception as e:  # a solver failure of one member must not end the others
        row.update(error=f"{type(e).__name__}: {e}", meets_goals=False, stable=False, kept=False,
                   wall_s=time.perf_counter() - started, traceback=traceback.format_exc(limit=3))
        return {"row": row, "params": None}
    summary = res.summary()
    stability = summary.get("stability") or {}
    row.update({k: summary.get(k) for k in ("tts_error", "mape_speed", "mape_density", "solver_status", "iterations")})
    row.update({k: v for k, v in summary.items() if k.startswith("holdout_") and k != "holdout_wall_s"})
    row["stability"] = {k: stability.get(k) for k in ("perturbation", "tried", "diverged", "stable", "worst")}
    row["meets_goals"] = meets_goals(summary)
    row["stable"] = bool(stability.get("stable"))
    row["kept"] = row["meets_goals"] and row["stable"]
    row["wall_s"] = time.perf_counter() - started
    res.params.name = f"{res.params.name or obs.source or 'observed day'}, ensemble member {spec.index}"
    return {"row": row, "params": res.params.model_dump(mode="json", exclude_none=True)}


def calibrate_ensemble(obs: ObservedFields, k: int, options: CalibrationOptions | None = None,
                       holdout: float = 2 / 3, workers: int = 1,
                       progress: Callable[[int, int, float], None] | None = None,
                       on_member: Callable[[dict[str, Any]], object] | None = None) -> dict[str, Any]:
    """``k`` fits of ``obs`` (:func:`member_specs`) in ``workers`` processes: the ensemble document
    (``ccong-ensemble/1``: every member's row and parameters, the goals, the kept members; ``complete``).
    ``on_member(document so far)`` after each member (the CLI saves it, so a long ensemble stopped early
    keeps the members it fitted)."""
    base = options or CalibrationOptions()
    if not base.stability_perturbation:
        raise ValueError("an ensemble keeps only stable members: give a stability perturbation above 0")
    specs = member_specs(k, base.bounds)
    started = time.perf_counter()
    fits: list[dict[str, Any]] = []

    def document() -> dict[str, Any]:
        done = sorted(fits, key=lambda f: int(f["row"]["member"]))
        return {
            "format": ENSEMBLE_FORMAT,
            "observed": obs.source,
            "members_tried": len(done),
            "complete": len(done) == len(specs),
            "goals": dict(ERROR_GOALS),
            "stability_perturbation": base.stability_perturbation,
            "holdout": holdout,
            "kept": [f["row"]["member"] for f in done if f["row"]["kept"]],
            "members": [{**f["row"], "params": f["params"]} for f in done],
            "wall_s": time.perf_counter() - started,
            "workers": workers,
        }

    def finished(fit: dict[str, Any]) -> None:
        fits.append(fit)
        if progress:
            progress(len(fits), len(specs), time.perf_counter() - started)
        if on_member and len(fits) < len(specs):
            on_member(document())

    if workers <= 1:
        for spec in specs:
            finished(fit_member(obs, spec, base, holdout))
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = [pool.submit(fit_member, obs, spec, base, holdout) for spec in specs]
            for fut in as_completed(futures):
                finished(fut.result())
    return document()


def member_params(doc: dict[str, Any]) -> dict[int, CalibratedParams]:
    """The kept members' parameters of an ensemble document in memory (:func:`calibrate_ensemble`'s)."""
    return {int(m["member"]): CalibratedParams.model_validate(m["params"]) for m in doc["members"] if m["kept"]}


def member_file(index: int) -> str:
    return f"member-{index:02d}.json"


def save_ensemble(doc: dict[str, Any], out: str | Path) -> Path:
    """The ensemble as a folder: ``ensemble.json`` (rows, goals, kept; no parameters) and each fitted
    member's ccong-params/1 file ``member-NN.json`` (``ccong run --params`` reads it)."""
    d = Path(out)
    d.mkdir(parents=True, exist_ok=True)
    rows = []
    for m in doc["members"]:
        row = {k: v for k, v in m.items() if k != "params"}
        if m.get("params") is not None:
            save_params(CalibratedParams.model_validate(m["params"]), d / member_file(int(m["member"])))
            row["params_file"] = member_file(int(m["member"]))
        rows.append(row)
    (d / "ensemble.json").write_text(json.dumps({**doc, "members": rows}, indent=1, default=float))
    return d


def load_ensemble(path: str | Path) -> tuple[dict[str, Any], dict[int, CalibratedParams]]:
    """An ensemble folder (or its ``ensemble.json``): the document and the kept members' parameters."""
    p = Path(path)
    index = p / "ensemble.json" if p.is_dir() else p
    if not index.exists():
        raise DataFormatError(p, "no ensemble.json", "give the folder `ccong calibrate DAY --ensemble K --out DIR` "
                              "wrote")
    try:
        doc = json.loads(index.read_text())
    except json.JSONDecodeError as e:
        raise DataFormatError(index, f"invalid JSON ({e.msg})", "give the ensemble.json the calibration wrote",
                              row=e.lineno) from e
    if not isinstance(doc, dict) or doc.get("format") != ENSEMBLE_FORMAT:
        raise DataFormatError(index, f"not a {ENSEMBLE_FORMAT} document", "give the ensemble.json that "
                              "`ccong calibrate --ensemble` wrote", column="format")
    params = {int(m["member"]): load_params(index.parent / m["params_file"])
              for m in doc.get("members", []) if m.get("kept") and m.get("params_file")}
    return doc, params
