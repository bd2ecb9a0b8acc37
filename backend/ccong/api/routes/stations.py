"""POST /stations/fields: loop-detector stations (PeMS 5-minute file + station metadata) -> the observed
fields of a corridor, as a zip of the matrices layout (``ccong fields --stations`` over HTTP). The zip is
what ``POST /corridors`` takes as an observed day, with the parameters ``ccong calibrate`` fits to it."""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import Response
from starlette.datastructures import UploadFile

from ccong.api.deps import AgencyDep, SettingsDep
from ccong.api.http.errors import ApiError
from ccong.api.http.uploads import too_large
from ccong.api.services.stations import fields_zip, station_grid_form

router = APIRouter(tags=["observed days"])
_FILE = {"type": "string", "format": "binary"}
#: the form, declared by hand (the route reads it itself, to check its size and files first)
_FORM = {
    "requestBody": {
        "required": True,
        "content": {"multipart/form-data": {"schema": {
            "type": "object",
            "required": ["stations", "meta", "direction", "from_mile", "to_mile"],
            "properties": {
                "stations": {**_FILE, "description": "the PeMS station 5-minute file (CSV text)"},
                "meta": {**_FILE, "description": "the PeMS station metadata (tab- or comma-separated)"},
                "direction": {"type": "string", "enum": ["north", "south", "east", "west"],
                              "description": "the direction of travel"},
                "from_mile": {"type": "number", "description": "absolute postmile where the corridor starts"},
                "to_mile": {"type": "number", "description": "absolute postmile where it ends"},
                "cell_m": {"type": "number", "minimum": 50, "maximum": 5000, "default": 400,
                           "description": "cell length, m"},
                "step_s": {"type": "number", "minimum": 1, "maximum": 300, "default": 10,
                           "description": "time step, s"},
                "density_from": {"type": "string", "enum": ["auto", "flow-speed", "occupancy"], "default": "auto"},
            },
        }}},
    }
}
_ZIP = {"schema": {**_FILE, "description": "a zip of the observed fields"}}
#: the zip, also as application/octet-stream (Accept: application/octet-stream), the binary answer a
#: generated client reads (openapi-python-client knows no application/zip)
ZIP_TYPES = ("application/zip", "application/octet-stream")


@router.post(
    "/stations/fields",
    summary="Loop-detector stations (PeMS 5-minute + metadata) -> observed fields (zip)",
    description="Multipart: 'stations' (PeMS station 5-minute file), 'meta' (station metadata), 'direction' "
    "(north, south, east or west: the direction of travel), 'from_mile' and 'to_mile' (absolute postmiles), "
    "optional 'cell_m' (400), 'step_s' (10), 'density_from' (auto, flow-speed, occupancy). Answers a zip of "
    "the observed fields (q_hat, rho_hat, v_hat, the mappings, meta.json with the % observed summary) to "
    "calibrate with `ccong calibrate` and upload with POST /corridors. Refusals are "
    "422s naming the file, row and fix (docs/formats.md).",
    response_class=Response,
    responses={200: {"description": "the observed fields as a zip (application/zip; application/octet-stream "
                     "when Accept asks for it)", "content": {t: _ZIP for t in ZIP_TYPES},
                     "headers": {"X-Fields-Steps": {"description": "steps of the fields", "schema": {"type": "integer"}},
                                 "X-Fields-Cells": {"description": "cells of the fields", "schema": {"type": "integer"}},
                                 "Content-Disposition": {"description": "attachment; filename=...",
                                                         "schema": {"type": "string"}}}}},
    openapi_extra=_FORM,
)
async def station_fields(request: Request, settings: SettingsDep, _agency: AgencyDep) -> Response:
    if not request.headers.get("content-type", "").startswith("multipart/form-data"):
        raise ApiError(415, "send multipart/form-data with the files 'stations' and 'meta' (curl -F stations=@... "
                       "-F meta=@... -F direction=north -F from_mile=10 -F to_mile=14)", "stations")
    length = request.headers.get("content-length")
    if length and length.isdigit() and int(length) > settings.max_upload_bytes:
        raise too_large(settings.max_upload_bytes, int(length))
    form = await request.form()
    files: dict[str, tuple[str, bytes]] = {}
    for key in ("stations", "meta"):
        value = form.get(key)
        if not isinstance(value, UploadFile):
            raise ApiError(422, f"form field '{key}' must be a file (the PeMS "
                           f"{'station 5-minute file' if key == 'stations' else 'station metadata'})", key)
        files[key] = (Path(value.filename or key).name, await value.read())
    grid = station_grid_form(form)
    data, summary = await run_in_threadpool(
        fields_zip, files["stations"], files["meta"], grid.direction, grid.from_mile, grid.to_mile, grid.cell_m,
        grid.step_s, grid.density_from)
    accept = request.headers.get("accept", "").lower()
    media_type = ZIP_TYPES[1] if ZIP_TYPES[1] in accept and ZIP_TYPES[0] not in accept else ZIP_TYPES[0]
    return Response(content=data, media_type=media_type,
                    headers={"Content-Disposition": 'attachment; filename="observed-fields.zip"',
                             "X-Fields-Steps": str(summary["steps"]), "X-Fields-Cells": str(summary["cells"])})
