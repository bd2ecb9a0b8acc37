"""An observed day uploaded to the service: the field files of ``ccong.io.observed`` (as multipart parts
``observed``, or one .zip holding them) and the calibrated parameters (part ``params``, the
``ccong-params/1`` JSON of ``ccong calibrate``) become a scenario and its observed fields through
``ccong.calibration.fit.scenario_from_fields``, exactly as ``ccong run --observed DIR --params P.json`` builds it.

The parts are written to a temporary directory (only the known file names, so no part or zip member can
write elsewhere; zip members with absolute paths, '..', or links are refused), read by the importers of
``ccong.io`` and the directory is removed. Errors are 422 with the importer's message (file, row, column,
fix) without the temporary paths, under the field ``observed`` or ``params``; nothing is stored.
"""

from __future__ import annotations

import io
import json
import logging
import stat
import tempfile
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import TYPE_CHECKING, Any

import numpy as np
from pydantic import ValidationError

from ccong.api.http.errors import ApiError, validation_items
from ccong.io.observed import FIELD_FILES
from ccong.scenario import Scenario
from ccong.settings import Settings

if TYPE_CHECKING:
    from ccong.io.observed import ObservedFields
    from ccong.io.params import CalibratedParams

log = logging.getLogger("ccong.api")

# the file names come from ccong.io's format table: an upload holds what `ccong run --observed DIR` reads
PARAMS_IN_FIELDS = "params.json"  # a parameter file beside the fields (as in examples/observed-small) is taken too
NAMES_HINT = ("q_hat, rho_hat, v_hat, lane_mapping, on_ramp_mapping, off_ramp_mapping (each .npy or .parquet), or "
              "observed.csv + cells.csv; optional meta.json (docs/formats.md, 'Observed fields')")
MAX_ZIP_MEMBERS = 500
FIELDS = ("speed", "density", "flow")


@dataclass
class Part:
    filename: str
    data: bytes


@dataclass
class ObservedUpload:
    """The parts of one observed-day upload, as the route read them."""

    observed: list[Part]
    params: Part | None
    name: str | None = None


@dataclass
class ObservedDay:
    scenario: Scenario
    #: ``speed`` (km/h), ``density`` (veh/km/lane), ``flow`` (veh/h), each (steps, segments)
    fields: dict[str, np.ndarray]
    #: what the upload held, stored with the fields
    meta: dict[str, Any] = field(default_factory=dict)


def upload_basename(name: str) -> str:
    return PurePosixPath((name or "").replace("\\", "/")).name


