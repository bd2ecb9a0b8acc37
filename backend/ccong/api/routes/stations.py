"""POST /stations/fields: loop-detector stations (PeMS 5-minute file + station metadata) -> the observed
fields of a corridor, as a zip of the matrices layout (``ccong fields --stations`` over HTTP). The zip is
what ``POST /corridors`` takes as an observed day, with the parameters ``ccong calibrate`` fits to it."""

from __future__ import annotations

import io
import zipfile
from pathlib import Path
from tempfile import TemporaryDirectory
from typing import NamedTuple

from fastapi import APIRouter, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import Response
from starlette.datastructures import UploadFile

from ccong.api.deps import AgencyDep, SettingsDep
from ccong.api.http.errors import ApiError
from ccong.api.http.uploads import too_large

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


def _fields_zip(stations: tuple[str, bytes], meta: tuple[str, bytes], direction: str, from_mile: float,
                to_mile: float, cell_m: float, step_s: float, density_from: str) -> tuple[bytes, dict[str, object]]:
    from ccong.io.errors import DataFormatError
    from ccong.io.formats import SOURCE_FORMATS
    from ccong.io.observed import FIELD_FILES
    from ccong.io.stations import StationFields, write_station_fields

    try:
        sf = SOURCE_FORMATS["pems-stations"].read(stations, meta, direction=direction, from_mile=from_mile,
                                                  to_mile=to_mile, cell_m=cell_m, step_s=step_s,
                                                  density_from=density_from)
        assert isinstance(sf, StationFields)
    except DataFormatError as e:
        raise ApiError(422, str(e), "stations" if e.file == stations[0] else "meta") from e
    buf = io.BytesIO()
    with TemporaryDirectory(prefix="ccong-stations-") as tmp:
        d = write_station_fields(sf, Path(tmp) / "fields")
        with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
            for p in sorted(d.iterdir()):
                if p.name in FIELD_FILES:  # exactly what the observed-day upload reads
                    z.write(p, p.name)
    obs = sf.observed
    summary: dict[str, object] = {"steps": obs.steps, "cells": obs.cells,
                                  "mean_pct_observed": obs.meta["mean_pct_observed"],
                                  "low_observed_stations": obs.meta["low_observed_stations"]}
    return buf.getvalue(), summary


def _number(form: object, name: str, default: float | None = None) -> float:
    raw = form.get(name)  # type: ignore[attr-defined]
    if raw is None or raw == "":
        if default is None:
            raise ApiError(422, f"form field '{name}' is missing: give it as a number (miles for the postmiles)", name)
        return default
    try:
        return float(raw)
    except (TypeError, ValueError):
        raise ApiError(422, f"form field '{name}' = {raw!r} is not a number", name) from None


class StationGridForm(NamedTuple):
    """The grid form fields of a station upload (the fields resource's and a study's)."""

    direction: str
    from_mile: float
    to_mile: float
    cell_m: float
    step_s: float
    density_from: str


def station_grid_form(form: object) -> StationGridForm:
    """The grid fields of a multipart form, each checked with a message naming it."""
    direction = str(form.get("direction") or "")  # type: ignore[attr-defined]
    if direction.strip().lower() not in ("north", "south", "east", "west", "n", "s", "e", "w"):
        raise ApiError(422, f"form field 'direction' = {direction!r}: give north, south, east or west", "direction")
    density_from = str(form.get("density_from") or "auto")  # type: ignore[attr-defined]
    if density_from not in ("auto", "flow-speed", "occupancy"):
        raise ApiError(422, f"form field 'density_from' = {density_from!r}: give auto, flow-speed or occupancy",
                       "density_from")
    cell_m, step_s = _number(form, "cell_m", 400.0), _number(form, "step_s", 10.0)
    if not (50.0 <= cell_m <= 5000.0 and 1.0 <= step_s <= 300.0):
        raise ApiError(422, "cell_m must be in 50..5000 m and step_s in 1..300 s", "cell_m")
    return StationGridForm(direction, _number(form, "from_mile"), _number(form, "to_mile"), cell_m, step_s,
                           density_from)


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
        _fields_zip, files["stations"], files["meta"], grid.direction, grid.from_mile, grid.to_mile, grid.cell_m,
        grid.step_s, grid.density_from)
    accept = request.headers.get("accept", "").lower()
    media_type = ZIP_TYPES[1] if ZIP_TYPES[1] in accept and ZIP_TYPES[0] not in accept else ZIP_TYPES[0]
    return Response(content=data, media_type=media_type,
                    headers={"Content-Disposition": 'attachment; filename="observed-fields.zip"',
                             "X-Fields-Steps": str(summary["steps"]), "X-Fields-Cells": str(summary["cells"])})
