"""Corridors (geometry + parameters) and the scenarios (series) on them."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Query, Request
from starlette.concurrency import run_in_threadpool

from ccong.api import limits, services
from ccong.api.deps import RepoDep, SettingsDep
from ccong.api.errors import ApiError, not_found
from ccong.api.schemas import CorridorOut, ScenarioDetail, ScenarioIn, ScenarioOut
from ccong.db.repo import Repo
from ccong.scenario import Scenario
from ccong.settings import Settings

router = APIRouter(tags=["corridors"])


def _upload_body(ref: str, what: str) -> dict[str, Any]:
    return {
        "requestBody": {
            "required": True,
            "content": {
                "application/json": {"schema": {"$ref": f"#/components/schemas/{ref}"}},
                "multipart/form-data": {
                    "schema": {
                        "type": "object",
                        "required": ["file"],
                        "properties": {"file": {"type": "string", "format": "binary", "description": what}},
                    }
                },
            },
        }
    }


async def _read_body(request: Request, max_bytes: int) -> tuple[str, bytes]:
    """(filename, bytes) of a JSON body or of the multipart field ``file``."""
    ctype = request.headers.get("content-type", "")
    length = request.headers.get("content-length")
    if length and length.isdigit() and int(length) > max_bytes:
        raise ApiError(413, f"the upload is {int(length)} bytes; the limit is {max_bytes} bytes "
                       "(CCONG_MAX_UPLOAD_BYTES)", "body")
    if ctype.startswith("multipart/form-data"):
        form = await request.form()
        file = form.get("file")
        if file is None or isinstance(file, str):
            raise ApiError(422, "multipart upload without a file: send the JSON as the form field 'file'", "file")
        data = await file.read()
        name = file.filename or ""
    elif ctype.startswith("application/json") or not ctype:
        data, name = await request.body(), ""
    else:
        raise ApiError(415, f"unsupported content type '{ctype}': send application/json or multipart/form-data "
                       "with a field 'file'", "content-type")
    if len(data) > max_bytes:
        raise ApiError(413, f"the upload is {len(data)} bytes; the limit is {max_bytes} bytes "
                       "(CCONG_MAX_UPLOAD_BYTES)", "body")
    return name, data


@router.post(
    "/corridors",
    status_code=201,
    response_model=CorridorOut,
    summary="Create a corridor (JSON body, a JSON file as multipart field 'file', or CSV tables)",
    description="The body is a corridor (CorridorIn: segments, control_zone, parameters) or a full scenario "
    "(then its series are stored as a scenario too and scenario_id is returned).",
    openapi_extra=_upload_body("CorridorIn", "a corridor or scenario JSON file"),
)
async def create_corridor(request: Request, repo: RepoDep, settings: SettingsDep) -> CorridorOut:
    name, data = await _read_body(request, settings.max_upload_bytes)
    if name and name.lower().endswith(".csv"):
        form = await request.form()  # cached by Starlette: the same parsed form _read_body read
        extra = form.get("series")
        series = (extra.filename, await extra.read()) if extra is not None and not isinstance(extra, str) else None
        corridor, scenario = services.corridor_from_csv(name, data, *(series or (None, None)))
        return await run_in_threadpool(_store_corridor, repo, settings, corridor, scenario)
    if name and not name.lower().endswith(".json"):
        raise ApiError(415, f"'{name}': corridor files are JSON (the scenario schema) or CSV (a segment table as "
                       "field 'file', with the time-series table as field 'series'); see docs/formats.md", "file")
    obj = services.parse_json_bytes(data, "file" if name else "body")
    corridor, scenario = services.corridor_from_upload(obj)
    return await run_in_threadpool(_store_corridor, repo, settings, corridor, scenario)


def _store_corridor(repo: Repo, settings: Settings, corridor: Any, scenario: Scenario | None) -> CorridorOut:
    limits.check_segments(settings, len(corridor.segments))
    if scenario is not None:
        limits.check_scenario(settings, scenario)
    row = repo.add_corridor(corridor.name, services.corridor_definition(corridor))
    scenario_id = None
    if scenario is not None:
        scenario_id = services.add_scenario(repo, scenario, "json", row.id).id
    repo.s.commit()
    return services.corridor_out(row, scenario_id)


@router.get("/corridors", response_model=list[CorridorOut])
def list_corridors(
    repo: RepoDep, limit: int = Query(100, ge=1, le=1000), offset: int = Query(0, ge=0, le=1_000_000)
) -> list[CorridorOut]:
    return [services.corridor_out(c) for c in repo.list_corridors(limit, offset)]


@router.get("/corridors/{corridor_id}", response_model=CorridorOut)
def get_corridor(corridor_id: str, repo: RepoDep) -> CorridorOut:
    c = repo.get_corridor(corridor_id)
    if c is None:
        raise not_found("corridor", corridor_id)
    return services.corridor_out(c)


@router.post(
    "/corridors/{corridor_id}/scenarios",
    status_code=201,
    response_model=ScenarioOut,
    summary="Add a scenario (demand and boundary series) to a corridor",
    description="JSON body (ScenarioIn) or a JSON file as multipart field 'file'. Observed-field files "
    "(ccong.io formats) will be accepted here too.",
    openapi_extra=_upload_body("ScenarioIn", "a JSON series file"),
)
async def create_scenario(corridor_id: str, request: Request, repo: RepoDep, settings: SettingsDep) -> dict[str, Any]:
    corridor = await run_in_threadpool(repo.get_corridor, corridor_id)
    if corridor is None:
        raise not_found("corridor", corridor_id)
    name, data = await _read_body(request, settings.max_upload_bytes)
    if name:
        scenario = services.scenario_from_observed_upload(corridor, name, data)
        source = "json"
    else:
        body = ScenarioIn.model_validate(services.parse_json_bytes(data, "body"))
        scenario = services.scenario_on_corridor(corridor, body)
        source = "json"
    limits.check_scenario(settings, scenario)
    return await run_in_threadpool(_store_scenario, repo, scenario, source, corridor.id)


def _store_scenario(repo: Repo, scenario: Scenario, source: str, corridor_id: str) -> dict[str, Any]:
    row = services.add_scenario(repo, scenario, source, corridor_id)
    repo.s.commit()
    return services.scenario_out(row, warnings=True)


@router.get("/corridors/{corridor_id}/scenarios", response_model=list[ScenarioOut])
def list_scenarios(corridor_id: str, repo: RepoDep) -> list[dict[str, Any]]:
    if repo.get_corridor(corridor_id) is None:
        raise not_found("corridor", corridor_id)
    return [services.scenario_out(r) for r in repo.list_scenarios(corridor_id)]


@router.get("/scenarios/{scenario_id}", response_model=ScenarioDetail)
def get_scenario(scenario_id: str, repo: RepoDep) -> dict[str, Any]:
    row = repo.get_scenario(scenario_id)
    if row is None:
        raise not_found("scenario", scenario_id)
    return services.scenario_out(row, detail=True)
