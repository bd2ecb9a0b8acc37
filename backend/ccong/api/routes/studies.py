"""Studies (issue 28): many observed days of one corridor with one set of options; each day an analysis run
by the study's per-day job (calibrate, fit report, analysis or CC 0 without congestion); the day table, the
summary, the report (HTML, CSV, JSON) and its figures once every day has ended."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from fastapi import APIRouter, Query, Request, Response
from pydantic import ValidationError
from starlette.concurrency import run_in_threadpool
from starlette.datastructures import UploadFile

from ccong.api.deps import EgressDep, IdempotencyKey, QueueDep, RepoDep, SettingsDep
from ccong.api.http import caching
from ccong.api.http.errors import ApiError, ValidationItems, validation_items
from ccong.api.http.uploads import parse_json_bytes, too_large
from ccong.api.schemas.common import ErrorOut, Units
from ccong.api.schemas.studies import ReportFormat, StudyFigure, StudyList, StudyOptionsIn, StudyOut
from ccong.api.services import studies as study_service
from ccong.api.services.observed_upload import Part
from ccong.api.services.stations import station_grid_form
from ccong.api.services.study_upload import StudyUpload, read_days
from ccong.api.services.webhooks import check_callback_url
from ccong.study.days import StationGrid
from ccong.webhooks import egress as egress_rules

router = APIRouter(tags=["studies"])


def _cache_headers(tag: str | None) -> dict[str, str]:
    """An ended study's answers carry its ETag and are revalidated at each use (not immutable as an ended
    analysis's: a retried day makes the study run, and end, again)."""
    return caching.revalidated_headers(tag) if tag is not None else caching.headers(None)


def _unchanged(tag: str | None, if_none_match: str | None) -> Response | None:
    if tag is None or not caching.matches(tag, if_none_match):
        return None
    return Response(status_code=304, headers=_cache_headers(tag))
ERRORS: dict[int | str, dict[str, Any]] = {s: {"model": ErrorOut} for s in (404, 409, 413, 415, 422, 429, 503)}
FORM = {
    "requestBody": {"required": True, "content": {"multipart/form-data": {"schema": {"type": "object", "properties": {
        "days": {"type": "array", "items": {"type": "string", "format": "binary"},
                 "description": "one part per observed day: a .zip of its field files (as POST /corridors takes "
                 "an observed day; optional meta.json, and params.json to use instead of calibrating), named with "
                 "its date (e.g. 2022-11-30.zip) unless meta.json gives it"},
        "stations": {"type": "array", "items": {"type": "string", "format": "binary"},
                     "description": "PeMS station 5-minute files, split into days by date (with meta, direction, "
                     "from_mile, to_mile as POST /stations/fields)"},
        "meta": {"type": "string", "format": "binary", "description": "station metadata (with 'stations')"},
        "direction": {"type": "string"}, "from_mile": {"type": "number"}, "to_mile": {"type": "number"},
        "cell_m": {"type": "number"}, "step_s": {"type": "number"}, "density_from": {"type": "string"},
        "options": {"type": "string", "description": "JSON: StudyOptionsIn (analysis options, ramp_capacity_veh_h, "
                    "fit_tts_error_bar, no_congestion_delay_min)"},
        "name": {"type": "string", "maxLength": 200},
        "corridor_id": {"type": "string", "description": "a stored corridor every day must fit (optional)"},
        "callback_url": {"type": "string", "description": "POSTed (study.ended) once every day has ended"},
    }}}}}}


def _text(form: Any, key: str, limit: int = 2000) -> str | None:
    value = form.get(key)
    if value is None:
        return None
    if not isinstance(value, str):
        raise ApiError(422, f"form field '{key}' is text, not a file", key)
    value = value.strip()
    if len(value) > limit:
        raise ApiError(422, f"form field '{key}' is {len(value)} characters long; give at most {limit}", key)
    return value or None


async def _files(form: Any, key: str) -> list[Part]:
    parts = []
    for value in form.getlist(key):
        if not isinstance(value, UploadFile):
            raise ApiError(422, f"form field '{key}' must be a file (curl -F {key}=@2022-11-30.zip)", key)
        parts.append(Part(value.filename or "", await value.read()))
    return parts


async def _grid(form: Any) -> StationGrid | None:
    meta = form.get("meta")
    if meta is None:
        return None
    if not isinstance(meta, UploadFile):
        raise ApiError(422, "form field 'meta' must be a file (the PeMS station metadata)", "meta")
    grid = station_grid_form(form)
    return StationGrid(meta=(Path(meta.filename or "meta.txt").name, await meta.read()), direction=grid.direction,
                       from_mile=grid.from_mile, to_mile=grid.to_mile, cell_m=grid.cell_m, step_s=grid.step_s,
                       density_from=grid.density_from)


def _options(text: str | None) -> StudyOptionsIn:
    if text is None:
        return StudyOptionsIn()
    obj = parse_json_bytes(text.encode(), "options")
    try:
        return StudyOptionsIn.model_validate(obj, strict=False)
    except ValidationError as e:
        raise ValidationItems(validation_items(list(e.errors()), prefix="options", drop_body=False)) from e


@router.post("/studies", status_code=202, response_model=StudyOut, responses=ERRORS, openapi_extra=FORM,
             summary="Submit a study: observed days of one corridor with one set of options; one job per day")
