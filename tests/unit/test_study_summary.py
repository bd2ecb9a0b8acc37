"""The study's figures from its day table (ccong.study.summary) and its content key (ccong.study.run), on
hand-made days: the paper's numbers where it gives them."""

from __future__ import annotations

from datetime import date
from typing import Any

import numpy as np
import pytest

from ccong.analysis.options import AnalysisOptions
from ccong.io.observed import ObservedFields
from ccong.study.days import StudyDay
from ccong.study.run import DayOutcome, StudyOptions, content_key
from ccong.study.summary import ReportingPeriod, day_row, study_summary, the_pair, weighted_mean_cc

#: the paper's I-24 table: date, TTS error, uncontrolled and controlled TTS, CC, TT reduced per vehicle; and the
#: delay per vehicle of the two days it names (the others made up, in the range it reports)
PAPER = [
    ("2022-11-21", 0.006, 526, 375, 0.60, 2.3, 3.8), ("2022-11-22", 0.092, 475, 307, 0.64, 2.6, 4.1),
    ("2022-11-23", 0.104, 343, 264, 0.59, 1.1, 1.9), ("2022-11-24", 0.065, 80, 80, 0.0, 0.0, 0.05),
    ("2022-11-25", 0.003, 130, 130, 0.0, 0.0, 0.08), ("2022-11-28", 0.024, 614, 512, 0.31, 1.5, 4.71),
    ("2022-11-29", 0.016, 566, 393, 0.48, 3.2, 6.6), ("2022-11-30", 0.023, 551, 383, 0.50, 3.2, 6.4),
    ("2022-12-01", 0.120, 611, 562, 0.13, 0.9, 6.9), ("2022-12-02", 0.013, 609, 348, 0.80, 3.7, 4.66),
]


def _day(label: str, synthetic: bool = False) -> StudyDay:
    obs = ObservedFields(np.ones((3, 3)), np.ones((3, 3)), np.ones((3, 3)), np.ones(3), np.zeros(3, bool),
                         np.zeros(3, bool))
    return StudyDay(date=date.fromisoformat(label), source=f"folder-{label}", observed=obs, synthetic=synthetic)


def _outcome(label: str, tts_error: float, tts_uc: float, tts_c: float, cc: float, saved: float,
             delay: float, bar: float = 0.05) -> DayOutcome:
    congested = delay >= 0.1
    summary: dict[str, Any] = {
        "uncontrolled_tts_veh_h": tts_uc, "controlled_tts_veh_h": tts_c, "freeflow_tts_veh_h": tts_uc * 0.5,
        "uncontrolled_delay_veh_h": tts_uc * 0.5, "controlled_delay_veh_h": tts_uc * 0.5 - (tts_uc - tts_c),
        "delay_per_vehicle_min": delay, "controllable_congestion": cc, "tt_reduced_per_vehicle_min": saved,
        "vehicles": 7000.0, "congested": congested, "windows": 72 if congested else 0, "windows_failed": 0,
        "reason": None if congested else "uncongested", "measures": {"co2": {"uncontrolled": 9000.0,
                                                                              "controlled": 9000.0 - 10 * cc}}}
    record = {"calibration": {"params": "calibrated"}, "summary": summary,
              "fit": {"tts_error": tts_error, "mape_speed": 0.2, "mape_density": 0.3, "poor": tts_error > bar}}
    return DayOutcome(day=_day(label), key=label, status="done", record=record)


