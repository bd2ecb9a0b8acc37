"""The calibration ensemble and controllable congestion as a range (issue 29): K fits of one day from
different bound sets and starts, the members kept (error goals met in sample, stability passed), the MPC on
every kept member, the range of their CC and what drives its spread."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from ccong_testkit.observed import truncated_i24

from ccong.analysis.ensemble_run import critical_r, spread_drivers
from ccong.calibration.ensemble import ERROR_GOALS, load_ensemble, meets_goals, member_specs, random_start
from ccong.calibration.fit import CalibrationOptions, calibrate
from ccong.calibration.options import PARAM_NAMES, CalibrationBounds
from ccong.cli import main
from ccong.io.observed import ObservedFields, save_observed
from ccong.io.params import CalibratedParams, load_params

from .conftest import synthetic_day, true_params


def test_member_0_is_the_default_calibration_and_the_others_differ_in_bounds_or_start() -> None:
    specs = member_specs(12)
    b = CalibrationBounds()
    assert (specs[0].tau_min_s, specs[0].kappa_min, specs[0].start) == (b.tau_s[0], b.kappa_veh_km_lane[0], "data")
    keys = [(s.tau_min_s, s.kappa_min, s.start, s.seed) for s in specs]
    assert len(set(keys)) == 12 and [s.index for s in specs] == list(range(12))
    assert {(s.tau_min_s, s.kappa_min) for s in specs[:8]} >= {(15, 5), (20, 10), (20, 20), (12, 10), (10, 10)}
    assert all(s.start == "random" for s in specs[8:])
    # a random start is reproducible and within the member's bounds
    opt = specs[9].options(CalibrationOptions(), 4)
    assert opt.start_segments == specs[9].options(CalibrationOptions(), 4).start_segments
    assert opt.start_segments is not None and len(opt.start_segments) == 4
    for seg in opt.start_segments:
        for name in PARAM_NAMES:
            lo, hi = getattr(opt.bounds, name)
            assert lo <= getattr(seg, name) <= hi
    assert random_start(b, 1, 2) != random_start(b, 2, 2)
    with pytest.raises(ValueError, match="at least 1"):
        member_specs(0)


def test_the_error_goals_are_the_issue_s() -> None:
    assert ERROR_GOALS == {"tts_error": 0.023, "mape_speed": 0.20, "mape_density": 0.18}
    assert meets_goals({"tts_error": 0.023, "mape_speed": 0.2, "mape_density": 0.18})
    assert not meets_goals({"tts_error": 0.0231, "mape_speed": 0.1, "mape_density": 0.1})
    assert not meets_goals({"tts_error": 0.01, "mape_speed": 0.1})  # a missing error is not a met goal


@pytest.fixture(scope="module")
def short_day(tmp_path_factory: pytest.TempPathFactory) -> tuple[ObservedFields, Path]:
    obs, _ = synthetic_day(steps=80)
    return obs, save_observed(obs, tmp_path_factory.mktemp("ensemble") / "day")


def test_calibrate_ensemble_writes_every_member_and_keeps_those_that_meet_the_goals_and_are_stable(
        short_day: tuple[ObservedFields, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    obs, day = short_day
    out = tmp_path / "ens"
    assert main(["calibrate", str(day), "--ensemble", "3", "--workers", "2", "--out", str(out), "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    doc, kept = load_ensemble(out)
    assert printed["kept"] == doc["kept"] and doc["members_tried"] == 3 and doc["workers"] == 2 and doc["complete"]
    for row in doc["members"]:
        assert row["kept"] == (meets_goals(row) and row["stability"]["stable"])
        assert {"holdout_tts_error", "holdout_mape_speed", "holdout_mape_density"} <= row.keys()
        assert row["stability"]["tried"] == 6 * obs.n_segments * 2 + 4
        assert load_params(out / row["params_file"]).fit["stability"]["stable"] == row["stable"]  # type: ignore[index]
    assert sorted(kept) == doc["kept"] == [0, 1, 2]  # the synthetic day is the model's: every member fits it
    # member 0 is `ccong calibrate` with the defaults: the same fit
    plain = calibrate(obs, CalibrationOptions())
    for a, b in zip(kept[0].segment_list(obs.n_segments), plain.params.segment_list(obs.n_segments), strict=True):
        for name in PARAM_NAMES:
            assert getattr(a, name) == pytest.approx(getattr(b, name), rel=1e-6)


def test_members_that_miss_the_goals_are_not_kept_and_no_range_is_given(
        short_day: tuple[ObservedFields, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _, day = short_day
    out = tmp_path / "ens"
    # the day's true v_free is 105 km/h: held at 135-140, no member fits its speeds
    assert main(["calibrate", str(day), "--ensemble", "2", "--holdout", "0", "--out", str(out),
                 "--bound", "v_free_kmh=135:140"]) == 0
    text = capsys.readouterr().out
    assert "0 of 2 members kept" in text and "not kept (error goals" in text
    doc, kept = load_ensemble(out)
    assert kept == {} and not any(m["meets_goals"] for m in doc["members"])
    assert main(["run", "--observed", str(day), "--params-ensemble", str(out), "--json", "--quiet"]) == 2
    assert "kept no member" in capsys.readouterr().err


def test_run_on_an_ensemble_gives_each_kept_member_s_cc_as_a_single_run_does(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    fields, _ = truncated_i24(tmp_path / "day", steps=60, start=100)
    out = tmp_path / "ens"
    assert main(["calibrate", str(fields), "--ensemble", "3", "--holdout", "0", "--workers", "2", "--out", str(out),
                 "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["kept"], doc["members"]
    assert main(["run", "--observed", str(fields), "--params-ensemble", str(out), "--workers", "2", "--json",
                 "--quiet"]) == 0
    result = json.loads(capsys.readouterr().out)
    cc = result["controllable_congestion_range"]
    members = cc["members"]
    assert [m["member"] for m in members] == doc["kept"]
    values = [m["controllable_congestion"] for m in members]
    assert cc["min"] == min(values) and cc["max"] == max(values) and cc["median"] == pytest.approx(np.median(values))
    assert cc["width"] == pytest.approx(cc["max"] - cc["min"]) and 0 < cc["min"] <= cc["median"] <= cc["max"]
    assert all(m["tts_error"] <= ERROR_GOALS["tts_error"] and m["stability_diverged"] == 0 for m in members)
    # the member with the lowest CC, run alone as `ccong run --observed --params member-NN.json`
    low = min(members, key=lambda m: m["controllable_congestion"])
    assert main(["run", "--observed", str(fields), "--params", str(out / f"member-{low['member']:02d}.json"),
                 "--json", "--quiet"]) == 0
    single = json.loads(capsys.readouterr().out)
    assert single["controllable_congestion"] == pytest.approx(low["controllable_congestion"], abs=1e-9)
    assert single["uncontrolled_tts_veh_h"] == pytest.approx(low["uncontrolled_tts_veh_h"])
    assert result["spread_drivers"]["members"] == len(members)


def test_run_ensemble_calibrates_and_runs_in_one_command(
        short_day: tuple[ObservedFields, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _, day = short_day
    assert main(["run", "--observed", str(day), "--ensemble", "2", "--json", "--quiet", "--np", "20",
                 "--out", str(tmp_path / "run")]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["ensemble"]["members_tried"] == 2 and len(result["members"]) == 2
    assert [m["member"] for m in result["controllable_congestion_range"]["members"]] == result["ensemble"]["kept"]
    assert (tmp_path / "run" / "ensemble" / "ensemble.json").exists()
    assert json.loads((tmp_path / "run" / "ensemble-result.json").read_text())["ensemble"] == result["ensemble"]
    assert main(["run", "--observed", str(day), "--ensemble", "2", "--params", "p.json"]) == 2
    assert "one of --params" in capsys.readouterr().err


def test_spread_drivers_name_the_parameter_the_range_follows() -> None:
    obs, truth = synthetic_day(steps=20)
    base = true_params(obs, truth)
    members, cc = {}, {}
    rng = np.random.default_rng(0)
    for m, rho_cr in enumerate([24.0, 27.0, 30.0, 33.0, 36.0, 39.0]):
        segs = [s.model_copy(update={"rho_cr_veh_km_lane": rho_cr if i == 2 else s.rho_cr_veh_km_lane,
                                     "alpha": float(rng.uniform(1.5, 2.0))})
                for i, s in enumerate(base.segment_list(obs.n_segments))]
        members[m] = CalibratedParams.model_validate({**base.model_dump(), "segments": segs})
        cc[m] = 0.40 + 0.01 * (rho_cr - 30.0)  # one CC point per veh/km/lane of segment 2's critical density
    report = spread_drivers(members, cc, obs.n_segments)
    top = report["top"][0]
    assert (top["segment"], top["parameter"]) == (2, "rho_cr_veh_km_lane") and top["r"] == pytest.approx(1.0)
    assert top["cc_points_across_range"] == pytest.approx(15.0) and top["significant"] is True
    assert report["by_parameter"]["rho_cr_veh_km_lane"]["segment"] == 2
    assert report["critical_r"] == pytest.approx(critical_r(6)) and 0.8 < report["critical_r"] < 0.82
    # parameters equal in every member cannot explain a spread: not listed
    assert all(d["parameter"] in ("rho_cr_veh_km_lane", "alpha") for d in report["top"])
    assert spread_drivers({0: base, 1: base}, {0: 0.1, 1: 0.2}, obs.n_segments)["top"] == []


def test_each_member_is_handed_over_as_it_finishes(short_day: tuple[ObservedFields, Path]) -> None:
    from ccong.calibration.ensemble import calibrate_ensemble

    obs, _ = short_day
    partial: list[dict[str, object]] = []
    doc = calibrate_ensemble(obs, 2, holdout=0, on_member=partial.append)
    # the first member's document (what the CLI saves), then the whole ensemble as the answer
    assert [(p["members_tried"], p["complete"]) for p in partial] == [(1, False)]
    assert doc["complete"] is True and doc["members_tried"] == 2
