"""Running a study: per day calibrate -> fit report -> quality flag -> analysis (or CC 0 without congestion),
the days in a process pool, each day's result kept in a cache under a content key.

A day's **content key** is a hash of what its result depends on: the observed fields (every array and the
grid), the parameters found beside them (if any), the analysis and calibration options, the two study
constants below, the ccong version and the engine's source (:func:`code_fingerprint`). A study re-submitted with one more day finds the other days' keys in the
cache and computes one day; a changed option changes every key and computes all. A failed day is not cached
(it is tried again next time) and does not fail the study: its row carries the error.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import io
import json
import os
import shutil
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import ccong
from ccong.analysis.metrics import UNCONGESTED_DELAY_MIN_PER_VEH
from ccong.analysis.options import AnalysisOptions
from ccong.analysis.result import AnalysisResult
from ccong.calibration.options import CalibrationBounds, CalibrationOptions
from ccong.io.observed import ObservedFields, save_observed
from ccong.io.params import CalibratedParams
from ccong.scenario import Scenario
from ccong.study.days import StudyDay
from ccong.study.fits import DayFit, FitFolder

#: the fit quality bar: a day whose calibrated model misses the observed total time spent by more than this
#: share is flagged ``poor-fit`` (kept in the table and the means, never dropped). TTS is the quantity CC is
#: defined on, so its error is the one that bounds how far the day's CC can be trusted; 5 % of TTS is about
#: 10-15 % of the delay on a day where delay is a third to a half of TTS (11/30: 2.3 % TTS error)
FIT_TTS_ERROR_BAR = 0.05
#: below this delay per vehicle (min, uncontrolled model) a day is uncongested: CC 0, "no delay to remove",
#: and no MPC is run (the threshold of ``ccong.analysis.metrics``; the paper's holidays are below 0.1 min)
NO_CONGESTION_DELAY_MIN_PER_VEH = UNCONGESTED_DELAY_MIN_PER_VEH
#: what a cached day's folder holds; a change of it is a change of the key
CACHE_FORMAT = "ccong-study-day/1"
#: the same for a day's kept fit (``ccong.study.fits``)
FIT_FORMAT = "ccong-day-fit/1"
#: the folder of the study cache that keeps the days' fits, by calibration key
FITS_FOLDER = "fits"
NO_CONGESTION_REASON = "uncongested: delay per vehicle below {threshold:g} min, no delay to remove (no MPC run)"
#: the share of a day each ensemble member's parameters are fitted on before its hold-out errors are taken
#: (``ccong calibrate --holdout``'s default; the same for the day's ensemble in one process and as member jobs)
ENSEMBLE_HOLDOUT = 2 / 3


@dataclass
class StudyOptions:
    """One set of options for every day of a study."""

    analysis: AnalysisOptions = field(default_factory=AnalysisOptions)
    calibration: CalibrationOptions = field(default_factory=CalibrationOptions)
    #: give on-ramps without a capacity this one (veh/h), as ``ccong run --ramp-capacity``
    ramp_capacity_veh_h: float | None = None
    fit_tts_error_bar: float = FIT_TTS_ERROR_BAR
    no_congestion_delay_min: float = NO_CONGESTION_DELAY_MIN_PER_VEH
    #: fits per day (issue 29): above 1, each day is calibrated K times (``ccong.calibration.ensemble``), the
    #: MPC runs on every kept member and the day's row gets ``controllable_congestion_range``; the day's own
    #: figures are those of the first kept member (member 0 is the single fit's defaults); a params.json beside
    #: a day's fields is not used then
    ensemble: int = 1

    def as_dict(self) -> dict[str, Any]:
        return {"analysis": self.analysis.model_dump(mode="json"),
                "calibration": dataclasses.asdict(self.calibration),
                "ramp_capacity_veh_h": self.ramp_capacity_veh_h, "fit_tts_error_bar": self.fit_tts_error_bar,
                "no_congestion_delay_min": self.no_congestion_delay_min,
                **({"ensemble": self.ensemble} if self.ensemble > 1 else {})}  # one fit: the keys as before

    @classmethod
    def from_dict(cls, stored: dict[str, Any]) -> StudyOptions:
        """The options from their :meth:`as_dict` (a study day's stored job)."""
        calibration = dict(stored.get("calibration") or {})
        if isinstance(calibration.get("bounds"), dict):
            calibration["bounds"] = CalibrationBounds(**{k: tuple(v) if isinstance(v, list) else v
                                                         for k, v in calibration["bounds"].items()})
        if isinstance(calibration.get("shared_params"), list):
            calibration["shared_params"] = tuple(calibration["shared_params"])
        return cls(analysis=AnalysisOptions.model_validate(stored["analysis"]),
                   calibration=CalibrationOptions(**calibration),
                   ramp_capacity_veh_h=stored.get("ramp_capacity_veh_h"),
                   fit_tts_error_bar=float(stored["fit_tts_error_bar"]),
                   no_congestion_delay_min=float(stored["no_congestion_delay_min"]),
                   ensemble=int(stored.get("ensemble", 1)))


#: the packages of ccong a day's result does not depend on (their changes keep the cache)
NOT_IN_A_DAY = ("api", "db", "jobs", "cli")


@functools.cache
def code_fingerprint() -> str:
    """A hash of the engine's source (ccong without the service and the CLI): an engine changed in place, at
    the same version, computes its days again instead of reading results of the code before."""
    root = Path(ccong.__file__).parent
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root)
        if rel.parts[0] not in NOT_IN_A_DAY:
            h.update(str(rel).encode())
            h.update(path.read_bytes())
    return h.hexdigest()