def unpack_zip(part: Part, dest: Path, max_bytes: int) -> list[str]:
    """Write the observed-field members of a zip into ``dest`` (flattened to their file names)."""
    zname = upload_basename(part.filename)
    try:
        archive = zipfile.ZipFile(io.BytesIO(part.data))
    except (zipfile.BadZipFile, ValueError, OSError) as e:
        raise ApiError(422, f"{zname}: not a readable zip archive ({e}). Fix: zip the field files (zip -j day.zip "
                       "q_hat.npy ...) or send them as separate 'observed' parts", "observed") from e
    infos = archive.infolist()
    if len(infos) > MAX_ZIP_MEMBERS:
        raise ApiError(422, f"{zname}: the archive holds {len(infos)} entries; an observed day is at most a few files "
                       f"(limit {MAX_ZIP_MEMBERS}). Fix: zip only the field files of one day", "observed")
    taken: dict[str, str] = {}
    total = 0
    for info in infos:
        raw = info.filename
        pieces = raw.replace("\\", "/").split("/")
        if raw.startswith(("/", "\\")) or ".." in pieces or ":" in pieces[0]:
            raise ApiError(422, f"{zname}: the member '{raw}' points outside the archive (an absolute path, a drive "
                           "or '..'); nothing was stored. Fix: zip the files themselves (zip -j day.zip q_hat.npy ...)",
                           "observed")
        if stat.S_ISLNK(info.external_attr >> 16):
            raise ApiError(422, f"{zname}: the member '{raw}' is a symbolic link; nothing was stored. Fix: zip the "
                           "files themselves, not links to them", "observed")
        base = pieces[-1]
        if info.is_dir() or not base or base.startswith(".") or pieces[0] == "__MACOSX":
            continue
        if base not in FIELD_FILES and base != PARAMS_IN_FIELDS:
            continue  # e.g. a README beside the fields
        if base in taken:
            raise ApiError(422, f"{zname}: two members are named {base} ('{taken[base]}' and '{raw}'). Fix: zip the "
                           "files of one observed day", "observed")
        if info.flag_bits & 0x1:
            raise ApiError(422, f"{zname}: the member '{raw}' is encrypted. Fix: zip without a password", "observed")
        left = max_bytes - total
        if info.file_size > left:
            raise _too_large(zname, max_bytes)
        try:
            with archive.open(info) as fh:
                data = fh.read(left + 1)  # the declared size is not trusted
        except (zipfile.BadZipFile, zlib.error, NotImplementedError, RuntimeError, EOFError, ValueError, OSError) as e:
            raise ApiError(422, f"{zname}: the member '{raw}' cannot be unpacked ({e}). Fix: zip it again with "
                           "ordinary (deflate) compression", "observed") from e
        if len(data) > left:
            raise _too_large(zname, max_bytes)
        total += len(data)
        (dest / base).write_bytes(data)
        taken[base] = raw
    if not taken:
        held = ", ".join(i.filename for i in infos[:10]) or "nothing"
        raise ApiError(422, f"{zname}: no observed-field file in the archive (it holds: {held}). Fix: zip the files "
                       f"{NAMES_HINT}", "observed")
    return sorted(taken)


def _too_large(zname: str, max_bytes: int) -> ApiError:
    return ApiError(413, f"{zname}: the archive unpacks to more than {max_bytes} bytes; the limit is {max_bytes} "
                    "bytes unpacked (CCONG_MAX_UPLOAD_BYTES): send a shorter period or fewer cells", "observed")


def _write_parts(parts: list[Part], dest: Path) -> list[str]:
    names: list[str] = []
    for part in parts:
        base = upload_basename(part.filename)
        if not base:
            raise ApiError(422, "an 'observed' part has no file name; send each field as a file "
                           "(curl -F observed=@q_hat.npy ...)", "observed")
        if base not in FIELD_FILES and base != PARAMS_IN_FIELDS:
            raise ApiError(422, f"'{base}' is not an observed-field file. Fix: name the files {NAMES_HINT}; or send "
                           "one .zip holding them", "observed")
        if base in names:
            raise ApiError(422, f"'{base}' was sent twice. Fix: send each field file once", "observed")
        (dest / base).write_bytes(part.data)
        names.append(base)
    return sorted(names)


class _Clean:
    """Messages of the importers without the temporary directory."""

    def __init__(self, fields_dir: Path, params_dir: Path, archive: str | None) -> None:
        self.fields_dir, self.params_dir, self.archive = str(fields_dir), str(params_dir), archive

    def __call__(self, text: str, in_archive: bool = False) -> str:
        out = text.replace(self.fields_dir + "/", "").replace(self.params_dir + "/", "")
        out = out.replace(self.fields_dir, self.archive or "the observed upload")
        out = out.replace(self.params_dir, "the parameter upload")
        if in_archive and self.archive and not out.startswith(self.archive):
            out = f"{self.archive}: {out}"  # the file named is a member of the archive
        return out


def _json_safe(obj: Any, limit: int = 65536) -> Any:
    try:
        text = json.dumps(obj, allow_nan=False)
    except (TypeError, ValueError):
        return None
    return obj if len(text) <= limit else None


