"""The calibrated-parameter file (``ccong-params/1``): METANET parameters of the modelled segments of
one observed corridor and day, with the estimated ramp series. See ``docs/formats.md``.

Segment indices count the *modelled* segments: segment 0 is the first cell after the upstream
boundary cell (cell 1 of the observed fields).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from ccong.io.errors import DataFormatError
from ccong.io.finite import first_non_finite
from ccong.io.metanet_calibration import is_results_folder, load_results_folder
from ccong.io.param_models import PARAMS_FORMAT, CalibratedParams, OffRampFit, OnRampFit


def _loc(err: Any) -> str:
    out = ""
    for part in err.get("loc", ()):
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def parse_params(data: bytes, name: str) -> CalibratedParams:
    """A ``ccong-params/1`` JSON document (bytes of a file called ``name``), with errors naming it."""
    if data[:6] == b"\x93NUMPY":
        raise DataFormatError(name, "a numpy .npy array, not the ccong-params/1 JSON",
                              "give the JSON written by `ccong calibrate`; a metanet-calibration results folder "
                              "is imported with `ccong import-params FOLDER --out params.json` (docs/formats.md)")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise DataFormatError(name, "a binary file, not the ccong-params/1 JSON (not UTF-8 text)",
                              "give the JSON written by `ccong calibrate` (docs/formats.md, calibrated "
                              "parameters)") from None
    try:
        raw = json.loads(text)
    except json.JSONDecodeError as e:
        raise DataFormatError(name, f"invalid JSON ({e.msg})", "fix the JSON syntax", row=e.lineno) from e
    bad = first_non_finite(raw)
    if bad:
        raise DataFormatError(name, f"{bad} is NaN or infinite", "give a finite number (or remove the field to "
                              "use its default)", column=bad)
    try:
        return CalibratedParams.model_validate(raw)
    except ValidationError as e:
        err = e.errors()[0]
        raise DataFormatError(name, f"{err['msg']}", "see docs/formats.md (calibrated parameters) for the fields",
                              column=_loc(err)) from e


def load_params(path: str | Path) -> CalibratedParams:
    """Read a parameter file; a metanet-calibration results folder is imported (see
    :mod:`ccong.io.metanet_calibration`)."""
    p = Path(path)
    if not p.exists():
        raise DataFormatError(p, "file not found", "check the path of the parameter file")
    if p.is_dir():
        if is_results_folder(p):
            return load_results_folder(p)
        raise DataFormatError(p, "a folder, not a parameter file",
                              "give the ccong-params/1 JSON written by `ccong calibrate`, or a metanet-calibration "
                              "results folder (v_free.npy, rho_crit.npy, a.npy, tau.npy, K.npy, eta_high.npy, ...)")
    return parse_params(p.read_bytes(), str(p))


def save_params(params: CalibratedParams, path: str | Path) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(params.model_dump(mode="json", exclude_none=True), indent=1))
    return p


__all__ = ["PARAMS_FORMAT", "CalibratedParams", "OffRampFit", "OnRampFit", "load_params", "parse_params", "save_params"]
