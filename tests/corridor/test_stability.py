"""The stability check of a fit (issue 29): each fitted parameter of each segment and each ramp series moved
by -+2 %, the exact model re-run, the divergences counted by the rule `ccong simulate --observed` refuses."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ccong.calibration.fit import CalibrationOptions, calibrate, fit_report, simulate_observed
from ccong.calibration.options import PARAM_NAMES
from ccong.calibration.stability import OFF_RAMP, ON_RAMP, stability
from ccong.io.errors import DataFormatError
from ccong.io.observed import ObservedFields
from ccong.io.params import CalibratedParams

from .conftest import edge_fit, true_params


def _moved(cp: CalibratedParams, n: int, change: dict[str, object], rel: float) -> CalibratedParams:
    """The parameter file with one change applied, as a person would edit it."""
    factor = 1 + rel if change["sign"] == "+" else 1 - rel
    name, i = str(change["parameter"]), int(change["segment"])  # type: ignore[call-overload]
    if name in PARAM_NAMES:
        segs = [s.model_copy(update={name: getattr(s, name) * factor}) if j == i else s
                for j, s in enumerate(cp.segment_list(n))]
        return cp.model_copy(update={"segments": segs})
    if name == ON_RAMP:
        ramps = [r.model_copy(update={"inflow_veh_h": [x * factor for x in r.inflow_veh_h]})  # type: ignore[union-attr]
                 if r.segment == i else r for r in cp.on_ramps]
        return cp.model_copy(update={"on_ramps": ramps})
    assert name == OFF_RAMP
    offs = [o.model_copy(update={"split_ratio": [x * factor for x in o.split_ratio]})  # type: ignore[union-attr]
            if o.segment == i else o for o in cp.off_ramps]
    return cp.model_copy(update={"off_ramps": offs})


def _diverges(obs: ObservedFields, cp: CalibratedParams) -> bool:
    try:
        simulate_observed(obs, cp)
    except DataFormatError as e:
        assert "the model diverges" in e.problem
        return True
    return False


def test_the_true_parameters_of_the_synthetic_day_are_stable(
        synthetic: tuple[ObservedFields, dict[str, np.ndarray]]) -> None:
    obs, truth = synthetic
    report = stability(obs, true_params(obs, truth))
    # 6 parameters x 5 segments x 2 signs, and the on-ramp and the off-ramp series x 2 signs
    assert report["tried"] == 6 * obs.n_segments * 2 + 2 + 2
    assert report["stable"] is True and report["diverged"] == 0 and report["diverging"] == []
    assert report["perturbation"] == 0.02
    # nothing diverged: the worst is the change that moved the TTS most, and it did move it
    assert report["worst"]["parameter"] in (*PARAM_NAMES, ON_RAMP, OFF_RAMP) and report["worst"]["tts_change"] != 0


def test_a_fit_on_a_stability_edge_is_caught_and_every_count_is_what_simulate_refuses(
        synthetic: tuple[ObservedFields, dict[str, np.ndarray]]) -> None:
    obs, truth = synthetic
    edge = edge_fit(obs, truth)
    assert not _diverges(obs, edge)  # the fit itself runs: its errors could be reported
    report = stability(obs, edge)
    assert report["stable"] is False and 0 < report["diverged"] < report["tried"]
    assert sum(report["diverged_by_parameter"].values()) == report["diverged"] == len(report["diverging"])
    # each of the 64 changes, applied to the parameter file and run as `ccong simulate --observed` runs it
    n = obs.n_segments
    changes = [{"segment": i, "parameter": name, "sign": sign} for name in PARAM_NAMES for i in range(n)
               for sign in "-+"]
    changes += [{"segment": 1, "parameter": ON_RAMP, "sign": s} for s in "-+"]
    changes += [{"segment": 3, "parameter": OFF_RAMP, "sign": s} for s in "-+"]
    refused = [c for c in changes if _diverges(obs, _moved(edge, n, c, 0.02))]
    assert sorted(map(str, refused)) == sorted(map(str, report["diverging"]))
    worst = report["worst"]
    assert {k: worst[k] for k in ("segment", "parameter", "sign")} in report["diverging"]
    assert worst["step"] > 0 and 0 <= worst["at_segment"] < n


def test_the_fit_report_and_the_calibration_carry_the_stability(
        synthetic: tuple[ObservedFields, dict[str, np.ndarray]]) -> None:
    obs, truth = synthetic
    report, _ = fit_report(obs, edge_fit(obs, truth))
    assert report["stability"]["stable"] is False
    assert "stability" not in fit_report(obs, true_params(obs, truth), stability_perturbation=None)[0]
    res = calibrate(obs, CalibrationOptions())
    assert res.params.fit is not None and res.params.fit["stability"]["stable"] is True
    assert res.summary()["stability"] == res.params.fit["stability"]


def test_calibrate_cli_prints_the_stability(tmp_path: Path, synthetic: tuple[ObservedFields, dict[str, np.ndarray]],
                                            capsys: pytest.CaptureFixture[str]) -> None:
    from ccong.io.observed import save_observed

    from .test_calibration import ccong

    obs, _ = synthetic
    day = save_observed(obs, tmp_path / "day")
    assert ccong(["calibrate", str(day), "--out", str(tmp_path / "p.json"), "--holdout", "0",
                  "--stability-perturbation", "0.05"]) == 0
    assert "stable: none of 64 changes of +-5 % diverges" in capsys.readouterr().out
    fit = json.loads((tmp_path / "p.json").read_text())["fit"]
    assert fit["stability"]["perturbation"] == 0.05 and fit["stability"]["tried"] == 64


def test_the_shipped_i24_fit_survives_every_perturbation() -> None:
    """Issue 29: with METANET's speed floor the shipped fit of 11/30 (before it, 91 of the 168 segment-parameter
    changes diverged the model) survives all 178 changes, segment parameters and ramp series."""
    from ccong.io.observed import load_observed
    from ccong.io.params import load_params

    from .conftest import EXAMPLES, I24

    report = stability(load_observed(I24), load_params(EXAMPLES / "i24-2022-11-30-params.json"))
    assert report["tried"] == 14 * 6 * 2 + (3 + 2) * 2
    assert report["stable"] is True and report["diverged"] == 0, report["worst"]