def build(upload: ObservedUpload, settings: Settings) -> ObservedDay:
    """The scenario and observed fields of an upload, or a 422 naming the file and the fix: unpack the
    field files, take the parameter file, check both JSON files, read the fields within the size limits,
    read the parameters, build the scenario."""
    zipped = _archive_part(upload.observed)
    archive = upload_basename(zipped.filename) if zipped else None
    with tempfile.TemporaryDirectory(prefix="ccong-observed-") as tmp:
        fields_dir, params_dir = Path(tmp) / "fields", Path(tmp) / "params"
        fields_dir.mkdir()
        params_dir.mkdir()
        clean = _Clean(fields_dir, params_dir, archive)
        names = unpack_zip(zipped, fields_dir, settings.max_upload_bytes) if zipped else _write_parts(
            upload.observed, fields_dir)
        params = _params_part(upload.params, fields_dir)
        names = [n for n in names if n != PARAMS_IN_FIELDS]
        params_name = upload_basename(params.filename) or "params.json"
        _check_json_files(params, params_name, fields_dir, archive)
        params_path = params_dir / params_name
        params_path.write_bytes(params.data)
        obs = _read_fields(fields_dir, clean, settings)
        cp = _read_params(params_path, clean)
        obs.source = Path(archive).stem if archive else "observed day"
        scenario, fields = _scenario(obs, cp, params_name, clean)
    if upload.name:
        scenario = scenario.model_copy(update={"name": upload.name})
    meta = {
        "files": names,
        "archive": archive,
        "params": params_name,
        "cells": obs.cells,
        "cell_km": obs.cell_km,
        "step_s": obs.step_s,
        "meta_json": _json_safe(obs.meta),
        "fit": _json_safe(cp.fit),
        "fit_report": _fit_report(obs, cp, params_name),
    }
    return ObservedDay(scenario=scenario, fields=fields, meta=meta)


def _fit_report(obs: ObservedFields, cp: CalibratedParams, params_name: str) -> dict[str, Any] | None:
    """The uncontrolled model against the uploaded day, as ``ccong simulate --observed`` reports it (TTS
    error, MAPE speed and density, per-segment errors, observed vs model TTS); None if it cannot run."""
    from ccong.calibration.fit import fit_report
    from ccong.io.errors import DataFormatError

    try:
        report, _ = fit_report(obs, cp, params_name)
    except (DataFormatError, ValueError):
        return None
    return _json_safe(report)  # type: ignore[no-any-return]


def _archive_part(observed: list[Part]) -> Part | None:
    """The one .zip of the upload, or None when the field files came one part each."""
    if not observed:
        raise ApiError(422, "no observed fields: send the field files as form field 'observed' (one part per file: "
                       f"{NAMES_HINT}) or one .zip holding them", "observed")
    zips = [p for p in observed if p.filename.lower().endswith(".zip")]
    if zips and len(observed) > 1:
        sent = ", ".join(upload_basename(p.filename) or "?" for p in observed)
        raise ApiError(422, f"send the observed day either as files or as one .zip, not both ({sent})", "observed")
    return zips[0] if zips else None


def _params_part(sent: Part | None, fields_dir: Path) -> Part:
    """The parameter file: the part 'params', or a params.json among the field files (taken out of them)."""
    beside = fields_dir / PARAMS_IN_FIELDS
    params = sent
    if params is None and beside.exists():
        params = Part(PARAMS_IN_FIELDS, beside.read_bytes())
    elif params is not None and beside.exists():
        raise ApiError(422, f"two parameter files: the part 'params' ({upload_basename(params.filename) or 'text'}) and "
                       f"{PARAMS_IN_FIELDS} among the observed files. Fix: send one of them", "params")
    if params is None:
        raise ApiError(422, "the observed fields need their calibrated parameters: add the form field 'params' "
                       "with the ccong-params/1 JSON written by `ccong calibrate` (e.g. -F params=@params.json; "
                       "docs/formats.md, 'Calibrated parameters')", "params")
    beside.unlink(missing_ok=True)
    return params