def content_key(day: StudyDay, options: StudyOptions) -> str:
    """The hash of everything a day's result depends on (not its date or where it came from)."""
    params = Path(day.params_path).read_bytes() if day.params_path else None
    return content_key_of(day.observed, params, options)


def content_key_of(o: ObservedFields, params: bytes | None, options: StudyOptions) -> str:
    """:func:`content_key` from the day's fields and its parameter file's bytes (None: calibrated), as the
    service keeps them (no folder)."""
    h = _fields_hash(CACHE_FORMAT, o)
    if params is not None:
        h.update(params)
    h.update(json.dumps(options.as_dict(), sort_keys=True, default=str).encode())
    return h.hexdigest()[:24]


def calibration_key_of(o: ObservedFields, options: StudyOptions) -> str:
    """The hash of what a day's calibration depends on (``ccong.study.fits``): its fields, the calibration
    options and the engine's code; not the analysis options, which a screen and its refined day differ in."""
    h = _fields_hash(FIT_FORMAT, o)
    h.update(json.dumps(dataclasses.asdict(options.calibration), sort_keys=True, default=str).encode())
    return h.hexdigest()[:24]


def _fields_hash(kind: str, o: ObservedFields) -> Any:
    h = hashlib.sha256()
    h.update(f"{kind} ccong {ccong.__version__} {code_fingerprint()}\n".encode())
    for arr in (o.flow_veh_h, o.density_veh_km, o.speed_kmh, o.lanes, o.on_ramp, o.off_ramp):
        a = np.ascontiguousarray(arr, dtype=float)
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    meta = {k: v for k, v in o.meta.items() if k != "date"}
    h.update(json.dumps({"cell_km": o.cell_km, "step_s": o.step_s, "meta": meta}, sort_keys=True,
                        default=str).encode())
    return h


def observed_bytes(o: ObservedFields) -> bytes:
    """A day's fields as one npz (arrays, and the grid and meta.json as JSON): what the service stores for a
    day's job, read back by :func:`observed_from_bytes` to the same content key."""
    buf = io.BytesIO()
    head = json.dumps({"cell_km": o.cell_km, "step_s": o.step_s, "meta": o.meta, "source": o.source}, default=str)
    np.savez_compressed(buf, flow=o.flow_veh_h, density=o.density_veh_km, speed=o.speed_kmh, lanes=o.lanes,
                        on_ramp=o.on_ramp, off_ramp=o.off_ramp, head=np.frombuffer(head.encode(), dtype=np.uint8))
    return buf.getvalue()


