"""`ccong study` end to end on short days: 11/30 (real, cut to 40 steps) and four synthetic days made by its
calibrated model (tests/ccong_testkit/study_days.py), one of them without congestion; then the bad input a study
refuses before computing anything."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from ccong_testkit.observed import truncated_i24
from ccong_testkit.study_days import STUDY_DAYS, make_day, real_day

from ccong.cli import main
from ccong.study.days import load_days

STEPS = 40
MPC = ["--np", "20", "--nc", "5"]
EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def _study(capsys: pytest.CaptureFixture[str], days: list[Path], out: Path, cache: Path,
           *extra: str) -> dict[str, Any]:
    code = main(["study", *map(str, days), "--out", str(out), "--cache", str(cache), "--workers", "2", "--json",
                 "--quiet", *MPC, *extra])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    return json.loads(captured.out)  # type: ignore[no-any-return]


def test_a_study_of_real_and_synthetic_days_and_its_resubmission(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    real = real_day(tmp_path / "days", STEPS)
    synthetic = [make_day(s, tmp_path / "days", STEPS) for s in STUDY_DAYS]
    out, cache = tmp_path / "out", tmp_path / "cache"
    # first without the last synthetic day, then re-submitted with it: only that day is computed
    first = _study(capsys, [real, *synthetic[:-1]], out, cache)
    assert [r["reused"] for r in first["days"]] == [False] * 4
    study = _study(capsys, [real, *synthetic], out, cache)
    rows = {r["date"]: r for r in study["days"]}
    assert [r["reused"] for r in study["days"]] == [True, True, True, True, False]
    for old in first["days"]:  # the reused days' rows are the rows computed before
        assert {k: v for k, v in rows[old["date"]].items() if k not in ("reused", "wall_s")} == \
            {k: v for k, v in old.items() if k not in ("reused", "wall_s")}

    # synthetic days are labelled everywhere: folder, metadata, flags, report
    assert len(rows) == 5 and study["synthetic_days"] == 4
    for spec in STUDY_DAYS:
        row = rows[spec.date]
        assert row["synthetic"] and "synthetic" in row["flags"] and "synthetic" in Path(row["source"]).name
        assert json.loads((Path(row["source"]) / "meta.json").read_text())["synthetic"] is True
    assert not rows["2022-11-30"]["synthetic"] and "synthetic" not in rows["2022-11-30"]["flags"]

    # the quiet day: CC 0, the reason, no MPC
    quiet = rows[STUDY_DAYS[-1].date]
    assert quiet["controllable_congestion"] == 0.0 and not quiet["congested"] and "uncongested" in quiet["flags"]
    assert quiet["windows"] == 0 and "no delay to remove" in quiet["reason"]
    assert quiet["delay_per_vehicle_min"] < 0.1

    # the weighted mean, the correlation and the pair from the table's own numbers
    busy = [r for r in study["days"] if r["congested"]]
    assert len(busy) == 4 == study["congested_days"]
    tts = np.array([r["uncontrolled_tts_veh_h"] for r in busy])
    cc = np.array([r["controllable_congestion"] for r in busy])
    delay = np.array([r["delay_per_vehicle_min"] for r in busy])
    assert study["weighted_mean_cc"] == pytest.approx(float((cc * tts).sum() / tts.sum()))
    assert study["correlation_delay_cc"] == pytest.approx(float(np.corrcoef(delay, cc)[0, 1]))
    pair = study["pair"]
    assert pair is not None and len(set(pair["dates"])) == 2 and set(pair["dates"]) <= {r["date"] for r in busy}
    assert pair["cc_gap"] == pytest.approx(abs(pair["controllable_congestion"][0] - pair["controllable_congestion"][1]))
    y = study["yearly"]
    assert "extrapolation" in y["label"] and y["days_per_year"] == 260 and "USDOT" in y["value_of_time_source"]
    removed = [r["uncontrolled_delay_veh_h"] - r["controlled_delay_veh_h"] if r["congested"] else 0.0
               for r in study["days"]]
    assert y["controllable_delay_veh_h"]["mean"] == pytest.approx(260 * np.mean(removed))
    assert y["controllable_delay_usd"]["mean"] == pytest.approx(260 * 14.10 * np.mean(removed))

    # the files: CSV and JSON of the table, one offline HTML report with the chart and the pair
    with open(out / "study.csv") as f:
        table = list(csv.DictReader(f))
    assert [t["date"] for t in table] == sorted(rows) and "controllable_congestion (fraction)" in table[0]
    saved = json.loads((out / "study.json").read_text())
    assert saved["days"] == study["days"] and saved["fit_tts_error_bar"] == 0.05
    page = (out / "report.html").read_text()
    assert "<script src=" not in page and "plotly.js v" in page  # plotly.js inside the page: opens offline
    assert "4 of 5 days are synthetic" in page and "extrapolation" in page and pair["dates"][0] in page
    assert page.count("without control") >= 2  # both days of the pair: observed | without | with control
    assert not list(tmp_path.glob(".out.*"))

    # 11/30's row equals `ccong run --observed` with the same parameters, to the printed digit
    day = out / "days" / "2022-11-30"
    assert main(["run", "--observed", str(real), "--params", str(day / "params.json"), "--json", "--quiet",
                 *MPC]) == 0
    alone = json.loads(capsys.readouterr().out)
    row = rows["2022-11-30"]
    for key, digits in (("uncontrolled_tts_veh_h", 1), ("controlled_tts_veh_h", 1), ("delay_per_vehicle_min", 2),
                        ("tt_reduced_per_vehicle_min", 2)):
        assert f"{row[key]:.{digits}f}" == f"{alone[key]:.{digits}f}", key
    assert f"{100 * row['controllable_congestion']:.1f}" == f"{100 * alone['controllable_congestion']:.1f}"
    assert row["controllable_congestion"] > 0 and "uncongested" not in row["flags"]


def test_a_days_fit_is_kept_and_taken_by_the_next_study_of_the_same_day(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A calibrated day's fit is kept in the study cache under its calibration key (fields, calibration options,
    code): the screen, then --refine's full MPC of the same day take it instead of calibrating again, and the
    refined day's figures are those of a study that calibrates afresh."""
    real = real_day(tmp_path / "days", STEPS)
    cache = tmp_path / "cache"
    _study(capsys, [real], tmp_path / "screen", cache, "--screen")
    made = json.loads((tmp_path / "screen" / "days" / "2022-11-30" / "day.json").read_text())["calibration"]
    assert made["params"] == "calibrated" and "reused" not in made and made["iterations"] > 0
    assert len(list((cache / "fits").iterdir())) == 1

    refined = _study(capsys, [real], tmp_path / "refined", cache, "--screen", "--refine", "top:1")
    (row,) = refined["days"]
    assert row["refined"] and row["fidelity"] == "full" and row["params"] == "calibrated"
    folder = tmp_path / "refined" / "days" / "2022-11-30"
    taken = json.loads((folder / "day.json").read_text())["calibration"]
    assert taken == {**made, "reused": True}  # the screen's calibration, not a new one
    assert (folder / "params.json").read_bytes() == (tmp_path / "screen" / "days" / "2022-11-30" /
                                                       "params.json").read_bytes()
    assert len(list((cache / "fits").iterdir())) == 1

    # a full study that calibrates the day again (a new cache) finds the same parameters and figures
    anew = _study(capsys, [real], tmp_path / "anew", tmp_path / "cache-anew")
    (fresh,) = anew["days"]
    assert not fresh["reused"]
    skip = ("reused", "wall_s", "refined", "screen_controllable_congestion")
    assert {k: v for k, v in fresh.items() if k not in skip} == {k: v for k, v in row.items() if k not in skip}
    params = [json.loads((tmp_path / out / "days" / "2022-11-30" / "params.json").read_text())
              for out in ("refined", "anew")]
    fitted = [{k: v for k, v in p.items() if k != "fit"} for p in params]  # "fit" holds the calibration's wall_s
    assert fitted[0] == fitted[1]


