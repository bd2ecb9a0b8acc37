"""Loop-detector stations -> observed fields: the grid fields of a station upload (the fields resource's
and a study's, read and checked once) and the zip of the fields ``POST /stations/fields`` answers."""

from __future__ import annotations

import io
import zipfile
from pathlib import Path
from tempfile import TemporaryDirectory
from typing import NamedTuple

from ccong.api.http.errors import ApiError


def fields_zip(stations: tuple[str, bytes], meta: tuple[str, bytes], direction: str, from_mile: float,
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
