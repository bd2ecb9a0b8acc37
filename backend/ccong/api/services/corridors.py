"""What the routers do, apart from HTTP: turning bodies into validated Scenarios, creating analyses and
enqueueing them after their row commits, and shaping rows into response bodies."""

from __future__ import annotations

import csv
import logging
from typing import Any

from ccong.api.http.errors import ApiError
from ccong.api.http.uploads import parse_json_bytes
from ccong.api.schemas.corridors import CORRIDOR_FIELDS, CorridorIn, CorridorOut, ScenarioIn, ScenarioOut
from ccong.api.services.limits import check_segment_count
from ccong.api.services.observed_upload import ObservedDay, ObservedUpload
from ccong.api.services.observed_upload import build as build_observed_day
from ccong.api.services.observed_upload import check_corridor as check_observed_corridor
from ccong.api.services.observed_upload import fields_npz as observed_fields_npz
from ccong.checks import demand_warnings
from ccong.db.models import Corridor, ScenarioRow
from ccong.db.repo import Repo
from ccong.scenario import Scenario
from ccong.settings import Settings

log = logging.getLogger("ccong.api")


# ---- corridors and scenarios ----


def corridor_definition(body: CorridorIn) -> dict[str, Any]:
    """Validate the corridor as the engine would (CFL, control zone) with a one-step empty period."""
    definition = body.model_dump(mode="json")
    Scenario.model_validate({**definition, "steps": 1, "demand_veh_h": [0.0]})
    return definition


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


# ---- sweeps ----


