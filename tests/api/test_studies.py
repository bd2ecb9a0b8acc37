"""/api/v1/studies on real PostgreSQL and Redis: a study of observed days (11/30, cut short, and synthetic days
made by its calibrated model, tests/ccong_testkit/study_days.py), each day's job run by the job function the
workers run (``run_job``); its table, summary, report and figures; a re-submission that computes only the day
added; a failed day kept and retried alone; cancel and delete; and the bad input refused with nothing stored."""

from __future__ import annotations

import csv
import io
import json
import shutil
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from ccong_testkit.observed import truncated_i24
from ccong_testkit.study_days import STUDY_DAYS, make_day
from fastapi.testclient import TestClient
from sqlalchemy import func, select

from ccong.analysis.options import AnalysisOptions
from ccong.analysis.screen import SCREEN_ERROR_POINTS, screen_horizons
from ccong.api.schemas.corridors import CORRIDOR_FIELDS
from ccong.builtin import synthetic_bottleneck
from ccong.db.models import Analysis, ScenarioRow, Study, StudyDayInput, StudyDayMember
from ccong.db.session import session_scope
from ccong.jobs.runner import run_job
from ccong.settings import Settings
from ccong.study.days import day_from_folder
from ccong.study.report import write_study
from ccong.study.run import StudyOptions, run_study
from ccong.study.summary import study_summary

STEPS = 30
OPTIONS = {"analysis": {"np": 10, "nc": 5}}
EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
LIGHT, MILD, QUIET = STUDY_DAYS[0], STUDY_DAYS[2], STUDY_DAYS[3]


def zipped(folder: Path, name: str | None = None) -> tuple[str, bytes, str]:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for p in sorted(folder.iterdir()):
            z.write(p, p.name)
    return (name or f"{folder.name}.zip", buf.getvalue(), "application/zip")


