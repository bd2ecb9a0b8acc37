"""What the routers do, apart from HTTP: turning bodies into validated Scenarios, creating analyses and
enqueueing them after their row commits, and shaping rows into response bodies."""

from __future__ import annotations

import csv
import logging
from typing import Any

from pydantic import ValidationError

from ccong.api.errors import ApiError, not_found
from ccong.api.jsonbody import JsonProblem, loads_strict
from ccong.api.limits import check_segment_count
from ccong.api.observed_upload import ObservedDay, ObservedUpload
from ccong.api.observed_upload import build as build_observed_day
from ccong.api.observed_upload import check_corridor as check_observed_corridor
from ccong.api.observed_upload import fields_npz as observed_fields_npz
from ccong.api.result_schema import ResultSummary
from ccong.api.schemas import (
    CONSTRAINT_PARAMETERS,
    CORRIDOR_FIELDS,
    AnalysisOut,
    CorridorIn,
    CorridorOut,
    ProgressOut,
    ScenarioIn,
    ScenarioOut,
    SweepOut,
    SweepRow,
    SweepStatus,
)
from ccong.builtin import BUILTINS
from ccong.checks import demand_warnings
from ccong.db.models import TERMINAL, Analysis, AnalysisStatus, Corridor, ScenarioRow, Sweep
from ccong.db.repo import Repo
from ccong.jobs import store
from ccong.jobs.queue import JobQueue
from ccong.options import AnalysisOptions
from ccong.scenario import Scenario
from ccong.settings import Settings
from ccong.sweeps import SERVICE_COLUMNS

log = logging.getLogger("ccong.api")
DEFAULT_PEAK_VEH_H = 5500.0


# ---- corridors and scenarios ----


def corridor_definition(body: CorridorIn) -> dict[str, Any]:
    """Validate the corridor as the engine would (CFL, control zone) with a one-step empty period."""
    definition = body.model_dump(mode="json")
    Scenario.model_validate({**definition, "steps": 1, "demand_veh_h": [0.0]})
    return definition


def parse_json_bytes(data: bytes, what: str) -> Any:
    """Strict JSON (:func:`ccong.api.jsonbody.loads_strict`): a request body that is not JSON is 400, an
    uploaded file that is not JSON, and numbers or text the service cannot take, 422; each names ``what``."""
    try:
        return loads_strict(data, what, syntax_status=400 if what == "body" else 422)
    except JsonProblem as e:
        raise ApiError(e.status, e.message, e.field) from e


def corridor_from_upload(obj: Any, max_segments: int) -> tuple[CorridorIn, Scenario | None]:
    """A corridor JSON object, or a full scenario JSON (then its series become a scenario too). The
    segments are counted against ``max_segments`` (CCONG_MAX_SEGMENTS) before any validation, so that
    the limit has one message whatever the count."""
    if not isinstance(obj, dict):
        raise ApiError(422, "the corridor must be a JSON object with segments and control_zone", "body")
    if isinstance(obj.get("segments"), list):
        check_segment_count(max_segments, len(obj["segments"]))
    if "demand_veh_h" in obj or "steps" in obj:
        # the corridor's own bounds first (e.g. step_s >= 0.1 s), then the engine's validation
        corridor = CorridorIn.model_validate({k: v for k, v in obj.items() if k in CORRIDOR_FIELDS}, strict=True)
        scenario = Scenario.model_validate(obj, strict=True)
        return corridor, scenario
    return CorridorIn.model_validate(obj, strict=True), None


