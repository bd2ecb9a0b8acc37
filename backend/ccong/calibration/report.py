"""The fit report of an observed day and its parameters, with the fit's stability: what ``ccong simulate
--observed`` prints and the service shows for an uploaded day (``ccong.calibration.fit.fit_report``)."""

from __future__ import annotations

from typing import Any

from ccong.calibration import observed_model
from ccong.calibration.stability import STABILITY_PERTURBATION, stability
from ccong.io.errors import DataFormatError
from ccong.io.observed import ObservedFields
from ccong.io.params import CalibratedParams
from ccong.model.simulate import Trajectory


def fit_report(obs: ObservedFields, cp: CalibratedParams, params_source: str = "parameter file",
               stability_perturbation: float | None = STABILITY_PERTURBATION) -> tuple[dict[str, Any], Trajectory]:
    """:func:`ccong.calibration.observed_model.fit_report` (the errors, per segment too, and the exact-plant
    trajectory) with the fit's ``stability`` (:func:`ccong.calibration.stability.stability` at
    ``stability_perturbation``; None: not checked). Errors in the parameters name ``params_source``."""
    report, traj = observed_model.fit_report(obs, cp, params_source)
    if stability_perturbation:
        try:
            report["stability"] = stability(obs, cp, stability_perturbation)
        except DataFormatError as e:
            raise DataFormatError(params_source, e.problem, e.fix, e.row, e.column) from e
    return report, traj
