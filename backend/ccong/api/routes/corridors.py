"""Corridors (geometry + parameters) and the scenarios (series) on them."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Query, Request, Response
from starlette.concurrency import run_in_threadpool
from starlette.datastructures import UploadFile as StarletteUpload

from ccong.api.deps import IdempotencyKey, RepoDep, SettingsDep
from ccong.api.http import offload
from ccong.api.http.errors import ApiError, not_found
from ccong.api.http.multipart_precheck import check_multipart_tables, check_table_rows
from ccong.api.http.uploads import read_upload, too_large
from ccong.api.schemas.common import error_responses
from ccong.api.schemas.corridors import (
    CORRIDOR_FIELDS,
    CorridorIn,
    CorridorList,
    CorridorOut,
    ScenarioDetail,
    ScenarioList,
    ScenarioOut,
)
from ccong.api.services import deletion, observed_upload, prepared_upload
from ccong.api.services.corridors import (
    add_scenario,
    corridor_definition,
    corridor_out,
    scenario_from_file,
    scenario_from_observed_upload,
    scenario_out,
)
from ccong.api.services.limits import check_scenario, check_segments
from ccong.api.services.observed_upload import ObservedDay, ObservedUpload
from ccong.api.services.prepared_upload import PreparedScenario
from ccong.db.repo import Repo
from ccong.io.formats import CORRIDOR_FORMATS, extension
from ccong.scenario import Scenario
from ccong.settings import Settings

router = APIRouter(tags=["corridors"])


def _upload_body(ref: str, what: str) -> dict[str, Any]:
    binary = {"type": "string", "format": "binary"}
    return {
        "requestBody": {
            "required": True,
            "content": {
                "application/json": {"schema": {"$ref": f"#/components/schemas/{ref}"}},
                "multipart/form-data": {
                    "schema": {
                        "type": "object",
                        "description": f"either 'file' ({what}) or an observed day: 'observed' and 'params'",
                        "properties": {
                            "file": {**binary, "description": what},
                            "observed": {"type": "array", "items": binary,
                                         "description": "observed day: the field files of ccong.io.observed (q_hat, "
                                         "rho_hat, v_hat, lane_mapping, on_ramp_mapping, off_ramp_mapping as .npy "
                                         "or .parquet, or observed.csv + cells.csv; optional meta.json), one part "
                                         "each, or one .zip holding them"},
                            "params": {**binary, "description": "observed day: the calibrated parameters "
                                       "(ccong-params/1 JSON, written by `ccong calibrate`)"},
                            "name": {"type": "string", "maxLength": 200,
                                     "description": "observed day: the scenario's name (optional)"},
                        },
                    }
                },
            },
        }
    }


async def _observed_upload(request: Request, max_bytes: int) -> ObservedUpload | None:
    """The parts of an observed-day upload (multipart fields 'observed' + 'params', or a .zip as 'file');
    None when the request is not one."""
    if not request.headers.get("content-type", "").startswith("multipart/form-data"):
        return None
    length = request.headers.get("content-length")
    if length and length.isdigit() and int(length) > max_bytes:
        raise too_large(max_bytes, int(length))
    form = await request.form()
    file = form.get("file")
    zip_as_file = isinstance(file, StarletteUpload) and (file.filename or "").lower().endswith(".zip")
    if not ({"observed", "params"} & set(form.keys())) and not zip_as_file:
        return None
    if "series" in form or (file is not None and not zip_as_file):
        raise ApiError(422, "send either a corridor or series file (field 'file') or an observed day (fields "
                       "'observed' and 'params'), not both", "file")
    parts: list[observed_upload.Part] = []
    for value in [*form.getlist("observed"), *([file] if zip_as_file else [])]:
        if value is None or isinstance(value, str):
            raise ApiError(422, "form field 'observed' must be a file, not text: curl -F observed=@q_hat.npy (one "
                           "part per file) or -F observed=@day.zip", "observed")
        parts.append(observed_upload.Part(value.filename or "", await value.read()))
    params_value = form.get("params")
    params = None
    if isinstance(params_value, str):
        params = observed_upload.Part("params.json", params_value.encode())  # curl -F 'params=<p.json'
    elif params_value is not None:
        params = observed_upload.Part(params_value.filename or "params.json", await params_value.read())
    name = form.get("name")
    if name is not None and not isinstance(name, str):
        raise ApiError(422, "form field 'name' is the scenario's name, a text; not a file", "name")
    name = (name or "").strip() or None
    if name is not None and len(name) > 200:
        raise ApiError(422, f"name is {len(name)} characters long; give at most 200", "name")
    if sum(len(p.data) for p in parts) + (len(params.data) if params else 0) > max_bytes:
        raise too_large(max_bytes, sum(len(p.data) for p in parts))
    return ObservedUpload(observed=parts, params=params, name=name)


async def _read_body(request: Request, max_bytes: int) -> tuple[str, bytes]:
    """(filename, bytes) of a JSON body or of the multipart field ``file``."""
    return await read_upload(
        request, max_bytes, ("application/json",), "",
        "multipart upload without a file: send the JSON (or CSV) as the form field 'file', or an observed day as "
        "the fields 'observed' and 'params'",
        "unsupported content type '{ctype}': send application/json or multipart/form-data with a field 'file'",
        accept_untyped=True)


@router.post(
    "/corridors",
    status_code=201,
    response_model=CorridorOut,
    summary="Create a corridor (JSON body, a JSON file as multipart field 'file', CSV tables, or an observed day)",
    description="The body is a corridor (CorridorIn: segments, control_zone, parameters) or a full scenario "
    "(then its series are stored as a scenario too and scenario_id is returned). An observed day (multipart "
    "'observed': the field files or one .zip, and 'params': the calibrated parameters) creates the corridor "
    "from the fields and parameters and its observed scenario (scenario_id).",
    openapi_extra=_upload_body("CorridorIn", "a corridor or scenario JSON file, or a segment-table CSV"),
)
async def create_corridor(request: Request, repo: RepoDep, settings: SettingsDep, response: Response,
                          idempotency_key: IdempotencyKey = None) -> CorridorOut:
    out = await _create_corridor(request, repo, settings)
    response.headers["Location"] = f"/api/v1/corridors/{out.id}"
    return out


async def _create_corridor(request: Request, repo: Repo, settings: Settings) -> CorridorOut:
    # a CSV table's rows are counted on the raw body (the BodyLimit middleware bounded it), before the
    # multipart parse that a 500,000-row table would make every other request wait for
    check_multipart_tables(settings, request.headers.get("content-type", ""), await request.body(),
                                  {"file": "segments", "series": "steps"})
    upload = await _observed_upload(request, settings.max_upload_bytes)
    if upload is not None:
        day = await run_in_threadpool(observed_upload.build, upload, settings)
        corridor = CorridorIn.model_validate(
            {k: v for k, v in day.scenario.model_dump(mode="json").items() if k in CORRIDOR_FIELDS})
        return await run_in_threadpool(_store_corridor, repo, settings, corridor, day.scenario, "observed", day)
    name, data = await _read_body(request, settings.max_upload_bytes)
    fmt = CORRIDOR_FORMATS.get(extension(name)) if name else CORRIDOR_FORMATS[".json"]
    if fmt is not None and fmt.companion is not None:  # a CSV segment table (+ its series)
        form = await request.form()  # cached by Starlette: the same parsed form _read_body read
        extra = form.get("series")
        series = (extra.filename, await extra.read()) if extra is not None and not isinstance(extra, str) else None
        check_table_rows(settings, name, data, "segments")
        if series is not None:
            check_table_rows(settings, series[0] or "series", series[1], "steps")
        # parsing is CPU work: off the event loop, so that other requests do not wait for it
        corridor, prepared = await offload.run(prepared_upload.corridor_from_csv, name, data,
                                               *(series or (None, None)), settings,
                                               size=len(data) + len(series[1] if series else b""))
        return await run_in_threadpool(_store_corridor, repo, settings, corridor, prepared)
    if fmt is None:
        raise ApiError(415, f"'{name}': corridor files are JSON (the scenario schema) or CSV (a segment table as "
                       "field 'file', with the time-series table as field 'series'); an observed day goes as the "
                       "fields 'observed' (the field files, or one .zip) and 'params'; see docs/formats.md", "file")
    corridor, prepared = await offload.run(prepared_upload.corridor_from_json, data, "file" if name else "body",
                                           settings, size=len(data))
    return await run_in_threadpool(_store_corridor, repo, settings, corridor, prepared)


def _store_corridor(repo: Repo, settings: Settings, corridor: Any, scenario: Scenario | PreparedScenario | None,
                    source: str = "json", observed: ObservedDay | None = None) -> CorridorOut:
    """The corridor, its scenario and an observed day's fields in one transaction: all or nothing. A
    prepared scenario was checked where it was parsed."""
    check_segments(settings, len(corridor.segments))
    if isinstance(scenario, Scenario):
        check_scenario(settings, scenario)
    row = repo.add_corridor(corridor.name, corridor_definition(corridor))
    scenario_id = None
    if isinstance(scenario, PreparedScenario):
        scenario_id = prepared_upload.store_scenario(repo, scenario, source, row.id).id
    elif scenario is not None:
        scenario_id = add_scenario(repo, scenario, source, row.id, observed).id
    repo.s.commit()
    return corridor_out(row, scenario_id)


@router.get("/corridors", response_model=CorridorList)
def list_corridors(
    repo: RepoDep, limit: int = Query(100, ge=1, le=1000), offset: int = Query(0, ge=0, le=1_000_000)
) -> CorridorList:
    return CorridorList(items=[corridor_out(c) for c in repo.list_corridors(limit, offset)],
                        total=repo.count_corridors(), limit=limit, offset=offset)


@router.delete("/corridors/{corridor_id}", status_code=204, response_class=Response, responses=error_responses(409),
               summary="Delete a corridor with its scenarios, their analyses and results (running ones: cancelled "
               "first, 409 with Retry-After until they stop)")
def delete_corridor(corridor_id: str, repo: RepoDep) -> Response:
    deletion.delete_corridor(repo, corridor_id)
    return Response(status_code=204)


@router.get("/corridors/{corridor_id}", response_model=CorridorOut)
def get_corridor(corridor_id: str, repo: RepoDep) -> CorridorOut:
    c = repo.get_corridor(corridor_id)
    if c is None:
        raise not_found("corridor", corridor_id)
    return corridor_out(c)


@router.post(
    "/corridors/{corridor_id}/scenarios",
    status_code=201,
    response_model=ScenarioOut,
    summary="Add a scenario (demand and boundary series, or an observed day) to a corridor",
    description="JSON body (ScenarioIn) or a JSON file as multipart field 'file'; or an observed day: multipart "
    "'observed' (the field files of ccong.io.observed, or one .zip) and 'params' (the calibrated parameters), "
    "whose geometry must be the corridor's (segments, lengths, lanes, step).",
    openapi_extra=_upload_body("ScenarioIn", "a JSON series file"),
)
async def create_scenario(corridor_id: str, request: Request, repo: RepoDep, settings: SettingsDep, response: Response,
                          idempotency_key: IdempotencyKey = None) -> dict[str, Any]:
    out = await _create_scenario(corridor_id, request, repo, settings)
    response.headers["Location"] = f"/api/v1/scenarios/{out['id']}"
    return out


async def _create_scenario(corridor_id: str, request: Request, repo: Repo, settings: Settings) -> dict[str, Any]:
    corridor = await run_in_threadpool(repo.get_corridor, corridor_id)
    if corridor is None:
        raise not_found("corridor", corridor_id)
    upload = await _observed_upload(request, settings.max_upload_bytes)
    if upload is not None:
        day, notes = await run_in_threadpool(scenario_from_observed_upload, corridor, upload, settings)
        check_scenario(settings, day.scenario)
        return await run_in_threadpool(_store_scenario, repo, day.scenario, "observed", corridor.id, day, notes)
    name, data = await _read_body(request, settings.max_upload_bytes)
    if name:
        scenario = await run_in_threadpool(scenario_from_file, corridor, name, data)
        check_scenario(settings, scenario)
        return await run_in_threadpool(_store_scenario, repo, scenario, "json", corridor.id)
    prepared = await offload.run(prepared_upload.scenario_from_json, corridor.definition, corridor.name, data,
                                 settings, size=len(data))
    return await run_in_threadpool(_store_prepared_scenario, repo, prepared, corridor.id)


def _store_prepared_scenario(repo: Repo, prepared: PreparedScenario, corridor_id: str) -> dict[str, Any]:
    row = prepared_upload.store_scenario(repo, prepared, "json", corridor_id)
    out = prepared_upload.scenario_out(row, prepared)
    repo.s.commit()
    return out


def _store_scenario(repo: Repo, scenario: Scenario, source: str, corridor_id: str,
                    observed: ObservedDay | None = None, notes: list[str] | None = None) -> dict[str, Any]:
    row = add_scenario(repo, scenario, source, corridor_id, observed)
    repo.s.commit()
    return scenario_out(row, warnings=True, extra_warnings=notes)


@router.get("/corridors/{corridor_id}/scenarios", response_model=ScenarioList)
def list_scenarios(corridor_id: str, repo: RepoDep, limit: int = Query(100, ge=1, le=1000),
                   offset: int = Query(0, ge=0, le=1_000_000)) -> dict[str, Any]:
    if repo.get_corridor(corridor_id) is None:
        raise not_found("corridor", corridor_id)
    return {"items": [scenario_out(r) for r in repo.list_scenarios(corridor_id, limit, offset)],
            "total": repo.count_scenarios(corridor_id), "limit": limit, "offset": offset}


@router.delete("/scenarios/{scenario_id}", status_code=204, response_class=Response, responses=error_responses(409),
               summary="Delete a scenario with its analyses and results (running ones: cancelled first, 409 with "
               "Retry-After until they stop)")
def delete_scenario(scenario_id: str, repo: RepoDep) -> Response:
    deletion.delete_scenario(repo, scenario_id)
    return Response(status_code=204)


@router.get("/scenarios/{scenario_id}", response_model=ScenarioDetail)
def get_scenario(scenario_id: str, repo: RepoDep) -> dict[str, Any]:
    row = repo.get_scenario(scenario_id)
    if row is None:
        raise not_found("scenario", scenario_id)
    observed = repo.observed_meta(row.id) if row.source == "observed" else None
    return scenario_out(row, detail=True, observed=observed)