def corridor_from_csv(
    segments_name: str, segments: bytes, series_name: str | None, series: bytes | None, max_segments: int
) -> tuple[CorridorIn, Scenario | None]:
    """A corridor from the segment-table CSV of ``ccong.io`` (units in the header) and, when the
    time-series CSV comes with it, its scenario. Errors name the file, the row or column and the fix."""
    from pathlib import Path

    from ccong.io.corridor import load_segment_table
    from ccong.io.errors import DataFormatError
    from ccong.io.formats import scenario_from_bytes

    seg_name = Path(segments_name or "segments.csv").name
    ser_name = Path(series_name or "series.csv").name
    try:
        if series is None:
            segs, zone = load_segment_table(seg_name, segments)
            check_segment_count(max_segments, len(segs))
            if zone is None:
                raise ApiError(422, f"{segments_name}: no segment is marked as controlled; add a column "
                               "'controlled' (1 for the control zone) or upload the series CSV too", "file")
            corridor = CorridorIn.model_validate({"name": Path(segments_name).stem or "corridor",
                                                  "segments": segs, "control_zone": zone})
            return corridor, None
        scenario = scenario_from_bytes(seg_name, segments, (ser_name, series))
    except DataFormatError as e:
        raise ApiError(422, str(e), "series" if series is not None and ser_name in e.file else "file") from e
    except csv.Error as e:  # e.g. a field above the csv module's limit (131072 characters)
        raise ApiError(422, f"{segments_name}{' or ' + series_name if series_name else ''}: not a readable CSV "
                       f"table ({e}). Fix: one row per segment (or step), comma-separated, no field longer "
                       "than a number or a name", "file") from e
    check_segment_count(max_segments, scenario.n_segments)
    corridor = CorridorIn.model_validate(
        {k: v for k, v in scenario.model_dump().items() if k in CORRIDOR_FIELDS})
    return corridor, scenario


def scenario_on_corridor(corridor: Corridor, body: ScenarioIn) -> Scenario:
    series = body.model_dump(mode="json", exclude={"name"})
    name = body.name or f"{corridor.name} scenario"
    return Scenario.model_validate({**corridor.definition, **series, "name": name})


def scenario_from_body(corridor: Corridor, data: bytes) -> Scenario:
    """A JSON request body holding the series (ScenarioIn), validated strictly."""
    return scenario_from_json(corridor.definition, corridor.name, data)


def scenario_from_json(definition: dict[str, Any], corridor_name: str, data: bytes) -> Scenario:
    """The same from plain data (for the upload parsing process: no database object crosses to it)."""
    body = ScenarioIn.model_validate(parse_json_bytes(data, "body"), strict=True)
    series = body.model_dump(mode="json", exclude={"name"})
    return Scenario.model_validate({**definition, **series, "name": body.name or f"{corridor_name} scenario"})


def corridor_from_json(data: bytes, what: str, max_segments: int) -> tuple[CorridorIn, Scenario | None]:
    """A corridor (or full scenario) JSON body or file: parsed strictly and validated (one call, so that the
    upload parsing process does all of it)."""
    return corridor_from_upload(parse_json_bytes(data, what), max_segments)


def scenario_from_file(corridor: Corridor, filename: str, data: bytes) -> Scenario:
    """A JSON file holding the series (the ScenarioIn body), uploaded as multipart field ``file``."""
    if filename.lower().endswith(".json") or not filename:
        return scenario_on_corridor(corridor, ScenarioIn.model_validate(parse_json_bytes(data, "file"), strict=True))
    raise ApiError(
        415,
        f"'{filename}': a scenario file is a JSON series (the ScenarioIn fields: steps, demand_veh_h, downstream, "
        "...); an observed day goes as the form fields 'observed' (the field files, or one .zip) and 'params' "
        "(the calibrated parameters JSON); see docs/formats.md",
        "file",
    )


def scenario_from_observed_upload(
    corridor: Corridor, upload: ObservedUpload, settings: Settings
) -> tuple[ObservedDay, list[str]]:
    """An observed day (the field files of ``ccong.io.observed`` and the calibrated parameters) as a
    scenario on ``corridor``: built as ``ccong run --observed`` builds it, refused (422) where its
    geometry is not the corridor's; returns the day and warnings where only parameters differ."""
    day = build_observed_day(upload, settings)
    notes = check_observed_corridor(corridor.definition, corridor.name, day)
    return day, notes


