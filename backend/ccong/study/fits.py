"""A day's calibration, kept for the next run of the same day: the calibration depends on the day's observed
fields, the calibration options and the engine's code, not on the analysis options (fidelity, horizons,
constraints, interventions). So a refined day (issue 30) takes its screen's fit, and a study of the same days
under other analysis options takes the fits of the first, instead of calibrating each day again (11/30, the
whole real day: its calibration is 23.7 s of its screened day's 30.4 s; docs/study.md).

The key (``ccong.study.run.calibration_key_of``) hashes exactly what the fit depends on, so a reused fit is the
one a new calibration would find. ``ccong study`` keeps fits in its cache folder (:class:`FitFolder`); the
service keeps each day's fit with its inputs (``study_day_inputs.fitted_params``), scoped to the agency, and
deleted with the day.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

#: the mark a day's calibration record carries when its fit was taken, not computed
REUSED = "reused"


@dataclass(frozen=True)
class DayFit:
    """A day's fitted parameters (the bytes of its ``params.json``, ``ccong-params/1``) and its calibration
    record (``params``, ``wall_s``, ``solver_status``, ``iterations``) as the calibration wrote them."""

    params: bytes
    calibration: dict[str, Any]

    @classmethod
    def stored(cls, params: bytes, calibration: dict[str, Any]) -> DayFit:
        """A fit read back from a day's record: its calibration's own record, without the reused mark (a day
        that took it is marked when it takes it)."""
        return cls(params, {k: v for k, v in calibration.items() if k != REUSED})

    def reused_record(self) -> dict[str, Any]:
        """The record of a day that took this fit: the calibration's own, marked reused (its ``wall_s`` is the
        calibration's, spent by the run that made it)."""
        return {**self.calibration, REUSED: True}


class FitFolder:
    """Fits under ``root`` (``ccong study``'s cache), one folder per calibration key; written to a temporary
    name and renamed, so a reader never sees half a fit."""

    def __init__(self, root: Path) -> None:
        self.root = root

    def get(self, key: str) -> DayFit | None:
        folder = self.root / key
        try:
            return DayFit((folder / "params.json").read_bytes(),
                          json.loads((folder / "calibration.json").read_text()))
        except (OSError, ValueError):
            return None

    def put(self, key: str, fit: DayFit) -> None:
        final = self.root / key
        if final.exists():
            return
        tmp = self.root / f".{key}.tmp-{os.getpid()}"
        tmp.mkdir(parents=True, exist_ok=True)
        (tmp / "params.json").write_bytes(fit.params)
        (tmp / "calibration.json").write_text(json.dumps(fit.calibration, default=float))
        try:
            tmp.rename(final)
        except OSError:  # another process put the same fit meanwhile
            shutil.rmtree(tmp, ignore_errors=True)