def observed_from_bytes(data: bytes) -> ObservedFields:
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        head = json.loads(bytes(z["head"]).decode())
        return ObservedFields(flow_veh_h=z["flow"], density_veh_km=z["density"], speed_kmh=z["speed"],
                              lanes=z["lanes"], on_ramp=z["on_ramp"], off_ramp=z["off_ramp"],
                              cell_km=float(head["cell_km"]), step_s=float(head["step_s"]), meta=head["meta"],
                              source=head.get("source", ""))


# ---- one day (in a worker process) ----


def _day_job(day: StudyDay, options: StudyOptions, key: str, cache: Path) -> dict[str, Any]:
    return {"key": key, "cache": str(cache), "label": day.label, "observed": day.observed,
            "params_path": day.params_path, "options": options}


def reuses_fits(given_params: bool, options: StudyOptions) -> bool:
    """Whether a day's calibration is one fit that can be kept and taken again: not given parameters (no
    calibration) and not an ensemble (its K fits are the members')."""
    return not given_params and options.ensemble <= 1


def run_day(job: dict[str, Any]) -> dict[str, Any]:
    """Calibrate (or read the given parameters), report the fit, flag it, run the analysis (or CC 0 without
    congestion) and write the day's folder into the cache. Errors are returned, not raised."""
    started = time.perf_counter()
    key, cache = job["key"], Path(job["cache"])
    try:
        _compute_day(job["observed"], job["params_path"], job["options"], cache / f".{key}.tmp-{os.getpid()}",
                     cache / key, FitFolder(cache / FITS_FOLDER))
    except Exception as exc:  # a failed day does not fail the study: its row says why
        return {"key": key, "label": job["label"], "status": "failed", "error": f"{type(exc).__name__}: {exc}",
                "wall_s": time.perf_counter() - started}
    return {"key": key, "label": job["label"], "status": "done", "wall_s": time.perf_counter() - started}


@dataclass
class ComputedDay:
    """What one day's engine call gives: how its parameters came, its fit (with the quality flag), the
    analysis (or the no-MPC result of an uncongested day) and the scenario it ran."""

    calibration: dict[str, Any]
    fit: dict[str, Any]
    result: AnalysisResult
    scenario: Scenario
    wall_s: float
    #: the day's one calibrated fit, computed or taken (None: given parameters, or an ensemble)
    day_fit: DayFit | None = None

    def record(self) -> dict[str, Any]:
        """The day's ``day.json`` (the study's cache; the service stores the same)."""
        return {"format": CACHE_FORMAT, "calibration": self.calibration, "fit": self.fit,
                "summary": self.result.summary, "wall_s": self.wall_s}