def add_scenario(repo: Repo, scenario: Scenario, source: str, corridor_id: str | None,
                 observed: ObservedDay | None = None) -> ScenarioRow:
    """The scenario row and, for an observed day, its observed fields (in the caller's transaction)."""
    row = repo.add_scenario(scenario.name, source, scenario.model_dump(mode="json"), corridor_id)
    if observed is not None:
        rows = len(observed.fields["speed"])  # the observed rows: one more than the scenario's steps
        repo.add_observed(row.id, rows, scenario.n_segments, observed_fields_npz(observed), observed.meta)
    return row


def builtin_scenario(name: str, peak: float | None, steps: int | None) -> Scenario:
    return BUILTINS[name](DEFAULT_PEAK_VEH_H if peak is None else peak, 720 if steps is None else steps)


def corridor_out(c: Corridor, scenario_id: str | None = None) -> CorridorOut:
    segs = c.definition["segments"]
    return CorridorOut(
        id=c.id,
        name=c.name,
        n_segments=len(segs),
        length_km=float(sum(s["length_km"] for s in segs)),
        definition=c.definition,
        created_at=c.created_at,
        scenario_id=scenario_id,
    )


def scenario_warnings(scenario: Scenario) -> list[str]:
    return scenario.stability_warnings() + demand_warnings(scenario)


def scenario_out(row: ScenarioRow, detail: bool = False, warnings: bool = False,
                 extra_warnings: list[str] | None = None, observed: dict[str, Any] | None = None) -> dict[str, Any]:
    body = row.body
    out = ScenarioOut(
        id=row.id,
        corridor_id=row.corridor_id,
        name=row.name,
        source=row.source,
        steps=int(body["steps"]),
        step_s=float(body["step_s"]),
        n_segments=len(body["segments"]),
        created_at=row.created_at,
        warnings=(scenario_warnings(Scenario.model_validate(body)) if (detail or warnings) and not
                  body.get("pending") else []) + list(extra_warnings or []),
    ).model_dump(mode="json")
    if detail:
        out["scenario"] = body
        out["observed"] = observed
    return out


# ---- analyses ----


def enqueue_committed(repo: Repo, queue: JobQueue, analyses: list[Analysis]) -> None:
    """Commit the rows, then send their jobs (a worker must find the row it is given)."""
    repo.s.commit()
    for a in analyses:
        try:
            queue.enqueue(a.id)
        except Exception as e:
            log.exception("could not enqueue %s", a.id)
            error = f"the job broker could not be reached ({type(e).__name__}: {e}); resubmit when /healthz is ok"
            store.fail_unsent(repo.s, a.id, error)
            repo.s.commit()
            raise ApiError(503, error, "broker") from e


def new_analysis(
    repo: Repo,
    settings: Settings,
    scenario_row: ScenarioRow,
    options: AnalysisOptions,
    label: str | None,
    sweep: Sweep | None = None,
    value: float | None = None,
) -> Analysis:
    return repo.add_analysis(
        scenario_row.id,
        options.model_dump(mode="json"),
        label or scenario_row.name,
        settings.max_attempts,
        sweep_id=sweep.id if sweep else None,
        sweep_value=value,
    )


def analysis_out(a: Analysis, summary: dict[str, Any] | None) -> AnalysisOut:
    return AnalysisOut(
        id=a.id,
        status=AnalysisStatus(a.status),
        label=a.label,
        scenario_id=a.scenario_id,
        sweep_id=a.sweep_id,
        sweep_value=a.sweep_value,
        options=a.options,
        progress=ProgressOut(
            windows_done=a.windows_done, windows_total=a.windows_total, elapsed_s=a.elapsed_s, eta_s=a.eta_s
        ),
        result=ResultSummary.model_validate(summary) if summary is not None and a.status == AnalysisStatus.SUCCEEDED
        else None,
        error=a.error if a.status != AnalysisStatus.SUCCEEDED else None,
        cancel_requested=a.cancel_requested,
        attempts=a.attempts,
        max_attempts=a.max_attempts,
        created_at=a.created_at,
        started_at=a.started_at,
        finished_at=a.finished_at,
        heartbeat_at=a.heartbeat_at,
    )