def _check_json_files(params: Part, params_name: str, fields_dir: Path, archive: str | None) -> None:
    """The parameter file is JSON, and it and meta.json hold nothing the importers would choke on or
    mis-report (NaN, 1e400, deep nesting, NUL), named before they are parsed."""
    if not params_name.lower().endswith(".json"):
        raise ApiError(422, f"'{params_name}': the calibrated parameters are a JSON file (ccong-params/1, written "
                       "by `ccong calibrate`); send it as -F params=@params.json (a metanet-calibration results "
                       "folder: convert it first with `ccong import-params FOLDER --out params.json`)", "params")
    _strict_json(params.data, params_name, "params")
    meta_json = fields_dir / "meta.json"
    if meta_json.exists():
        _strict_json(meta_json.read_bytes(), f"{archive + ': ' if archive else ''}meta.json", "observed")


def _read_fields(fields_dir: Path, clean: _Clean, settings: Settings) -> ObservedFields:
    """The observed fields, within CCONG_MAX_SEGMENTS and CCONG_MAX_STEPS."""
    from ccong.io.errors import DataFormatError
    from ccong.io.observed import load_observed

    try:
        obs = load_observed(fields_dir)
    except DataFormatError as e:
        raise ApiError(422, clean(str(e), in_archive=True), "observed") from e
    except Exception as e:  # numpy/pyarrow on a file no importer check foresaw: still the planner's file
        log.warning("observed upload could not be read", exc_info=True)
        raise ApiError(422, clean(f"the observed fields could not be read ({type(e).__name__}: {e}). Fix: write "
                                  f"them as {NAMES_HINT}", in_archive=True), "observed") from e
    if obs.n_segments > settings.max_segments:
        raise ApiError(422, f"segments: the observed fields have {obs.n_segments} modelled cells; the limit is "
                       f"{settings.max_segments} (CCONG_MAX_SEGMENTS): split the corridor", "segments")
    if obs.steps > settings.max_steps:
        raise ApiError(422, f"steps: the observed fields have {obs.steps} steps; the limit is {settings.max_steps} "
                       "(CCONG_MAX_STEPS): upload a shorter period", "steps")
    return obs


def _read_params(params_path: Path, clean: _Clean) -> CalibratedParams:
    from ccong.io.errors import DataFormatError
    from ccong.io.params import load_params

    try:
        return load_params(params_path)
    except DataFormatError as e:
        raise ApiError(422, clean(str(e)), "params") from e


def _scenario(obs: ObservedFields, cp: CalibratedParams, params_name: str,
              clean: _Clean) -> tuple[Scenario, dict[str, np.ndarray]]:
    """The scenario and fields of ``ccong run --observed``; an invalid scenario names its fields."""
    from ccong.calibration.fit import scenario_from_fields
    from ccong.io.errors import DataFormatError

    try:
        return scenario_from_fields(obs, cp, params_source=params_name)
    except DataFormatError as e:
        raise ApiError(422, clean(str(e)), "params") from e
    except ValidationError as e:
        items = validation_items(list(e.errors()), drop_body=False)
        detail = "; ".join(i["message"] if i["field"] == "body" else f"{i['field']}: {i['message']}"
                           for i in items[:3])
        raise ApiError(422, f"the scenario built from the observed fields and {params_name} is not valid: "
                       f"{detail}. Fix: check cell_km and step_s (meta.json) against the speeds of "
                       f"{params_name}", "params") from e


def _strict_json(data: bytes, name: str, field: str) -> None:
    """Refuse what the JSON importers would choke on or mis-report (see ccong.api.http.jsonbody)."""
    from ccong.api.http.jsonbody import JsonProblem, loads_strict

    try:
        loads_strict(data, name, syntax_status=422)
    except JsonProblem as e:
        message = e.message if e.message.startswith(name) else f"{name}: {e.message}"
        raise ApiError(422, message, field) from e