def compute_day(obs: ObservedFields, params_path: str | None, options: StudyOptions, work: Path,
                progress: Callable[..., None] | None = None,
                should_cancel: Callable[[], bool] | None = None, fit: DayFit | None = None) -> ComputedDay:
    """Calibrate (or read the given parameters, or take ``fit``, this day's calibration kept by an earlier
    run under the same calibration key), report the fit, flag it, run the analysis (or CC 0 without
    congestion). ``work`` receives ``params.json``; ``progress`` and ``should_cancel`` go to the MPC (the
    service's job reports each window and stops at a cancel). The one engine call of a study's day, for
    ``ccong study`` and the service's jobs alike."""
    from ccong.analysis.engine import geometry_of, metrics_of, run_analysis, simulate_plan, state_fields
    from ccong.analysis.screen import screen_summary
    from ccong.calibration.fit import calibrate, fit_report, scenario_from_fields
    from ccong.io.params import load_params, save_params

    started = time.perf_counter()
    work.mkdir(parents=True, exist_ok=True)
    calibration: dict[str, Any] = {"params": "given" if params_path else "calibrated"}
    members: dict[int, CalibratedParams] = {}
    if options.ensemble > 1:  # the band needs fits from several starts: a day's own params.json is not one
        calibration, members = _calibrate_members(obs, options, work)
    elif params_path:
        shutil.copyfile(params_path, work / "params.json")
    elif fit is not None:
        (work / "params.json").write_bytes(fit.params)
        calibration = fit.reused_record()
    else:
        fitted = calibrate(obs, options.calibration)
        save_params(fitted.params, work / "params.json")
        calibration.update(wall_s=fitted.wall_s, solver_status=fitted.solver_status, iterations=fitted.iterations)
    day_fit = None  # the one fit a later run of the day may take (none for given parameters or an ensemble)
    if reuses_fits(params_path is not None, options):
        day_fit = fit or DayFit((work / "params.json").read_bytes(), dict(calibration))
    # the analysis reads the parameters back from the file, as `ccong run --observed DIR --params P.json` does
    cp = load_params(work / "params.json")
    report, _ = fit_report(obs, cp, params_source="params.json")
    scenario, observed = scenario_from_fields(obs, cp, params_source="params.json")
    if options.ramp_capacity_veh_h is not None:
        scenario = scenario.with_ramp_capacity(options.ramp_capacity_veh_h)
    uncontrolled = simulate_plan(scenario, None)
    quiet = metrics_of(scenario, uncontrolled, uncontrolled)
    if quiet.delay_per_vehicle_min < options.no_congestion_delay_min:
        summary: dict[str, Any] = {
            "scenario": scenario.name, **quiet.as_dict(), "controllable_congestion": 0.0, "congested": False,
            "mpc": False, "reason": NO_CONGESTION_REASON.format(threshold=options.no_congestion_delay_min),
            "windows": 0, "windows_failed": 0, "steps": scenario.steps, "step_s": scenario.step_s, "warnings": [],
            # CC 0 by rule, no MPC: exact at either fidelity, so no estimate ("full", as the day table says)
            **screen_summary(options.analysis.model_copy(update={"fidelity": "full"}))}
        fields = {**state_fields("uncontrolled", uncontrolled), **state_fields("controlled", uncontrolled)}
        result = AnalysisResult(summary=summary, windows=[], fields=fields, geometry=geometry_of(scenario),
                                observed=observed)
    else:
        result = run_analysis(scenario, options.analysis, observed=observed, progress=progress,
                              should_cancel=should_cancel)
        result.summary.update(mpc=True, reason=None)
    if members:
        result.summary["controllable_congestion_range"] = _member_range(
            obs, members, calibration["members"], result.summary, options)
    fit_row = {k: report[k] for k in ("tts_error", "mape_speed", "mape_density", "tts_observed_veh_h",
                                      "tts_simulated_veh_h", "segment_mape_speed", "segment_mape_density")}
    fit_row["poor"] = bool(report["tts_error"] > options.fit_tts_error_bar)
    fit_row["bar"] = options.fit_tts_error_bar
    return ComputedDay(calibration, fit_row, result, scenario, time.perf_counter() - started,
                       day_fit)


def _calibrate_members(obs: ObservedFields, options: StudyOptions,
                       work: Path) -> tuple[dict[str, Any], dict[int, CalibratedParams]]:
    """The day's ensemble: its calibration record and the kept members' parameters; the first kept member's
    go to ``work/params.json`` (the day's own analysis). No member kept: the day fails, saying so."""
    from ccong.calibration.ensemble import calibrate_ensemble, member_params
    from ccong.io.params import save_params

    doc = calibrate_ensemble(obs, options.ensemble, options.calibration, ENSEMBLE_HOLDOUT)
    kept = member_params(doc)
    if not kept:
        raise ValueError(no_member_kept(options.ensemble))
    save_params(kept[min(kept)], work / "params.json")
    rows = [{k: v for k, v in m.items() if k != "params"} for m in doc["members"]]
    return ensemble_calibration(options.ensemble, rows, list(kept), doc["wall_s"]), kept


def no_member_kept(k: int) -> str:
    return (f"none of the {k} fits of the ensemble met the error goals and passed the stability check, so the day "
            "has no range; give a larger --ensemble or look at the fits")