def test_the_paper_table_gives_the_paper_weighted_mean_and_its_pair() -> None:
    study = study_summary([_outcome(*row) for row in PAPER])
    rows = {r["date"]: r for r in study["days"]}
    # the paper: "The average controllable congestion weighted by uncontrolled TTS across all days excluding
    # holidays is 49.5 %" (from the table's rounded CCs: 49.6 %)
    assert study["weighted_mean_cc"] == pytest.approx(0.495, abs=0.002)
    assert study["congested_days"] == 8
    assert rows["2022-11-25"]["flags"] == ["uncongested"] and rows["2022-11-25"]["controllable_congestion"] == 0.0
    # the paper's fits above 5 % (9-12 % on three days, 6.5 % on a holiday) are flagged, not dropped
    assert [d for d, r in rows.items() if "poor-fit" in r["flags"]] == ["2022-11-22", "2022-11-23", "2022-11-24",
                                                                          "2022-12-01"]
    assert study["pair"]["dates"] == ["2022-11-28", "2022-12-02"] and study["pair"]["within_tolerance"]
    assert study["yearly"]["controllable_co2_t"]["mean"] > 0


def test_the_pair_rule() -> None:
    rows = [day_row(_outcome(*r)) for r in [
        ("2022-01-03", 0.01, 500, 400, 0.20, 1.0, 4.0), ("2022-01-04", 0.01, 500, 300, 0.60, 1.0, 4.2),
        ("2022-01-05", 0.01, 500, 450, 0.10, 1.0, 9.0), ("2022-01-06", 0.01, 500, 200, 0.90, 1.0, 2.0)]]
    # within 10 %: only 4.0 and 4.2 (the 0.10 / 0.90 pair is further apart in CC, but not similar in delay)
    assert the_pair(rows)["dates"] == ["2022-01-03", "2022-01-04"]
    # none within 1 %: the closest delays, marked
    loose = the_pair(rows, tolerance=0.01)
    assert loose["dates"] == ["2022-01-03", "2022-01-04"] and not loose["within_tolerance"]
    assert the_pair(rows[:1]) is None


def test_failed_and_synthetic_days_are_marked_and_kept_out_of_the_means() -> None:
    good = _outcome("2022-01-03", 0.01, 500, 400, 0.4, 1.0, 4.0)
    failed = DayOutcome(day=_day("2022-01-04", synthetic=True), key="x", status="failed", error="boom")
    study = study_summary([good, failed], ReportingPeriod(days_per_year=100, value_of_time_usd_per_veh_h=20.0))
    ok, bad = study["days"]
    assert bad["flags"] == ["synthetic", "failed"] and bad["error"] == "boom" and study["failed_days"] == 1
    assert study["weighted_mean_cc"] == pytest.approx(0.4) and study["correlation_delay_cc"] is None
    assert study["yearly"]["controllable_delay_veh_h"]["mean"] == pytest.approx(100 * 100.0)
    assert study["yearly"]["controllable_delay_usd"]["mean"] == pytest.approx(20 * 100 * 100.0)
    assert weighted_mean_cc([]) is None


def test_the_content_key_follows_the_data_and_the_options_not_the_date() -> None:
    a, b = _day("2022-01-03"), _day("2022-01-04")
    opts = StudyOptions()
    assert content_key(a, opts) == content_key(b, opts)
    assert content_key(a, StudyOptions(analysis=AnalysisOptions(np=20))) != content_key(a, opts)
    b.observed.speed_kmh = b.observed.speed_kmh * 1.01
    assert content_key(b, opts) != content_key(a, opts)


def test_study_options_come_back_from_what_a_day_job_stores() -> None:
    import json

    from ccong.analysis.options import AnalysisOptions
    from ccong.calibration.options import CalibrationBounds, CalibrationOptions
    from ccong.study.run import StudyOptions

    for options in (StudyOptions(), StudyOptions(analysis=AnalysisOptions(np=12, nc=4), ramp_capacity_veh_h=1500.0,
                                                 calibration=CalibrationOptions(bounds=CalibrationBounds(
                                                     tau_s=(12.0, 60.0))), fit_tts_error_bar=0.03, ensemble=3)):
        stored = json.loads(json.dumps(options.as_dict()))  # as the service stores it (a JSON column)
        back = StudyOptions.from_dict(stored)
        assert back == options and json.loads(json.dumps(back.as_dict())) == stored
