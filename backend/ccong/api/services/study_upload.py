"""The days of a study as the service receives them (``POST /api/v1/studies``, multipart):

- ``days``: one part per observed day, each one .zip of a fields folder as ``POST /corridors`` takes it (the
  field files of ``ccong.io.observed``, optional ``meta.json``; a ``params.json`` beside the fields is used
  instead of calibrating the day). The day's date: ``meta.json``'s ``date``, a ``YYYY-MM-DD`` in the zip's
  file name, or ``meta.json``'s ``start``, in that order (``ccong.study.days.day_from_folder``);
- ``stations``: PeMS station 5-minute files, as ``POST /stations/fields`` takes them (with ``meta``,
  ``direction``, ``from_mile``, ``to_mile`` and the optional ``cell_m``, ``step_s``, ``density_from``): each
  file is split into days by the date of its rows, and a day with a gap is refused.

Every refusal is a 422 naming the day (the part's file name and date) and the field (``days[i]``,
``stations[i]``, then the day's field: ``cells``, ``date``, ``station 401 timestamp`` ...); it happens before
anything is stored (``ccong.study.days``'s checks on the whole set).
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path

from ccong.api.http.errors import ApiError
from ccong.api.services.observed_upload import Part, _basename, _unpack_zip
from ccong.settings import Settings
from ccong.study.days import (
    StationGrid,
    StudyDay,
    StudyDayError,
    checked,
    day_from_folder,
    days_from_stations,
)


@dataclass
class UploadedDay:
    """A study day read from its part: the day, its given parameter file (or None) and the form field."""

    day: StudyDay
    params: bytes | None
    field: str


@dataclass
class StudyUpload:
    days: list[Part]
    stations: list[Part]
    grid: StationGrid | None


def _refusal(e: StudyDayError, field: str, tmp: str, name: str) -> ApiError:
    message = str(e).replace(tmp + "/", "").replace(tmp, name)
    return ApiError(422, message, f"{field}.{e.field}")


def read_days(upload: StudyUpload, settings: Settings) -> list[UploadedDay]:
    """Every day of the upload, checked as ``ccong study`` checks them (one corridor, each date once), by
    date; or the 422 of the first day refused."""
    if not upload.days and not upload.stations:
        raise ApiError(422, "a study needs at least one day: send each observed day as a form field 'days' (one "
                       ".zip of its field files each, named with its date, e.g. 2022-11-30.zip) or station files as "
                       "'stations' (with 'meta', 'direction', 'from_mile', 'to_mile')", "days")
    out: list[UploadedDay] = []
    by_source: dict[str, UploadedDay] = {}
    with tempfile.TemporaryDirectory(prefix="ccong-study-") as tmp:
        for i, part in enumerate(upload.days):
            name = _basename(part.filename) or f"day {i + 1}"
            field = f"days[{i}]"
            if not name.lower().endswith(".zip"):
                raise ApiError(422, f"day {name}: a study day is one .zip of the day's field files (q_hat, rho_hat, "
                               "v_hat and the mappings, or observed.csv + cells.csv; optional meta.json and "
                               "params.json), named with its date (e.g. 2022-11-30.zip)", field)
            folder = Path(tmp) / str(i) / Path(name).stem
            folder.mkdir(parents=True)
            try:
                _unpack_zip(part, folder, settings.max_upload_bytes)
            except ApiError as e:
                raise ApiError(e.status, f"day {name}: {e.message}", field, e.headers) from e
            try:
                day = day_from_folder(folder)
            except StudyDayError as e:
                raise _refusal(e, field, str(folder), name) from e
            day.source = name
            params = Path(day.params_path).read_bytes() if day.params_path else None
            day.params_path = None
            day.observed.source = name
            item = UploadedDay(day, params, field)
            out.append(item)
            by_source[name] = item
        for i, part in enumerate(upload.stations):
            name = _basename(part.filename) or f"stations {i + 1}"
            field = f"stations[{i}]"
            if upload.grid is None:
                raise ApiError(422, f"station file {name} without the station metadata and grid: give 'meta', "
                               "'direction', 'from_mile' and 'to_mile' with it", "meta")
            try:
                days = days_from_stations((name, part.data), upload.grid)
            except StudyDayError as e:
                raise ApiError(422, str(e), f"{field}.{e.field}") from e
            for day in days:
                item = UploadedDay(day, None, field)
                out.append(item)
                by_source[day.source] = item
        try:
            ordered = checked([u.day for u in out])
        except StudyDayError as e:
            culprit = next((u for src, u in by_source.items() if e.day.endswith(f"({src})")), None)
            raise ApiError(422, str(e), f"{culprit.field if culprit else 'days'}.{e.field}") from e
    by_id = {id(u.day): u for u in out}
    return [by_id[id(d)] for d in ordered]