def ensemble_calibration(k: int, rows: list[dict[str, Any]], kept: list[int], wall_s: float) -> dict[str, Any]:
    """A day's calibration record with an ensemble: every member's fit row (no parameters), the kept members
    and the one whose analysis is the day's own (the first kept)."""
    return {"params": "calibrated", "ensemble": k, "kept": sorted(kept), "analysed_member": min(kept),
            "members": rows, "wall_s": wall_s}


@dataclass
class ComputedMember:
    """One member of a day's ensemble as its own job computes it (the service's member jobs, issue 29): its fit
    row (errors in and out of sample, stability, kept) and, when kept, the day computed on its parameters."""

    member: int
    row: dict[str, Any]
    day: ComputedDay | None

    def record(self) -> dict[str, Any]:
        """The member's record: its row, and the day's record and scenario on its parameters when kept."""
        out: dict[str, Any] = {"format": CACHE_FORMAT, "member": self.member, "member_row": self.row}
        if self.day is not None:
            out.update(self.day.record(), scenario=self.day.scenario.model_dump(mode="json"))
        return out


def compute_member(obs: ObservedFields, options: StudyOptions, member: int, work: Path,
                   progress: Callable[..., None] | None = None,
                   should_cancel: Callable[[], bool] | None = None) -> ComputedMember:
    """Member ``member`` of the day's ensemble of ``options.ensemble`` fits: the fit
    (``calibration.ensemble.fit_member``, as ``calibrate_ensemble`` runs it) and, when it is kept, the day on its
    parameters (:func:`compute_day` with them given: the fit report, the analysis or CC 0 without congestion).
    What the day's ensemble in one process (:func:`compute_day` with ``ensemble`` K) computes for this member."""
    from ccong.analysis.result import Cancelled
    from ccong.calibration.ensemble import fit_member, member_specs
    from ccong.io.params import save_params

    specs = member_specs(options.ensemble, options.calibration.bounds)
    if not 0 <= member < len(specs):
        raise ValueError(f"ensemble member {member}: the ensemble has members 0 to {len(specs) - 1}")
    fit = fit_member(obs, specs[member], options.calibration, ENSEMBLE_HOLDOUT)
    row = fit["row"]
    if not row["kept"] or fit["params"] is None:
        return ComputedMember(member, row, None)
    if should_cancel is not None and should_cancel():
        raise Cancelled()
    work.mkdir(parents=True, exist_ok=True)
    params_path = work / "member-params.json"
    save_params(CalibratedParams.model_validate(fit["params"]), params_path)
    day = compute_day(obs, str(params_path), dataclasses.replace(options, ensemble=1), work / "day", progress,
                      should_cancel)
    return ComputedMember(member, row, day)


def _member_range(obs: ObservedFields, members: dict[int, CalibratedParams], rows: list[dict[str, Any]],
                  first_summary: dict[str, Any], options: StudyOptions) -> dict[str, Any]:
    """The range of the day's CC over its kept members: the first member's from the day's own analysis, the
    others' from an MPC on each (CC 0 where a member's model of the day is uncongested)."""
    from ccong.analysis.engine import metrics_of, run_analysis, simulate_plan
    from ccong.analysis.ensemble_run import cc_range
    from ccong.io.observed_scenario import scenario_from_fields

    fit_of = {int(r["member"]): r for r in rows}
    first = min(members)
    out = []
    for member, cp in sorted(members.items()):
        if member == first:
            cc = float(first_summary["controllable_congestion"])
        else:
            scenario, observed = scenario_from_fields(obs, cp, params_source=f"ensemble member {member}")
            if options.ramp_capacity_veh_h is not None:
                scenario = scenario.with_ramp_capacity(options.ramp_capacity_veh_h)
            uncontrolled = simulate_plan(scenario, None)
            if metrics_of(scenario, uncontrolled, uncontrolled).delay_per_vehicle_min < options.no_congestion_delay_min:
                cc = 0.0
            else:
                cc = float(run_analysis(scenario, options.analysis, observed=observed).summary[
                    "controllable_congestion"])
        fit = fit_of.get(member, {})
        out.append(range_member(member, fit, cc))
    return cc_range(out)