def get_analysis_or_404(repo: Repo, analysis_id: str) -> Analysis:
    a = repo.get_analysis(analysis_id)
    if a is None:
        raise not_found("analysis", analysis_id)
    return a


# ---- sweeps ----


def scaled_peak(scenario: Scenario, peak: float) -> Scenario:
    """The scenario with its demand scaled so that its maximum is ``peak`` veh/h."""
    top = max(scenario.demand_veh_h)
    if top <= 0:
        raise ApiError(422, "the scenario's demand is zero at every step; a peak-demand sweep needs demand", "values")
    body = scenario.model_dump(mode="json")
    body["demand_veh_h"] = [d * peak / top for d in scenario.demand_veh_h]
    body["name"] = f"{scenario.name} peak {peak:g} veh/h"
    return Scenario.model_validate(body)


def sweep_options(options: AnalysisOptions, parameter: str, value: float, index: int) -> AnalysisOptions:
    assert parameter in CONSTRAINT_PARAMETERS
    data = options.model_dump(mode="json")
    data["constraints"][parameter] = value  # the options model makes a whole hold_steps an int
    try:
        return AnalysisOptions.model_validate(data)
    except ValidationError as e:
        first = e.errors()[0]
        msg = str(first.get("msg", "")).removeprefix("Value error, ")
        raise ApiError(422, f"values[{index}] = {value:g} is not a valid {parameter}: {msg}", f"values[{index}]") from e


def sweep_status(counts: dict[str, int]) -> SweepStatus:
    total = sum(counts.values())
    if counts.get(AnalysisStatus.QUEUED, 0) == total:
        return AnalysisStatus.QUEUED
    if counts.get(AnalysisStatus.QUEUED, 0) or counts.get(AnalysisStatus.RUNNING, 0):
        return AnalysisStatus.RUNNING
    for s in TERMINAL:
        if counts.get(s, 0) == total:
            return s
    return "partial"


def sweep_out(repo: Repo, sweep: Sweep) -> SweepOut:
    analyses = list(repo.sweep_analyses(sweep.id))
    summaries = repo.summaries([a.id for a in analyses])
    counts: dict[str, int] = {}
    rows: list[SweepRow] = []
    for a in analyses:
        counts[a.status] = counts.get(a.status, 0) + 1
        summ = summaries.get(a.id) if a.status == AnalysisStatus.SUCCEEDED else None
        value = float(a.sweep_value if a.sweep_value is not None else 0.0)
        row: dict[str, Any] = {"analysis_id": a.id, "value": value, "status": a.status,
                               "error": a.error if a.status == AnalysisStatus.FAILED else None}
        if sweep.parameter == "peak_demand_veh_h":
            row["peak_demand_veh_h"] = value
        if summ:
            row.update({k: summ.get(k) for k in SERVICE_COLUMNS})
        rows.append(SweepRow(**row))
    return SweepOut(
        id=sweep.id,
        parameter=sweep.parameter,
        values=list(sweep.values),
        builtin=sweep.builtin,
        scenario_id=sweep.scenario_id,
        options=sweep.options,
        status=sweep_status(counts),
        counts=counts,
        analyses=[a.id for a in analyses],
        table=rows,
        controllable_congestion_range=_member_range(rows) if sweep.parameter == "ensemble_member" else None,
        created_at=sweep.created_at,
    )


def _member_range(rows: list[SweepRow]) -> dict[str, Any] | None:
    """The range of an ensemble sweep's CC over its members' analyses that succeeded (None before any did)."""
    from ccong.ensemble_run import cc_range

    done = [{"member": int(r.value), "analysis_id": r.analysis_id, "controllable_congestion": cc}
            for r in rows if r.status == AnalysisStatus.SUCCEEDED
            and (cc := getattr(r, "controllable_congestion", None)) is not None]
    if not done:
        return None
    return {**cc_range(done), "complete": len(done) == len(rows)}