def test_a_failed_day_does_not_fail_the_study_and_is_tried_again(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    fields, params = truncated_i24(tmp_path / "src", steps=STEPS)
    good = tmp_path / "2022-11-30"
    shutil.copytree(fields, good)
    shutil.copyfile(params, good / "params.json")  # given parameters: used instead of calibrating
    bad = tmp_path / "2022-12-01"
    shutil.copytree(fields, bad)
    p = json.loads(params.read_text())
    p["segments"] = p["segments"][:3]  # 3 segments for 14 modelled cells
    (bad / "params.json").write_text(json.dumps(p))
    study = _study(capsys, [good, bad], tmp_path / "out", tmp_path / "cache")
    ok, failed = study["days"]
    assert ok["params"] == "given" and ok["error"] is None and ok["controllable_congestion"] is not None
    assert "failed" in failed["flags"] and "params.json" in failed["error"] and "segments" in failed["error"]
    assert (tmp_path / "out" / "days" / "2022-12-01" / "error.txt").exists()
    again = _study(capsys, [good, bad], tmp_path / "out", tmp_path / "cache")
    assert [r["reused"] for r in again["days"]] == [True, False]  # a failure is not cached


# ---- bad input: a clear error naming the day and the field, nothing written ----


def _refused(capsys: pytest.CaptureFixture[str], tmp_path: Path, days: list[Path | str], *words: str) -> str:
    out = tmp_path / "out"
    assert main(["study", *map(str, days), "--out", str(out), "--cache", str(tmp_path / "cache"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and "Fix:" in err, err
    for w in words:
        assert w in err, (w, err)
    assert not out.exists() and not (tmp_path / "cache").exists()
    return err


@pytest.fixture()
def short_day(tmp_path: Path) -> Path:
    fields, _ = truncated_i24(tmp_path / "src", steps=10)
    day = tmp_path / "i24-2022-11-30"
    shutil.copytree(fields, day)
    return day


def test_a_day_of_another_corridor_is_refused(short_day: Path, tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    other = tmp_path / "other-2022-12-01"
    shutil.copytree(short_day, other)
    for name in ("q_hat", "rho_hat", "v_hat"):
        np.save(other / f"{name}.npy", np.load(other / f"{name}.npy")[:, :-1])
    for name in ("lane_mapping", "on_ramp_mapping", "off_ramp_mapping"):
        np.save(other / f"{name}.npy", np.load(other / f"{name}.npy")[:-1])
    _refused(capsys, tmp_path, [short_day, other], "day 2022-12-01", str(other), "cells", "15 cells", "16")
    lanes = np.load(short_day / "lane_mapping.npy")
    shutil.rmtree(other)
    shutil.copytree(short_day, other)
    lanes[5] += 1
    np.save(other / "lane_mapping.npy", lanes)
    _refused(capsys, tmp_path, [short_day, other], "day 2022-12-01", "lane_mapping", "cell 5")
    np.save(other / "lane_mapping.npy", np.load(short_day / "lane_mapping.npy"))
    ramps = np.load(short_day / "on_ramp_mapping.npy")
    ramps[7] = 1 - ramps[7]
    np.save(other / "on_ramp_mapping.npy", ramps)
    _refused(capsys, tmp_path, [short_day, other], "day 2022-12-01", "on_ramp_mapping")


def test_two_days_with_one_date_are_refused(short_day: Path, tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    twin = tmp_path / "copy"
    shutil.copytree(short_day, twin)
    _refused(capsys, tmp_path, [short_day, f"2022-11-30={twin}"], "day 2022-11-30", "date", str(short_day))
    # without a date anywhere the day is refused too, naming the way to give one
    _refused(capsys, tmp_path, [twin], str(twin), "date", "DATE=PATH")


def test_an_empty_day_is_refused(short_day: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    empty = tmp_path / "2022-12-02"
    empty.mkdir()
    _refused(capsys, tmp_path, [short_day, empty], str(empty), "fields", "empty")
    (empty / "meta.json").write_text("{}")
    _refused(capsys, tmp_path, [short_day, empty], str(empty), "no q_hat")


def _stations(tmp_path: Path, rows: list[str]) -> Path:
    path = tmp_path / "stations.txt"
    path.write_text("\n".join(rows) + "\n")
    return path


GRID = ["--meta", str(EXAMPLES / "pems-i24" / "meta.txt"), "--direction", "W", "--from-mile", "58.8",
        "--to-mile", "62.8"]


def test_a_station_file_with_gaps_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rows = (EXAMPLES / "pems-i24" / "stations.txt").read_text().splitlines()
    gap = [r for r in rows if not (r.startswith("11/30/2022 08:15:00,400004,"))]
    _refused(capsys, tmp_path, [_stations(tmp_path, gap), *GRID], "day 2022-11-30", "station 400004 timestamp",
             "08:15")
    blank = [",".join(c if i != 9 else "" for i, c in enumerate(r.split(",")))
             if r.startswith("11/30/2022 08:20:00,400006,") else r for r in rows]
    _refused(capsys, tmp_path, [_stations(tmp_path, blank), *GRID], "day 2022-11-30", "station 400006 total flow",
             "08:20")
    _refused(capsys, tmp_path, [_stations(tmp_path, [])], "stations", "--meta")


def test_a_station_file_of_two_dates_is_two_days(tmp_path: Path) -> None:
    from ccong.study.days import StationGrid

    rows = (EXAMPLES / "pems-i24" / "stations.txt").read_text().splitlines()
    both = rows + [r.replace("11/30/2022", "12/01/2022", 1) for r in rows]
    meta = EXAMPLES / "pems-i24" / "meta.txt"
    grid = StationGrid(meta=(str(meta), meta.read_bytes()), direction="W", from_mile=58.8, to_mile=62.8)
    days = load_days([str(_stations(tmp_path, both))], grid)
    assert [d.label for d in days] == ["2022-11-30", "2022-12-01"] and [d.weekday for d in days] == ["Wed", "Thu"]
    assert days[0].observed.steps == days[1].observed.steps == 360
    np.testing.assert_allclose(days[0].observed.speed_kmh, days[1].observed.speed_kmh)


def test_a_study_with_an_ensemble_gives_each_day_its_range(tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    """--ensemble 2: each day calibrated twice, the MPC on each kept fit, the day's CC with its range over
    them in the table, the CSV, the day's record, the report and the CLI's lines (issue 29)."""
    day = make_day(STUDY_DAYS[0], tmp_path / "days", STEPS)
    out = tmp_path / "out"
    study = _study(capsys, [day], out, tmp_path / "cache", "--ensemble", "2")
    row = study["days"][0]
    assert "failed" not in row["flags"], row["error"]
    record = json.loads(next((out / "days").rglob("day.json")).read_text())
    band = record["summary"]["controllable_congestion_range"]
    assert record["calibration"]["ensemble"] == 2 and len(record["calibration"]["members"]) == 2
    assert [m["member"] for m in band["members"]] == record["calibration"]["kept"]
    assert row["ensemble_kept"] == len(band["members"]) >= 1
    assert row["controllable_congestion_min"] == band["min"] <= row["controllable_congestion"] <= band["max"] == \
        row["controllable_congestion_max"]
    analysed = record["calibration"]["analysed_member"]
    assert {m["member"]: m["controllable_congestion"] for m in band["members"]}[analysed] == \
        row["controllable_congestion"]
    with (out / "study.csv").open() as f:
        csv_row = next(r for r in csv.DictReader(f) if r["date"] == row["date"])
    assert float(csv_row["controllable_congestion_min (fraction)"]) == pytest.approx(band["min"])
    assert f"over {row['ensemble_kept']} fits" in (out / "report.html").read_text()
    code = main(["study", str(day), "--out", str(out), "--cache", str(tmp_path / "cache"), "--quiet", *MPC,
                 "--ensemble", "2"])
    assert code == 0 and f"over {row['ensemble_kept']} fits" in capsys.readouterr().out  # from the cache
    assert main(["study", str(day), "--out", str(out), "--ensemble", "0"]) == 2
    assert "--ensemble 0" in capsys.readouterr().err


def test_a_screened_study_refines_its_top_day_with_the_full_mpc(tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    """--screen --refine top:1 on two short days: both screened, the one with the higher screened CC run again at
    full fidelity; its row is the full MPC's (the same as a full study's, found in the cache under the same key)
    with its screened CC kept beside it (issue 30)."""
    fields, params = truncated_i24(tmp_path / "src", steps=STEPS)
    real = tmp_path / "days" / "2022-11-30"
    shutil.copytree(fields, real)
    synthetic = make_day(STUDY_DAYS[2], tmp_path / "days", STEPS)
    for day in (real, synthetic):  # given parameters: no calibration, so the test is the MPC's
        shutil.copyfile(params, day / "params.json")
    cache = tmp_path / "cache"
    screened = _study(capsys, [real, synthetic], tmp_path / "screen", cache, "--screen")
    assert [r["fidelity"] for r in screened["days"]] == ["screen", "screen"] and screened["refine"] is None
    assert all(r["congested"] and not r["refined"] for r in screened["days"]), screened["days"]
    top = max(screened["days"], key=lambda r: (r["controllable_congestion"], [-ord(c) for c in r["date"]]))

    study = _study(capsys, [real, synthetic], tmp_path / "out", cache, "--screen", "--refine", "top:1")
    rows = {r["date"]: r for r in study["days"]}
    refined = [r for r in study["days"] if r["refined"]]
    assert [r["date"] for r in refined] == [top["date"]]
    row = rows[top["date"]]
    assert row["fidelity"] == "full" and row["screen_controllable_congestion"] == top["controllable_congestion"]
    assert row["controllable_congestion"] is not None and not row["reused"]  # the full MPC ran on it
    other = next(r for r in study["days"] if not r["refined"])
    assert other["fidelity"] == "screen" and other["screen_controllable_congestion"] is None and other["reused"]
    assert other["controllable_congestion"] == next(r for r in screened["days"]
                                                    if r["date"] == other["date"])["controllable_congestion"]
    refine = study["refine"]
    assert refine["rule"] == "top:1" and refine["refined_days"] == 1 and refine["screened_days"] == 2
    assert refine["refined_dates"] == [top["date"]] and refine["screen_error_points"] > 0
    record = json.loads((tmp_path / "out" / "days" / top["date"] / "day.json").read_text())
    assert record["summary"]["fidelity"] == "full"  # the refined day's folder is the full MPC's
    with (tmp_path / "out" / "study.csv").open() as f:
        csv_row = next(r for r in csv.DictReader(f) if r["date"] == top["date"])
    assert csv_row["refined"] == "True" and csv_row["fidelity"] == "full"
    assert float(csv_row["screen_controllable_congestion (fraction)"]) == pytest.approx(top["controllable_congestion"])

    # the refined day is the full study's day: a full study finds it in the cache, with the same figures
    full = _study(capsys, [real, synthetic], tmp_path / "full", cache)
    full_row = next(r for r in full["days"] if r["date"] == top["date"])
    assert full_row["reused"] and full_row["fidelity"] == "full"
    assert full_row["controllable_congestion"] == row["controllable_congestion"]

    # the text lines say which figure is which
    code = main(["study", str(real), str(synthetic), "--out", str(tmp_path / "out"), "--cache", str(cache),
                 "--quiet", *MPC, "--screen", "--refine", "top:1"])
    text = capsys.readouterr().out
    assert code == 0 and "(full; screen" in text and "(screen ± " in text and "refined 1 of 2" in text


@pytest.mark.parametrize(("words", "expected"), [(["--screen", "--refine", "top:0"], "--refine = 'top:0'"),
                                                  (["--screen", "--refine", "best"], "top:N"),
                                                  (["--refine", "top:1"], "add --screen")])
def test_a_bad_refine_rule_is_refused(short_day: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                      words: list[str], expected: str) -> None:
    out = tmp_path / "out"
    assert main(["study", str(short_day), "--out", str(out), "--cache", str(tmp_path / "cache"), "--quiet",
                 *words]) == 2
    err = capsys.readouterr().err
    assert expected in err and "Traceback" not in err, err
    assert not out.exists() and not (tmp_path / "cache").exists()