def range_member(member: int, fit: dict[str, Any], cc: float) -> dict[str, Any]:
    """A kept member's entry of a day's ``controllable_congestion_range``: its CC beside its fit's errors."""
    return {"member": member, "label": fit.get("label"), "controllable_congestion": cc,
            **{k: fit.get(k) for k in ("tts_error", "mape_speed", "mape_density")},
            "stability_diverged": (fit.get("stability") or {}).get("diverged")}


def _compute_day(obs: ObservedFields, params_path: str | None, options: StudyOptions, tmp: Path,
                 final: Path, fits: FitFolder) -> None:
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    save_observed(obs, tmp / "observed")
    key = calibration_key_of(obs, options) if reuses_fits(params_path is not None, options) else None
    day = compute_day(obs, params_path, options, tmp, fit=fits.get(key) if key else None)
    if key and day.day_fit is not None:
        fits.put(key, day.day_fit)
    result = day.result
    (tmp / "day.json").write_text(json.dumps(day.record(), indent=1, default=float))
    (tmp / "geometry.json").write_text(json.dumps(result.geometry.__dict__))
    (tmp / "fields.npz").write_bytes(result.fields_npz())
    if final.exists():  # another study computed the same day meanwhile: the same content
        shutil.rmtree(tmp)
    else:
        tmp.rename(final)


# ---- the study ----


@dataclass
class DayOutcome:
    """A day of the study and what came of it."""

    day: StudyDay
    key: str
    status: str  # done | failed
    #: computed by an earlier study (found in the cache under the same key)
    reused: bool = False
    record: dict[str, Any] | None = None  # day.json of the cache
    folder: Path | None = None
    error: str | None = None
    wall_s: float = 0.0

    def result(self) -> AnalysisResult:
        """The day's analysis (fields, geometry, observed), read from its cache folder."""
        assert self.folder is not None and self.record is not None
        data = {"summary": self.record["summary"], "windows": [],
                "geometry": json.loads((self.folder / "geometry.json").read_text())}
        return AnalysisResult.from_stored(data, (self.folder / "fields.npz").read_bytes())


def _read_cached(folder: Path) -> dict[str, Any] | None:
    try:
        record = json.loads((folder / "day.json").read_text())
    except (OSError, ValueError):
        return None
    return record if record.get("format") == CACHE_FORMAT else None


def run_study(
    days: list[StudyDay],
    options: StudyOptions,
    cache: Path,
    workers: int = 1,
    progress: Callable[[int, int, str], None] | None = None,
) -> list[DayOutcome]:
    """Every day's outcome, in the order of ``days``; the days not in ``cache`` are computed in ``workers``
    processes. ``progress(done, total, message)`` after each day."""
    cache.mkdir(parents=True, exist_ok=True)
    outcomes = [DayOutcome(day=d, key=content_key(d, options), status="pending") for d in days]
    todo = []
    for o in outcomes:
        record = _read_cached(cache / o.key)
        if record is not None:
            o.status, o.reused, o.record, o.folder = "done", True, record, cache / o.key
        else:
            todo.append(o)
    total, done = len(outcomes), len(outcomes) - len(todo)
    if progress is not None and done:
        progress(done, total, f"{done} day(s) from the cache")
    by_key = {o.key: o for o in todo}
    if todo:
        with ProcessPoolExecutor(max_workers=max(1, min(workers, len(todo)))) as pool:
            futures = [pool.submit(run_day, _day_job(o.day, options, o.key, cache)) for o in todo]
            for fut in as_completed(futures):
                answer = fut.result()
                o = by_key[answer["key"]]
                o.wall_s = answer["wall_s"]
                if answer["status"] == "done":
                    o.status, o.folder = "done", cache / o.key
                    o.record = _read_cached(o.folder)
                else:
                    o.status, o.error = "failed", answer["error"]
                done += 1
                if progress is not None:
                    progress(done, total, f"{o.day.label} {o.status}" + (f": {o.error}" if o.error else ""))
    return outcomes