async def create_study(request: Request, repo: RepoDep, settings: SettingsDep, queue: QueueDep, response: Response,
                       egress: EgressDep, idempotency_key: IdempotencyKey = None) -> StudyOut:
    if not request.headers.get("content-type", "").startswith("multipart/form-data"):
        raise ApiError(415, "send multipart/form-data: the days as 'days' (one .zip each) or 'stations', and "
                       "'options' (JSON)", "days")
    length = request.headers.get("content-length")
    if length and length.isdigit() and int(length) > settings.max_upload_bytes:
        raise too_large(settings.max_upload_bytes, int(length))
    form = await request.form()
    callback_url = _text(form, "callback_url")
    if callback_url is not None:
        problem = egress_rules.url_problem(callback_url)
        if problem is not None:
            raise ApiError(422, f"callback_url: {problem}", "callback_url")
        check_callback_url(egress, callback_url)
    options = _options(_text(form, "options", 100_000))
    name, corridor_id = _text(form, "name", 200), _text(form, "corridor_id", 64)
    upload = StudyUpload(days=await _files(form, "days"), stations=await _files(form, "stations"),
                         grid=await _grid(form))
    days = await run_in_threadpool(read_days, upload, settings)

    def store() -> StudyOut:
        study, quota = study_service.create(repo, settings, queue, days, options, name, corridor_id, callback_url)
        response.headers.update(quota)
        return study_service.study_out(study_service.view(repo, study.id))

    out = await run_in_threadpool(store)
    response.headers["Location"] = f"/api/v1/studies/{out.id}"
    return out


@router.get("/studies", response_model=StudyList)
def list_studies(repo: RepoDep, limit: int = Query(100, ge=1, le=1000),
                 offset: int = Query(0, ge=0, le=1_000_000)) -> StudyList:
    items = [study_service.study_out(study_service.view_of(repo, s)) for s in repo.list_studies(limit, offset)]
    return StudyList(items=items, total=repo.count_studies(), limit=limit, offset=offset)


@router.get("/studies/{study_id}", response_model=StudyOut, responses=ERRORS,
            summary="A study: each day's status and progress; the day table and summary once every day has ended")
def get_study(study_id: str, repo: RepoDep, response: Response,
              if_none_match: caching.IfNoneMatch = None) -> StudyOut | Response:
    v = study_service.view(repo, study_id)
    tag = study_service.etag(v)
    unchanged = _unchanged(tag, if_none_match)
    if unchanged is not None:
        return unchanged
    response.headers.update(_cache_headers(tag))
    return study_service.study_out(v)


@router.post("/studies/{study_id}/cancel", response_model=StudyOut, responses=ERRORS,
             summary="Cancel the study's days: queued ones at once, running ones at their next window (a day "
             "another study links to is left running)")
def cancel_study(study_id: str, repo: RepoDep) -> StudyOut:
    study_service.cancel(repo, study_id)
    return study_service.study_out(study_service.view(repo, study_id))


@router.post("/studies/{study_id}/days/{date}/retry", status_code=202, response_model=StudyOut, responses=ERRORS,
             summary="Run a failed or cancelled day again, alone")
def retry_study_day(study_id: str, date: str, response: Response, repo: RepoDep, settings: SettingsDep,
                    queue: QueueDep) -> StudyOut:
    response.headers.update(study_service.retry_day(repo, settings, queue, study_id, date))
    return study_service.study_out(study_service.view(repo, study_id))


@router.delete("/studies/{study_id}", status_code=204, response_class=Response, responses=ERRORS,
               summary="Delete a study with its days' analyses that no other study links to (running ones: "
               "cancelled first, 409 with Retry-After until they stop)")
def delete_study(study_id: str, repo: RepoDep) -> Response:
    study_service.delete(repo, study_id)
    return Response(status_code=204)


@router.get("/studies/{study_id}/report", response_class=Response, responses=ERRORS,
            summary="The study's report once every day has ended: one offline HTML document (format=html), the day "
            "table (csv) or the table and every figure (json)")
def get_study_report(study_id: str, repo: RepoDep, format: ReportFormat = "html", units: Units = "metric",
               if_none_match: caching.IfNoneMatch = None) -> Response:
    tag = study_service.etag(study_service.view(repo, study_id), "report", format, str(units))
    unchanged = _unchanged(tag, if_none_match)
    if unchanged is not None:
        return unchanged
    body, media = study_service.report(repo, study_id, format, str(units))
    headers = _cache_headers(tag)
    if format != "json":
        headers["Content-Disposition"] = f'inline; filename="study-{study_id[:8]}.{format}"'
    return Response(body, media_type=media, headers=headers)


@router.get("/studies/{study_id}/figures/{name}", response_model=dict[str, Any], responses=ERRORS,
            summary="Plotly figure JSON of a study: delay-bars (the paper's bar chart), pair-1 and pair-2 (the "
            "pair's time-space diagrams)")
def get_study_figure(study_id: str, name: StudyFigure, repo: RepoDep, units: Units = "metric",
               if_none_match: caching.IfNoneMatch = None) -> Response:
    tag = study_service.etag(study_service.view(repo, study_id), "figure", name, str(units))
    unchanged = _unchanged(tag, if_none_match)
    if unchanged is not None:
        return unchanged
    return Response(study_service.figure_json(repo, study_id, name, str(units)), media_type="application/json",
                    headers=_cache_headers(tag))