def _differs(a: float, b: float) -> bool:
    return abs(a - b) > 1e-6 * max(1.0, abs(a), abs(b))


def check_corridor(definition: dict[str, Any], corridor_name: str, day: ObservedDay) -> list[str]:
    """Refuse an observed day whose geometry is not the corridor's (segments, lengths, lanes, step);
    return warnings where only the parameters or the control zone differ (the scenario keeps the
    calibrated ones, as ``ccong run --observed`` does)."""
    sc = day.scenario
    segs = definition["segments"]
    again = ("; or create a new corridor from this observed day: POST /api/v1/corridors with the same parts "
             "(the dashboard's 'Upload an observed day')")
    if sc.n_segments != len(segs):
        raise ApiError(422, f"the observed fields have {sc.n_segments} modelled segments ({sc.n_segments + 2} cells: "
                       f"the first and last are boundary cells) but corridor '{corridor_name}' has {len(segs)}. Fix: "
                       f"upload fields with {len(segs) + 2} cells (the corridor's {len(segs)} segments and the two "
                       f"boundary cells) and parameters for {len(segs)} segments{again}", "observed")
    if _differs(sc.step_s, float(definition["step_s"])):
        raise ApiError(422, f"the observed fields have a step of {sc.step_s:g} s (meta.json step_s, default 10) but "
                       f"corridor '{corridor_name}' has {float(definition['step_s']):g} s. Fix: give step_s = "
                       f"{float(definition['step_s']):g} in meta.json (and fields on that grid){again}", "observed")
    for i, (mine, theirs) in enumerate(zip(sc.segments, segs, strict=True)):
        if _differs(mine.length_km, float(theirs["length_km"])):
            raise ApiError(422, f"segment {i} is {mine.length_km:g} km long in the observed fields (meta.json cell_km, "
                           f"default 0.4) but {float(theirs['length_km']):g} km in corridor '{corridor_name}'. Fix: "
                           f"give the cell length of the corridor in meta.json{again}", "observed")
        if _differs(mine.lanes, float(theirs["lanes"])):
            raise ApiError(422, f"segment {i} has {mine.lanes:g} lanes in the observed fields (lane_mapping[{i + 1}]) "
                           f"but {float(theirs['lanes']):g} in corridor '{corridor_name}'. Fix: upload the lane "
                           f"mapping of the corridor{again}", "observed")
    notes: list[str] = []
    names = ("v_free_kmh", "rho_cr_veh_km_lane", "alpha", "tau_s", "nu_km2_h", "kappa_veh_km_lane")
    changed = sorted({k for mine, theirs in zip(sc.segments, segs, strict=True) for k in names
                      if _differs(float(getattr(mine, k)), float(theirs[k]))})
    for k in ("capacity_veh_h_lane", "rho_max_veh_km_lane"):
        if _differs(float(getattr(sc, k)), float(definition[k])):
            changed.append(k)
    params = day.meta.get("params", "the parameter file")
    if changed:
        notes.append(f"the calibrated parameters of {params} differ from corridor '{corridor_name}' "
                     f"({', '.join(changed)}); this scenario uses the calibrated ones")
    zone = definition["control_zone"]
    if (sc.control_zone.first_segment, sc.control_zone.last_segment) != (zone["first_segment"], zone["last_segment"]):
        notes.append(f"the control zone of this scenario is segments {sc.control_zone.first_segment}-"
                     f"{sc.control_zone.last_segment} (uncontrolled_segments of {params}); the corridor's is "
                     f"{zone['first_segment']}-{zone['last_segment']}")
    return notes


def fields_npz(day: ObservedDay) -> bytes:
    from ccong.analysis.result import arrays_npz

    return arrays_npz({k: day.fields[k] for k in FIELDS})