@pytest.fixture(scope="module")
def days(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """11/30 (real) and three synthetic days, each a folder with the calibrated parameters beside the fields
    (given parameters: the days are not calibrated, which keeps the test short)."""
    root = tmp_path_factory.mktemp("study-days")
    fields, params = truncated_i24(root / "src", steps=STEPS)
    real = root / "i24-westbound-2022-11-30"
    shutil.copytree(fields, real)
    out = {"2022-11-30": real}
    for spec in (LIGHT, MILD, QUIET):
        folder = make_day(spec, root, STEPS)
        out[spec.date] = folder
    for folder in out.values():
        shutil.copyfile(params, folder / "params.json")
    return out


def post(client: TestClient, parts: list[tuple[str, tuple[str, bytes, str]]], **data: str) -> Any:
    return client.post("/api/v1/studies", files=parts, data={"options": json.dumps(OPTIONS), **data})


def run_days(settings: Settings, study: dict[str, Any]) -> None:
    for day in study["days"]:
        if day["status"] == "queued":
            run_job(day["analysis_id"], settings.database_url, 1.0)


def stored(settings: Settings, agency_id: str) -> tuple[int, int, int, int]:
    with session_scope(settings.database_url) as s:
        return tuple(int(s.scalar(select(func.count()).select_from(m).where(m.agency_id == agency_id)) or 0)
                     for m in (Study, Analysis, ScenarioRow, StudyDayInput))  # type: ignore[return-value]


def test_a_study_runs_one_job_per_day_and_reports_as_ccong_study(
    client: TestClient, api_settings: Settings, agency: tuple[str, str], days: dict[str, Path], tmp_path: Path
) -> None:
    chosen = ["2022-11-30", LIGHT.date, QUIET.date]
    r = post(client, [("days", zipped(days[d])) for d in chosen], name="I-24 three days")
    assert r.status_code == 202, r.text
    study = r.json()
    assert r.headers["Location"] == f"/api/v1/studies/{study['id']}"
    assert study["status"] == "queued" and study["table"] is None and study["summary"] is None
    assert [d["date"] for d in study["days"]] == chosen
    assert [d["synthetic"] for d in study["days"]] == [False, True, True] and study["synthetic_days"] == 2
    assert all(d["status"] == "queued" and not d["reused"] for d in study["days"])
    assert study["geometry"]["cells"] == 16 and study["options"]["analysis"]["np"] == 10

    run_days(api_settings, study)
    r = client.get(f"/api/v1/studies/{study['id']}")
    assert r.status_code == 200
    done = r.json()
    assert done["status"] == "succeeded", done
    assert all(d["status"] == "succeeded" and d["progress"]["windows_done"] == d["progress"]["windows_total"]
               for d in done["days"])
    rows = {row["date"]: row for row in done["table"]}
    assert rows[QUIET.date]["controllable_congestion"] == 0.0 and "uncongested" in rows[QUIET.date]["flags"]
    assert "no MPC" in rows[QUIET.date]["reason"]
    assert "synthetic" in rows[LIGHT.date]["flags"] and "synthetic" not in rows["2022-11-30"]["flags"]
    assert rows["2022-11-30"]["params"] == "given" and rows["2022-11-30"]["controllable_congestion"] > 0

    # each day links to its analysis, whose result is the day's row
    for day in done["days"]:
        a = client.get(day["url"]).json()
        assert a["status"] == "succeeded"
        assert a["result"]["controllable_congestion"] == rows[day["date"]]["controllable_congestion"]

    # the same days through `ccong study`'s engine (run_study): the same table, to the digit
    local = [day_from_folder(days[d]) for d in chosen]
    options = StudyOptions(analysis=AnalysisOptions.model_validate({**OPTIONS["analysis"],
                                                                    "max_total_s": api_settings.max_analysis_s}))
    engine = study_summary(run_study(local, options, tmp_path / "cache"))
    for row in engine["days"]:
        for key in ("uncontrolled_tts_veh_h", "controlled_tts_veh_h", "controllable_congestion", "tts_error",
                    "delay_per_vehicle_min", "flags"):
            assert rows[row["date"]][key] == row[key], (row["date"], key)
    assert done["summary"]["weighted_mean_cc"] == engine["weighted_mean_cc"]
    assert done["summary"]["synthetic_days"] == 2 and done["summary"]["yearly"]["synthetic_days"] == 2

    # an ended study is immutable: its ETag answers 304
    tag = r.headers["ETag"]
    assert client.get(f"/api/v1/studies/{study['id']}", headers={"If-None-Match": tag}).status_code == 304
    assert "no-cache" in r.headers["Cache-Control"]  # revalidated: a retried day runs the study again

    html = client.get(f"/api/v1/studies/{study['id']}/report")
    assert html.status_code == 200 and html.headers["content-type"].startswith("text/html")
    assert "2 of 3 days are synthetic" in html.text and "plotly" in html.text.lower()
    csv_text = client.get(f"/api/v1/studies/{study['id']}/report", params={"format": "csv"}).text
    assert csv_text.splitlines()[0].startswith("date,weekday,synthetic") and len(csv_text.splitlines()) == 4
    doc = client.get(f"/api/v1/studies/{study['id']}/report", params={"format": "json"}).json()
    assert [row["date"] for row in doc["days"]] == chosen and doc["options"]["analysis"]["np"] == 10
    bars = client.get(f"/api/v1/studies/{study['id']}/figures/delay-bars")
    assert bars.status_code == 200 and bars.json()["data"]
    # two congested days: the pair is 11/30 and the light day, each as time-space diagrams
    assert sorted(done["summary"]["pair"]["dates"]) == ["2022-11-30", LIGHT.date]
    pair = client.get(f"/api/v1/studies/{study['id']}/figures/pair-1").json()
    assert pair["data"] and "controllable congestion" in pair["layout"]["title"]["text"]

    listed = client.get("/api/v1/studies").json()
    assert listed["total"] == 1 and listed["items"][0]["id"] == study["id"]


def test_a_resubmission_with_one_more_day_computes_that_day_only(
    client: TestClient, api_settings: Settings, agency: tuple[str, str], days: dict[str, Path]
) -> None:
    first = post(client, [("days", zipped(days[d])) for d in ("2022-11-30", QUIET.date)]).json()
    run_days(api_settings, first)
    before = stored(api_settings, agency[0])
    again = post(client, [("days", zipped(days[d])) for d in ("2022-11-30", QUIET.date, MILD.date)])
    assert again.status_code == 202, again.text
    body = again.json()
    assert [d["reused"] for d in body["days"]] == [True, False, True]  # by date: 11/30, 12/07, 12/08
    assert [d["status"] for d in body["days"]] == ["succeeded", "queued", "succeeded"]
    after = stored(api_settings, agency[0])
    assert after[1] - before[1] == 1 and after[3] - before[3] == 1  # one analysis and its inputs, no more
    run_days(api_settings, body)
    assert client.get(f"/api/v1/studies/{body['id']}").json()["status"] == "succeeded"
    # other options are other days
    other = client.post("/api/v1/studies", files=[("days", zipped(days[QUIET.date]))],
                        data={"options": json.dumps({"analysis": {"np": 12, "nc": 6}})}).json()
    assert [d["reused"] for d in other["days"]] == [False]


def test_a_failed_day_does_not_fail_the_study_and_is_retried_alone(
    client: TestClient, api_settings: Settings, days: dict[str, Path], tmp_path: Path
) -> None:
    bad = tmp_path / "2022-12-01"
    shutil.copytree(days["2022-11-30"], bad)
    p = json.loads((bad / "params.json").read_text())
    p["segments"] = p["segments"][:3]  # 3 segments for 14 modelled cells: the day's job fails
    (bad / "params.json").write_text(json.dumps(p))
    study = post(client, [("days", zipped(days[QUIET.date])), ("days", zipped(bad))]).json()
    run_days(api_settings, study)
    ended = client.get(f"/api/v1/studies/{study['id']}")
    body, old_tag = ended.json(), ended.headers["ETag"]
    assert body["status"] == "partial"
    failed = next(d for d in body["days"] if d["date"] == "2022-12-01")
    assert failed["status"] == "failed" and "segments" in failed["error"]
    row = next(r for r in body["table"] if r["date"] == "2022-12-01")
    assert "failed" in row["flags"] and row["error"] == failed["error"]
    assert body["summary"]["failed_days"] == 1
    assert client.get(f"/api/v1/studies/{study['id']}/report").status_code == 200  # a failed day is in the report

    r = client.post(f"/api/v1/studies/{study['id']}/days/2022-12-01/retry")
    assert r.status_code == 202, r.text
    retried = next(d for d in r.json()["days"] if d["date"] == "2022-12-01")
    assert retried["status"] == "queued" and retried["attempts"] == 0 and r.json()["status"] == "running"
    assert client.get(f"/api/v1/studies/{study['id']}", headers={"If-None-Match": old_tag}).status_code == 200
    quiet = next(d for d in r.json()["days"] if d["date"] == QUIET.date)
    assert quiet["status"] == "succeeded"  # the other day is untouched
    ok = client.post(f"/api/v1/studies/{study['id']}/days/{QUIET.date}/retry")
    assert ok.status_code == 409 and ok.json()["errors"][0]["field"] == "date"
    assert client.post(f"/api/v1/studies/{study['id']}/days/2023-01-01/retry").status_code == 404
    # the report waits for the retried day
    assert client.get(f"/api/v1/studies/{study['id']}/report").status_code == 409


def test_the_retry_of_a_failed_day_counts_against_the_agencys_quota(
    client: TestClient, api_settings: Settings, agency: tuple[str, str], days: dict[str, Path], tmp_path: Path
) -> None:
    """A retried day's job is a new job for the agency's cap, as a submitted one is: at the cap the retry answers
    429 with Retry-After and queues nothing; with a place free it is queued and the answer says what is left."""
    from ccong.db.repo import Repo

    bad = tmp_path / "2022-12-01"
    shutil.copytree(days["2022-11-30"], bad)
    p = json.loads((bad / "params.json").read_text())
    p["segments"] = p["segments"][:3]  # the day's job fails
    (bad / "params.json").write_text(json.dumps(p))
    study = post(client, [("days", zipped(bad))]).json()
    run_days(api_settings, study)
    assert client.get(f"/api/v1/studies/{study['id']}").json()["days"][0]["status"] == "failed"
    cap = api_settings.max_active_per_agency
    with session_scope(api_settings.database_url) as s:
        repo = Repo(s, agency[0])
        row = repo.add_scenario("other work", "test", synthetic_bottleneck(5500, steps=30).model_dump(mode="json"),
                                None)
        others = [repo.add_analysis(row.id, OPTIONS["analysis"], f"other {i}", 1).id for i in range(cap)]
    url = f"/api/v1/studies/{study['id']}/days/2022-12-01/retry"
    refused = client.post(url)
    assert refused.status_code == 429 and refused.headers["retry-after"] == str(api_settings.retry_after_s)
    assert refused.json()["errors"][0]["field"] == "analyses" and f"the limit is {cap}" in refused.json()["message"]
    assert client.get(f"/api/v1/studies/{study['id']}").json()["days"][0]["status"] == "failed"  # nothing queued
    assert client.post(f"/api/v1/analyses/{others.pop()}/cancel").status_code == 200
    retried = client.post(url)
    assert retried.status_code == 202, retried.text
    assert retried.json()["days"][0]["status"] == "queued" and retried.headers["ratelimit-remaining"] == "0"
    for analysis_id in others:
        assert client.post(f"/api/v1/analyses/{analysis_id}/cancel").status_code == 200
    assert client.post(f"/api/v1/studies/{study['id']}/cancel").status_code == 200


def test_a_calibrated_days_fit_is_kept_and_taken_by_the_agencys_next_run_of_the_day(
    client: TestClient, other_client: TestClient, api_settings: Settings, days: dict[str, Path], tmp_path: Path
) -> None:
    """A day calibrated by its job keeps its fit with its inputs; the agency's next study of the same day under
    other analysis options takes it instead of calibrating again (the same parameters and scenario), while
    another agency's study of the same day calibrates its own, and finds the same parameters."""
    day = tmp_path / "2022-11-30"
    shutil.copytree(days["2022-11-30"], day)
    (day / "params.json").unlink()  # calibrated by the job
    first = post(client, [("days", zipped(day))]).json()
    run_days(api_settings, first)
    second = client.post("/api/v1/studies", files=[("days", zipped(day))],
                         data={"options": json.dumps({"analysis": {"np": 12, "nc": 6}})}).json()
    assert not second["days"][0]["reused"]  # other analysis options: a new job
    run_days(api_settings, second)
    other = post(other_client, [("days", zipped(day))]).json()
    run_days(api_settings, other)
    stored_rows = []
    with session_scope(api_settings.database_url) as s:
        for study in (first, second, other):
            assert client_status(study, client if study is not other else other_client) == "succeeded"
            stored_rows.append(s.execute(
                select(StudyDayInput.record, StudyDayInput.fitted_params, StudyDayInput.calibration_key,
                       ScenarioRow.body)
                .join(Analysis, Analysis.id == StudyDayInput.analysis_id)
                .join(ScenarioRow, ScenarioRow.id == Analysis.scenario_id)
                .where(StudyDayInput.analysis_id == study["days"][0]["analysis_id"])).one())
    made, taken, own = stored_rows
    assert made.record["calibration"]["params"] == "calibrated" and "reused" not in made.record["calibration"]
    assert taken.record["calibration"] == {**made.record["calibration"], "reused": True}
    assert taken.fitted_params == made.fitted_params and taken.calibration_key == made.calibration_key
    assert taken.body == made.body  # the day's calibrated scenario, as the first study ran it
    assert "reused" not in own.record["calibration"] and own.calibration_key == made.calibration_key
    fitted = [{k: v for k, v in json.loads(r.fitted_params).items() if k != "fit"} for r in (made, own)]
    assert fitted[0] == fitted[1]  # "fit" holds the calibration's wall_s


def client_status(study: dict[str, Any], client: TestClient) -> str:
    return str(client.get(f"/api/v1/studies/{study['id']}").json()["status"])


def test_cancel_and_delete_a_study(
    client: TestClient, other_client: TestClient, api_settings: Settings, agency: tuple[str, str],
    days: dict[str, Path]
) -> None:
    study = post(client, [("days", zipped(days[d])) for d in ("2022-11-30", LIGHT.date)]).json()
    assert other_client.get(f"/api/v1/studies/{study['id']}").status_code == 404
    assert other_client.delete(f"/api/v1/studies/{study['id']}").status_code == 404
    r = client.post(f"/api/v1/studies/{study['id']}/cancel")
    assert r.status_code == 200 and r.json()["status"] == "cancelled"
    assert client.post(f"/api/v1/studies/{study['id']}/cancel").status_code == 409
    assert client.delete(f"/api/v1/studies/{study['id']}").status_code == 204
    assert client.get(f"/api/v1/studies/{study['id']}").status_code == 404
    assert stored(api_settings, agency[0]) == (0, 0, 0, 0)


def test_a_retried_submission_with_an_idempotency_key_creates_one_study(
    client: TestClient, api_settings: Settings, agency: tuple[str, str], days: dict[str, Path]
) -> None:
    import httpx

    request = httpx.Request("POST", "http://x/api/v1/studies", files=[("days", zipped(days[QUIET.date]))],
                            data={"options": json.dumps(OPTIONS)})
    body, ctype = request.read(), request.headers["content-type"]  # one body, sent twice
    headers = {"Idempotency-Key": "study-once", "Content-Type": ctype}
    first = client.post("/api/v1/studies", content=body, headers=headers)
    second = client.post("/api/v1/studies", content=body, headers=headers)
    assert first.status_code == second.status_code == 202
    assert first.json()["id"] == second.json()["id"] and second.headers.get("Idempotent-Replayed") == "true"
    assert stored(api_settings, agency[0])[0] == 1


# ---- bad input: a 422 naming the day and the field; nothing stored ----


def refused(client: TestClient, settings: Settings, agency_id: str,
            parts: list[tuple[str, tuple[str, bytes, str]]], field: str, *words: str, **data: str) -> str:
    r = client.post("/api/v1/studies", files=parts, data={"options": json.dumps(OPTIONS), **data})
    assert r.status_code == 422, r.text
    body = r.json()
    assert body["errors"][0]["field"] == field, body
    for w in words:
        assert w in body["message"], (w, body["message"])
    assert "Traceback" not in body["message"] and "/tmp" not in body["message"]
    assert stored(settings, agency_id) == (0, 0, 0, 0)
    return str(body["message"])


def test_bad_days_are_refused_naming_the_day_and_the_field(
    client: TestClient, api_settings: Settings, agency: tuple[str, str], days: dict[str, Path], tmp_path: Path
) -> None:
    real = days["2022-11-30"]
    ok = ("days", zipped(real))
    other = tmp_path / "other-2022-12-01"
    shutil.copytree(real, other)
    for name in ("q_hat", "rho_hat", "v_hat"):
        np.save(other / f"{name}.npy", np.load(other / f"{name}.npy")[:, :-1])
    for name in ("lane_mapping", "on_ramp_mapping", "off_ramp_mapping"):
        np.save(other / f"{name}.npy", np.load(other / f"{name}.npy")[:-1])
    refused(client, api_settings, agency[0], [ok, ("days", zipped(other))], "days[1].cells",
            "day 2022-12-01 (other-2022-12-01.zip)", "15 cells", "16")
    # two days with one date
    refused(client, api_settings, agency[0], [ok, ("days", zipped(real, "copy-2022-11-30.zip"))], "days[1].date",
            "copy-2022-11-30.zip", "also the date of")
    # an empty day: a zip without field files, and one with meta.json only
    empty = tmp_path / "2022-12-02"
    empty.mkdir()
    (empty / "README").write_text("nothing here")
    refused(client, api_settings, agency[0], [ok, ("days", zipped(empty))], "days[1]", "2022-12-02.zip",
            "no observed-field file")
    (empty / "meta.json").write_text("{}")
    refused(client, api_settings, agency[0], [ok, ("days", zipped(empty))], "days[1].fields", "day 2022-12-02.zip",
            "q_hat")
    # no day at all, and bad options
    refused(client, api_settings, agency[0], [("note", ("note.txt", b"no day", "text/plain"))], "days",
            "at least one day")
    r = client.post("/api/v1/studies", files=[ok], data={"options": json.dumps({"analysis": {"np": -1}})})
    assert r.status_code == 422 and r.json()["errors"][0]["field"].startswith("options.analysis")
    # a station file with a gap
    rows = (EXAMPLES / "pems-i24" / "stations.txt").read_text().splitlines()
    gap = "\n".join(r for r in rows if not r.startswith("11/30/2022 08:15:00,400004,")) + "\n"
    meta = ("meta.txt", (EXAMPLES / "pems-i24" / "meta.txt").read_bytes(), "text/plain")
    refused(client, api_settings, agency[0], [("stations", ("stations.txt", gap.encode(), "text/plain")),
                                              ("meta", meta)],
            "stations[0].station 400004 timestamp", "day 2022-11-30", "08:15",
            direction="W", from_mile="58.8", to_mile="62.8")
    # a corridor the days do not fit
    body = {k: v for k, v in synthetic_bottleneck(5500, steps=40).model_dump(mode="json").items()
            if k in CORRIDOR_FIELDS}
    c = client.post("/api/v1/corridors", json={**body, "name": "short"})
    assert c.status_code == 201, c.text
    r = client.post("/api/v1/studies", files=[ok], data={"options": json.dumps(OPTIONS),
                                                           "corridor_id": c.json()["id"]})
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "days[0].cells"
    assert "short" in r.json()["message"]


def test_a_screened_study_labels_each_screened_day_everywhere(
    client: TestClient, api_settings: Settings, days: dict[str, Path], tmp_path: Path
) -> None:
    """options.analysis.fidelity screen (issue 30): the congested day's row, CSV, JSON, report and bars say
    screen with its stated error; the quiet day (CC 0 without an MPC) is no estimate, so full; and ccong
    study's engine writes the same rows to study.json and report.html."""
    chosen = ["2022-11-30", QUIET.date]
    screen = {"analysis": {**OPTIONS["analysis"], "fidelity": "screen"}}
    r = client.post("/api/v1/studies", files=[("days", zipped(days[d])) for d in chosen],
                    data={"options": json.dumps(screen)})
    assert r.status_code == 202, r.text
    study = r.json()
    assert study["options"]["analysis"]["fidelity"] == "screen"
    assert not any(d["reused"] for d in study["days"])  # another fidelity is another content key
    run_days(api_settings, study)
    done = client.get(f"/api/v1/studies/{study['id']}").json()
    assert done["status"] == "succeeded", done
    rows = {row["date"]: row for row in done["table"]}
    busy, quiet = rows["2022-11-30"], rows[QUIET.date]
    assert (busy["fidelity"], busy["screen_error_points"]) == ("screen", SCREEN_ERROR_POINTS)
    assert "screen" in busy["flags"] and busy["congested"]
    assert (quiet["fidelity"], quiet["screen_error_points"]) == ("full", None) and "screen" not in quiet["flags"]
    a = client.get(study["days"][0]["url"]).json()
    assert a["result"]["fidelity"] == "screen" and a["result"]["nc"] == screen_horizons(
        AnalysisOptions.model_validate(OPTIONS["analysis"]))[1]

    report = f"/api/v1/studies/{study['id']}/report"
    label = f"screen ± {SCREEN_ERROR_POINTS:g} points"
    assert label in client.get(report).text
    csv_rows = {c["date"]: c for c in csv.DictReader(io.StringIO(client.get(report, params={"format": "csv"}).text))}
    assert csv_rows["2022-11-30"]["fidelity"] == "screen" and csv_rows[QUIET.date]["fidelity"] == "full"
    assert float(csv_rows["2022-11-30"]["screen_error_points (points)"]) == SCREEN_ERROR_POINTS
    doc = client.get(report, params={"format": "json"}).json()
    assert [row["fidelity"] for row in doc["days"]] == ["screen", "full"]
    bars = client.get(f"/api/v1/studies/{study['id']}/figures/delay-bars").json()
    assert any("screen" in text for t in bars["data"] for text in (t.get("text") or []))

    local = [day_from_folder(days[d]) for d in chosen]
    options = StudyOptions(analysis=AnalysisOptions.model_validate(
        {**screen["analysis"], "max_total_s": api_settings.max_analysis_s}))
    outcomes = run_study(local, options, tmp_path / "cache")
    out = write_study(tmp_path / "out", outcomes, study_summary(outcomes), options)
    written = json.loads((out / "study.json").read_text())
    assert [(row["fidelity"], row["screen_error_points"]) for row in written["days"]] == [
        (rows[d]["fidelity"], rows[d]["screen_error_points"]) for d in chosen]
    assert written["days"][0]["controllable_congestion"] == busy["controllable_congestion"]
    assert label in (out / "report.html").read_text()


def test_a_study_webhook_comes_once_every_day_ended(
    client: TestClient, api_settings: Settings, days: dict[str, Path]
) -> None:
    from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
    from threading import Thread

    from ccong_testkit.service import wait_for

    got: list[bytes] = []

    class Handler(BaseHTTPRequestHandler):
        def do_POST(self) -> None:  # noqa: N802
            got.append(self.rfile.read(int(self.headers["Content-Length"])))
            self.send_response(204)
            self.end_headers()

        def log_message(self, *args: Any) -> None:
            pass

    server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    Thread(target=server.serve_forever, daemon=True).start()
    try:
        url = f"http://127.0.0.1:{server.server_address[1]}/hook"
        bad = client.post("/api/v1/studies", files=[("days", zipped(days[QUIET.date]))],
                          data={"options": json.dumps(OPTIONS), "callback_url": "ftp://x/y"})
        assert bad.status_code == 422 and bad.json()["errors"][0]["field"] == "callback_url"
        study = post(client, [("days", zipped(days[d])) for d in ("2022-11-30", QUIET.date)], callback_url=url).json()
        quiet = next(d for d in study["days"] if d["date"] == QUIET.date)
        run_job(quiet["analysis_id"], api_settings.database_url, 1.0)
        assert client.get(f"/api/v1/studies/{study['id']}/webhooks").json()["state"] == "pending"  # one day queued
        assert client.post(f"/api/v1/studies/{study['id']}/cancel").json()["status"] == "partial"
        wait_for(lambda: client.get(f"/api/v1/studies/{study['id']}/webhooks").json()["state"] == "delivered", 30,
                 "the study's webhook")
        assert len(got) == 1
        event = json.loads(got[0])
        assert event["event"] == "study.ended" and event["counts"] == {"succeeded": 1, "cancelled": 1}
        assert event["synthetic_days"] == 1 and event["url"] == f"/api/v1/studies/{study['id']}"
    finally:
        server.shutdown()


def test_a_study_day_is_not_deleted_or_analysed_on_its_own_and_groups_on_the_decision_chart(
    client: TestClient, api_settings: Settings, days: dict[str, Path]
) -> None:
    study = post(client, [("days", zipped(days[d])) for d in ("2022-11-30", LIGHT.date)], name="I-24 pair").json()
    day = study["days"][0]
    scenario_id = client.get(day["url"]).json()["scenario_id"]
    r = client.post("/api/v1/analyses", json={"scenario_id": scenario_id, "options": OPTIONS["analysis"]})
    assert r.status_code == 409 and r.json()["errors"][0]["field"] == "scenario_id"
    r = client.delete(day["url"])
    assert r.status_code == 409 and study["id"] in r.json()["message"]
    run_days(api_settings, study)
    chart = client.get("/api/v1/decision-chart").json()
    groups = {t.get("name") for t in chart["data"] if t.get("mode") == "markers+text"}
    assert "study days: I-24 pair" in groups
    # the day's scenario is its model as run now: a stored scenario like any other
    assert client.get(f"/api/v1/scenarios/{scenario_id}").json()["n_segments"] == 14


def test_migration_0007_matches_the_models_and_goes_down_and_up(pg_url: str) -> None:
    from alembic import command
    from ccong_testkit.service import migrated_database
    from sqlalchemy import inspect

    with migrated_database("ccong_mig7") as (engine, cfg):
        command.downgrade(cfg, "0006")
        assert not {"studies", "study_days", "study_day_inputs"} & set(inspect(engine).get_table_names())
        assert "study_id" not in {c["name"] for c in inspect(engine).get_columns("webhook_deliveries")}
        command.upgrade(cfg, "head")
        assert {"studies", "study_days", "study_day_inputs"} <= set(inspect(engine).get_table_names())


def test_a_cancelled_ensemble_day_retried_runs_its_members_again(
    client: TestClient, api_settings: Settings, days: dict[str, Path]
) -> None:
    """The retry of an ensemble day cancelled before it ran: its members are queued again (no job for the day
    itself), and when they have run the day ends with its range."""
    r = client.post("/api/v1/studies", files=[("days", zipped(days[MILD.date]))],
                    data={"options": json.dumps({**OPTIONS, "ensemble": 2})})
    study = r.json()
    (day,) = study["days"]
    assert client.post(f"/api/v1/studies/{study['id']}/cancel").json()["status"] == "cancelled"
    again = client.post(f"/api/v1/studies/{study['id']}/days/{MILD.date}/retry")
    assert again.status_code == 202, again.text
    assert again.json()["days"][0]["status"] == "calibrating"
    members = members_of(api_settings, day["analysis_id"])
    assert [m.status for m in members] == ["queued", "queued"]
    for m in members:
        run_job(m.id, api_settings.database_url, 1.0)
    (row,) = client.get(f"/api/v1/studies/{study['id']}").json()["table"]
    assert row["ensemble_kept"] >= 1 and row["controllable_congestion_min"] <= row["controllable_congestion_max"]


def test_migration_0009_matches_the_models_and_goes_down_and_up(pg_url: str) -> None:
    from alembic import command
    from ccong_testkit.service import migrated_database
    from sqlalchemy import inspect

    with migrated_database("ccong_mig9") as (engine, cfg):
        assert "study_day_members" in set(inspect(engine).get_table_names())
        command.downgrade(cfg, "0008")
        assert "study_day_members" not in set(inspect(engine).get_table_names())
        assert "study_day_inputs" in set(inspect(engine).get_table_names())
        command.upgrade(cfg, "head")
        assert {c["name"] for c in inspect(engine).get_columns("study_day_members")} == {
            "id", "agency_id", "day_analysis_id", "member", "analysis_id", "created_at"}


def test_migration_0010_matches_the_models_and_goes_down_and_up(pg_url: str) -> None:
    from alembic import command
    from ccong_testkit.service import migrated_database
    from sqlalchemy import inspect

    kept = {"calibration_key", "fitted_params"}
    with migrated_database("ccong_mig10") as (engine, cfg):
        assert kept <= {c["name"] for c in inspect(engine).get_columns("study_day_inputs")}
        command.downgrade(cfg, "0009")
        assert not kept & {c["name"] for c in inspect(engine).get_columns("study_day_inputs")}
        assert "ix_study_day_inputs_agency_calibration" not in {
            i["name"] for i in inspect(engine).get_indexes("study_day_inputs")}
        command.upgrade(cfg, "head")
        assert kept <= {c["name"] for c in inspect(engine).get_columns("study_day_inputs")}


def test_migration_0011_matches_the_models_and_goes_down_and_up(pg_url: str) -> None:
    from alembic import command
    from ccong_testkit.service import migrated_database
    from sqlalchemy import inspect

    with migrated_database("ccong_mig11") as (engine, cfg):
        assert "refine_note" in {c["name"] for c in inspect(engine).get_columns("studies")}
        command.downgrade(cfg, "0010")
        assert "refine_note" not in {c["name"] for c in inspect(engine).get_columns("studies")}
        command.upgrade(cfg, "head")
        assert "refine_note" in {c["name"] for c in inspect(engine).get_columns("studies")}


def test_a_station_file_of_one_date_is_a_day_calibrated_by_its_job(
    client: TestClient, api_settings: Settings, agency: tuple[str, str]
) -> None:
    meta = ("meta.txt", (EXAMPLES / "pems-i24" / "meta.txt").read_bytes(), "text/plain")
    stations = ("stations.txt", (EXAMPLES / "pems-i24" / "stations.txt").read_bytes(), "text/plain")
    r = client.post("/api/v1/studies", files=[("stations", stations), ("meta", meta)],
                    data={"direction": "W", "from_mile": "58.8", "to_mile": "62.8", "options": json.dumps(OPTIONS)})
    assert r.status_code == 202, r.text
    (day,) = r.json()["days"]
    assert day["date"] == "2022-11-30" and day["source"] == "stations.txt 2022-11-30" and not day["synthetic"]
    with session_scope(api_settings.database_url) as s:
        params = s.scalar(select(StudyDayInput.params).where(StudyDayInput.analysis_id == day["analysis_id"]))
    assert params is None  # no parameters: the day's job calibrates it
    assert client.post(f"/api/v1/studies/{r.json()['id']}/cancel").json()["days"][0]["status"] == "cancelled"


def test_a_day_without_parameters_is_calibrated_by_its_job_as_by_ccong_study(
    client: TestClient, api_settings: Settings, tmp_path: Path
) -> None:
    fields, _ = truncated_i24(tmp_path / "src", steps=40)
    folder = tmp_path / "i24-2022-11-30"
    shutil.copytree(fields, folder)
    study = post(client, [("days", zipped(folder))]).json()
    (day,) = study["days"]
    assert run_job(day["analysis_id"], api_settings.database_url, 1.0) == "succeeded"
    (row,) = client.get(f"/api/v1/studies/{study['id']}").json()["table"]
    assert row["params"] == "calibrated" and row["tts_error"] is not None
    options = StudyOptions(analysis=AnalysisOptions.model_validate({**OPTIONS["analysis"],
                                                                    "max_total_s": api_settings.max_analysis_s}))
    (engine,) = study_summary(run_study([day_from_folder(folder)], options, tmp_path / "cache"))["days"]
    for key in ("params", "tts_error", "mape_speed", "uncontrolled_tts_veh_h", "controllable_congestion"):
        assert row[key] == engine[key], key
    # the day's scenario is now the calibrated model it ran
    scenario = client.get(f"/api/v1/scenarios/{client.get(day['url']).json()['scenario_id']}").json()
    assert scenario["n_segments"] == 14 and scenario["source"] == "study-day"


def test_two_studies_of_one_new_day_submitted_at_once_compute_it_once(
    client: TestClient, api_settings: Settings, agency: tuple[str, str], days: dict[str, Path]
) -> None:
    from concurrent.futures import ThreadPoolExecutor

    part = zipped(days[LIGHT.date])
    with ThreadPoolExecutor(4) as pool:
        answers = list(pool.map(lambda _: post(client, [("days", part)]), range(4)))
    assert [a.status_code for a in answers] == [202] * 4
    assert len({a.json()["days"][0]["analysis_id"] for a in answers}) == 1
    assert sorted(a.json()["days"][0]["reused"] for a in answers) == [False, True, True, True]
    assert stored(api_settings, agency[0])[3] == 1  # one day's inputs, one analysis


def members_of(settings: Settings, day_id: str) -> list[Analysis]:
    with session_scope(settings.database_url) as s:
        rows = s.execute(select(Analysis).join(StudyDayMember, StudyDayMember.analysis_id == Analysis.id)
                         .where(StudyDayMember.day_analysis_id == day_id).order_by(StudyDayMember.member)).scalars()
        out = list(rows)
        s.expunge_all()
        return out


def test_a_study_with_an_ensemble_reports_each_days_range_as_ccong_study(
    client: TestClient, api_settings: Settings, tmp_path: Path, days: dict[str, Path]
) -> None:
    """options.ensemble 2: the day is two member analyses, each its own job (calibrate member i, then its MPC),
    and the day's own analysis runs no job: it is running until its last member has ended, then carries the
    first kept member's result and the range; the table row equals ccong study --ensemble 2's on the same day,
    which fits and runs both members in one process (issue 29)."""
    folder = days[MILD.date]
    r = client.post("/api/v1/studies", files=[("days", zipped(folder))],
                    data={"options": json.dumps({**OPTIONS, "ensemble": 2})})
    assert r.status_code == 202, r.text
    study = r.json()
    assert study["options"]["ensemble"] == 2
    (day,) = study["days"]
    assert day["status"] == "calibrating"  # running, its members queued
    members = members_of(api_settings, day["analysis_id"])
    assert len(members) == 2 and all(m.status == "queued" for m in members)
    assert [(m["member"], m["analysis_id"], m["status"]) for m in day["members"]] == [
        (0, members[0].id, "queued"), (1, members[1].id, "queued")]
    assert run_job(day["analysis_id"], api_settings.database_url, 1.0) == "running"  # not a job of its own
    assert run_job(members[0].id, api_settings.database_url, 1.0) in ("succeeded", "failed")
    assert client.get(f"/api/v1/studies/{study['id']}").json()["days"][0]["status"] == "calibrating"
    assert run_job(members[1].id, api_settings.database_url, 1.0) in ("succeeded", "failed")
    ran = members_of(api_settings, day["analysis_id"])
    assert all(m.attempts == 1 and m.worker for m in ran)  # each member one job of its own
    shown = client.get(f"/api/v1/studies/{study['id']}").json()["days"][0]["members"]
    assert [m["status"] for m in shown] == [m.status for m in ran] and all(m["attempts"] == 1 for m in shown)
    assert client.get(f"/api/v1/analyses/{day['analysis_id']}").json()["status"] == "succeeded"
    (row,) = client.get(f"/api/v1/studies/{study['id']}").json()["table"]
    assert row["ensemble_kept"] >= 1 and row["params"] == "calibrated"
    assert row["ensemble_kept"] == sum(1 for m in ran if m.status == "succeeded")
    assert row["controllable_congestion_min"] <= row["controllable_congestion"] <= row["controllable_congestion_max"]
    options = StudyOptions(analysis=AnalysisOptions.model_validate({**OPTIONS["analysis"],
                                                                    "max_total_s": api_settings.max_analysis_s}),
                           ensemble=2)
    (engine,) = study_summary(run_study([day_from_folder(folder)], options, tmp_path / "cache"))["days"]
    for key in ("controllable_congestion", "controllable_congestion_min", "controllable_congestion_max",
                "ensemble_kept", "tts_error", "mape_speed", "mape_density", "uncontrolled_tts_veh_h"):
        assert row[key] == engine[key], key
    chart = client.get("/api/v1/decision-chart").json()  # the day's point with its range as an error bar
    (trace,) = [t for t in chart["data"] if day["analysis_id"] in (t.get("customdata") or [])]
    at = trace["customdata"].index(day["analysis_id"])
    assert trace["error_y"]["array"][at] == pytest.approx(
        100 * (row["controllable_congestion_max"] - row["controllable_congestion"]))
    refused = client.post("/api/v1/studies", files=[("days", zipped(folder))],
                          data={"options": json.dumps({**OPTIONS, "ensemble": 0})})
    assert refused.status_code == 422 and refused.json()["errors"][0]["field"] == "options.ensemble"


# ---- screen, then refine (issue 30) ----


def _wait_refined(client: TestClient, study_id: str, timeout_s: float = 60.0) -> dict[str, Any]:
    """The study once the app's refine pass (a thread of the app, as in the service) has made its refined days."""
    from ccong_testkit.service import wait_for

    def made() -> dict[str, Any] | None:
        body: dict[str, Any] = client.get(f"/api/v1/studies/{study_id}").json()
        return body if body["summary"] is not None or any(d["refined_analysis_id"] for d in body["days"]) else None

    return wait_for(made, timeout_s, "the study's refined days", 0.2)  # type: ignore[no-any-return]


def test_a_screened_study_refines_its_top_day_with_one_more_job(
    client: TestClient, api_settings: Settings, days: dict[str, Path], tmp_path: Path
) -> None:
    chosen = ["2022-11-30", MILD.date]
    options = {"analysis": {**OPTIONS["analysis"], "fidelity": "screen"}, "refine": "TOP:1"}
    r = client.post("/api/v1/studies", files=[("days", zipped(days[d])) for d in chosen],
                    data={"options": json.dumps(options)})
    assert r.status_code == 202, r.text
    study = r.json()
    assert study["options"]["refine"] == "top:1" and study["options"]["analysis"]["fidelity"] == "screen"
    run_days(api_settings, study)  # the screens
    waiting = _wait_refined(client, study["id"])
    assert waiting["status"] == "running" and waiting["summary"] is None and waiting["table"] is None
    refined = [d for d in waiting["days"] if d["refined_analysis_id"]]
    assert len(refined) == 1 and refined[0]["refined_status"] == "queued"
    screens = {d["analysis_id"] for d in waiting["days"]}
    assert screens <= set(_chart_points(client)), "until its full MPC has run, a refined day's screen stands"
    full = client.get(f"/api/v1/analyses/{refined[0]['refined_analysis_id']}").json()
    assert full["options"]["fidelity"] == "full" and full["options"]["np"] == OPTIONS["analysis"]["np"]
    assert run_job(refined[0]["refined_analysis_id"], api_settings.database_url, 1.0) == "succeeded"

    done = client.get(f"/api/v1/studies/{study['id']}").json()
    assert done["status"] == "succeeded" and done["days"][chosen.index(refined[0]["date"])]["refined_status"] == \
        "succeeded"
    rows = {row["date"]: row for row in done["table"]}
    row, other = rows[refined[0]["date"]], next(r for d, r in rows.items() if d != refined[0]["date"])
    assert row["refined"] and row["fidelity"] == "full" and not other["refined"] and other["fidelity"] == "screen"
    assert row["screen_controllable_congestion"] >= other["controllable_congestion"]  # top:1 took the higher
    assert done["summary"]["refine"]["rule"] == "top:1" and done["summary"]["refine"]["refined_days"] == 1
    # the decision chart draws the refined day once, as its full MPC, the screened CC in its hover; the other
    # day stays a screen, in the same group's screen trace
    points = _chart_points(client)
    full_id = refined[0]["refined_analysis_id"]
    assert refined[0]["analysis_id"] not in points and full_id in points, points
    other_id = next(d["analysis_id"] for d in done["days"] if d["date"] != refined[0]["date"])
    full, screen = points[full_id], points[other_id]
    assert screen["symbol"] == "circle-open" and full["symbol"] == "circle"
    assert screen["name"] == f"{full['name']}, screen" and full["name"].startswith("study days: ")
    assert full["y"] == pytest.approx(100 * row["controllable_congestion"])
    assert f"its screen gave {100 * row['screen_controllable_congestion']:.1f} %" in full["hovertext"]
    assert f"± {other['screen_error_points']:g} points" in full["hovertext"], full["hovertext"]
    assert "stated error" in screen["hovertext"]
    # the pair's diagrams are the days' own analyses (the refined day's full MPC), a screen titled as one
    pair = done["summary"]["pair"]
    for i, day in enumerate(pair["dates"]):
        title = client.get(f"/api/v1/studies/{study['id']}/figures/pair-{i + 1}").json()["layout"]["title"]["text"]
        assert f"{100 * pair['controllable_congestion'][i]:.0f} %" in title, title
        assert ("screen ±" in title) == (rows[day]["fidelity"] == "screen"), title

    # the same days through `ccong study --screen --refine top:1`'s engine: the same rows, to the digit
    from ccong.study.refine import parse_refine, run_refined_study

    local = [day_from_folder(days[d]) for d in chosen]
    engine_options = StudyOptions(analysis=AnalysisOptions.model_validate(
        {**options["analysis"], "max_total_s": api_settings.max_analysis_s}))
    engine = run_refined_study(local, engine_options, parse_refine("top:1"), tmp_path / "cache").summary()
    for e in engine["days"]:
        for key in ("controllable_congestion", "screen_controllable_congestion", "fidelity", "refined"):
            assert rows[e["date"]][key] == e[key], (e["date"], key)
    assert done["summary"]["weighted_mean_cc"] == engine["weighted_mean_cc"]
    assert client.get(f"/api/v1/studies/{study['id']}/report", params={"format": "csv"}).text.count("True") >= 1
    # deleting the study deletes its refined day's analysis too
    assert client.delete(f"/api/v1/studies/{study['id']}").status_code == 204
    assert client.get(f"/api/v1/analyses/{refined[0]['refined_analysis_id']}").status_code == 404


def _chart_points(client: TestClient) -> dict[str, dict[str, Any]]:
    """The agency's decision-chart points by analysis id: their trace's name and marker, y and hover text."""
    out = {}
    for t in client.get("/api/v1/decision-chart").json()["data"]:
        if t.get("mode") != "markers+text":
            continue
        for i, analysis_id in enumerate(t.get("customdata") or []):
            assert analysis_id not in out, f"{analysis_id} is drawn twice"
            out[analysis_id] = {"name": t["name"], "symbol": t["marker"]["symbol"], "y": t["y"][i],
                                "hovertext": (t.get("hovertext") or [""] * (i + 1))[i]}
    return out


def test_a_refined_days_jobs_count_against_the_agencys_quota(
    client: TestClient, api_settings: Settings, agency: tuple[str, str], days: dict[str, Path]
) -> None:
    """The refine pass makes its full-MPC jobs only when they all fit the agency's cap, as a submission's do
    (else 429 with Retry-After): the study waits, screening, and is refined once enough analyses have ended;
    its refined jobs then count against the cap as any queued analysis does."""
    from ccong.api.services.study_refine import QuotaWait, refine_study
    from ccong.db.repo import Repo

    cap = api_settings.max_active_per_agency
    options = {"analysis": {**OPTIONS["analysis"], "fidelity": "screen"}, "refine": "top:2"}
    r = client.post("/api/v1/studies", files=[("days", zipped(days[d])) for d in ("2022-11-30", MILD.date)],
                    data={"options": json.dumps(options)})
    assert r.status_code == 202, r.text
    study = r.json()
    # the agency's other work: as many queued analyses as its cap, so that none is left once the screens end
    with session_scope(api_settings.database_url) as s:
        repo = Repo(s, agency[0])
        row = repo.add_scenario("other work", "test", synthetic_bottleneck(5500, steps=30).model_dump(mode="json"),
                                None)
        others = [repo.add_analysis(row.id, OPTIONS["analysis"], f"other {i}", 1).id for i in range(cap)]
    run_days(api_settings, study)  # the screens

    def refine() -> list[str] | None:
        with session_scope(api_settings.database_url) as s:
            return refine_study(s, api_settings, study["id"], agency[0])

    def cancel(n: int) -> None:
        for analysis_id in others[:n]:
            assert client.post(f"/api/v1/analyses/{analysis_id}/cancel").json()["status"] == "cancelled"
        del others[:n]

    for ended in (0, 1):  # the agency's cap, then one place: not enough for the two refined days' jobs
        cancel(ended)
        with pytest.raises(QuotaWait, match=f"the limit is {cap}"):
            refine()
        waiting = client.get(f"/api/v1/studies/{study['id']}").json()
        assert waiting["status"] == "running" and waiting["summary"] is None, waiting
        assert not any(d["refined_analysis_id"] for d in waiting["days"]), waiting["days"]
        # the study says why it waits: its refined days and the agency's quota
        note = waiting["refine_waiting"]
        assert note and note.startswith("2 refined day(s) wait for the agency's quota") and f"limit is {cap}" in note
        assert f"every {api_settings.retry_after_s} s" in note
    cancel(1)  # two places: the study is refined (here, or by the app's own pass meanwhile)
    made = refine()
    assert made is None or len(made) == 2
    refined = _wait_refined(client, study["id"])
    assert all(d["refined_status"] == "queued" for d in refined["days"]), refined["days"]
    assert refined["refine_waiting"] is None  # the refined days are made: nothing waits
    # the refined jobs hold the two places: the agency is at its cap again
    r = client.post("/api/v1/analyses", json={"builtin": "synthetic-bottleneck", "steps": 30,
                                              "options": OPTIONS["analysis"]})
    assert r.status_code == 429 and f"has {cap} analyses queued or running" in r.json()["message"], r.text
    cancel(len(others))
    assert client.post(f"/api/v1/studies/{study['id']}/cancel").status_code == 200


@pytest.mark.parametrize(("options", "words"), [
    ({"analysis": {"fidelity": "screen"}, "refine": "top:0"}, ["options.refine = 'top:0'", "top:N", "threshold"]),
    ({"analysis": {"fidelity": "screen"}, "refine": "best days"}, ["is not a refine rule", "top:N"]),
    ({"analysis": {"np": 10}, "refine": "threshold"}, ["options.refine", "fidelity", "screen"]),
])
def test_a_bad_refine_rule_is_refused_naming_the_field(
    client: TestClient, api_settings: Settings, agency: tuple[str, str], days: dict[str, Path],
    options: dict[str, Any], words: list[str]
) -> None:
    r = client.post("/api/v1/studies", files=[("days", zipped(days["2022-11-30"]))],
                    data={"options": json.dumps(options)})
    assert r.status_code == 422, r.text
    body = r.json()
    assert body["errors"][0]["field"] == "options.refine", body
    for w in words:
        assert w in body["message"], (w, body["message"])
    assert stored(api_settings, agency[0]) == (0, 0, 0, 0)


def test_migration_0008_matches_the_models_and_goes_down_and_up(pg_url: str) -> None:
    from alembic import command
    from ccong_testkit.service import migrated_database
    from sqlalchemy import inspect

    with migrated_database("ccong_mig8") as (engine, cfg):
        command.downgrade(cfg, "0007")
        assert "refine_state" not in {c["name"] for c in inspect(engine).get_columns("studies")}
        assert "refined_analysis_id" not in {c["name"] for c in inspect(engine).get_columns("study_days")}
        command.upgrade(cfg, "head")
        assert "refined_analysis_id" in {c["name"] for c in inspect(engine).get_columns("study_days")}


def test_a_cancelled_ensemble_study_leaves_no_member_running(
    client: TestClient, api_settings: Settings, agency: tuple[str, str], days: dict[str, Path]
) -> None:
    """A study of two ensemble days cancelled before any member ran: every member ends cancelled at once, and
    with them each day (no worker has anything to combine); nothing is left queued or running, a member's
    job sent afterwards does nothing, and the study deletes whole. (Cancelled while a member runs:
    tests/e2e/test_workers.py.)"""
    r = client.post("/api/v1/studies", files=[("days", zipped(days[d])) for d in (MILD.date, LIGHT.date)],
                    data={"options": json.dumps({**OPTIONS, "ensemble": 2})})
    assert r.status_code == 202, r.text
    study = r.json()
    answer = client.post(f"/api/v1/studies/{study['id']}/cancel").json()
    assert answer["status"] == "cancelled" and [d["status"] for d in answer["days"]] == ["cancelled", "cancelled"]
    members = [m for d in study["days"] for m in members_of(api_settings, d["analysis_id"])]
    assert len(members) == 4 and all(m.status == "cancelled" for m in members)
    assert run_job(members[0].id, api_settings.database_url, 1.0) == "cancelled"
    with session_scope(api_settings.database_url) as s:
        assert s.scalar(select(func.count()).select_from(Analysis).where(
            Analysis.agency_id == agency[0], Analysis.status.in_(("queued", "running")))) == 0
    assert client.delete(f"/api/v1/studies/{study['id']}").status_code == 204
    assert stored(api_settings, agency[0]) == (0, 0, 0, 0)
