"""The production topology with real processes: `ccong serve` (API) on PostgreSQL, Redis as the broker,
`celery -A worker.celery_app worker` processes. (A worker SIGKILLed mid-job: tests/faults/test_worker_loss.py.)"""

from __future__ import annotations

import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from ccong_testkit.service import (
    SHORT_OPTIONS,
    SHORT_STEPS,
    alive,
    ccong_command,
    children,
    create_database,
    drop_database,
    poll_analysis,
    service_env,
    start_server,
    start_worker,
    wait_for,
)
from sqlalchemy import func, select

from ccong.analysis.options import AnalysisOptions
from ccong.analysis.screen import SCREEN_ERROR_BASIS, SCREEN_ERROR_POINTS, screen_horizons
from ccong.builtin import synthetic_bottleneck
from ccong.db.models import Analysis, AnalysisFigureRow, AnalysisResultRow
from ccong.db.session import session_scope

pytestmark = pytest.mark.service


@pytest.fixture()
def stack(own_pg_url: str, redis_url: str, queue_name: str, tmp_path: Path) -> Iterator[tuple[dict[str, str], httpx.Client]]:
    env = service_env(own_pg_url, redis_url, queue_name)
    server, base = start_server(env, tmp_path)
    with httpx.Client(base_url=base, timeout=30) as http:
        try:
            yield env, http
        finally:
            server.stop()


def submit(http: httpx.Client, steps: int, peak: float = 5500) -> str:
    r = http.post("/api/v1/analyses", json={"builtin": "synthetic-bottleneck", "peak_demand_veh_h": peak,
                                            "steps": steps, "options": SHORT_OPTIONS})
    assert r.status_code == 202, r.text
    assert r.json()["status"] == "queued"
    return str(r.json()["url"])


def rows(own_pg_url: str, aid: str) -> tuple[int, dict[str, Any]]:
    with session_scope(own_pg_url) as s:
        n = s.scalar(select(func.count()).select_from(AnalysisResultRow).where(AnalysisResultRow.analysis_id == aid))
        a = s.get(Analysis, aid)
        assert a is not None
        return int(n or 0), {"worker": a.worker, "attempts": a.attempts}


def test_builtin_analysis_through_http_and_a_celery_worker(
    stack: tuple[dict[str, str], httpx.Client], tmp_path: Path, own_pg_url: str
) -> None:
    env, http = stack
    health = http.get("/healthz").json()
    assert health["mode"] == "production" and health["broker"]["kind"] == "redis"
    worker = start_worker(env, "w1", tmp_path)
    try:
        url = submit(http, SHORT_STEPS)
        a = poll_analysis(http, url)
        assert a["status"] == "succeeded", f"{a}\n{worker.log()}"
        assert a["progress"]["windows_done"] == a["progress"]["windows_total"]
        fig = http.get(url + "/figures/time-space")
        assert fig.status_code == 200 and fig.json()["data"]
        # the worker stored every figure with the result, the very text the API builds from the stored row
        from ccong.api.services.figures import figure_json

        with session_scope(own_pg_url) as s:
            stored = s.execute(select(AnalysisFigureRow.name, AnalysisFigureRow.units, AnalysisFigureRow.body)
                               .where(AnalysisFigureRow.analysis_id == a["id"])).all()
            result = s.scalars(select(AnalysisResultRow).where(AnalysisResultRow.analysis_id == a["id"])).one()
            on_request = {name: figure_json(name, result.data, result.fields_npz, "metric")
                          for name in ("time-space", "speed-limits", "control-fields", "ramp-queues")}
        assert {(name, units) for name, units, _ in stored} == {(name, "metric") for name in on_request}
        assert all(body == on_request[name] for name, _, body in stored)
        assert fig.content == on_request["time-space"]
        # the service's answer is the engine's answer
        from ccong.analysis.engine import run_analysis

        direct = run_analysis(synthetic_bottleneck(5500, steps=SHORT_STEPS), AnalysisOptions(**SHORT_OPTIONS))
        assert a["result"]["controllable_congestion"] == direct.summary["controllable_congestion"]
        assert rows(own_pg_url, a["id"])[0] == 1
    finally:
        worker.stop()


def test_a_screened_analysis_through_http_and_a_celery_worker(
    stack: tuple[dict[str, str], httpx.Client], tmp_path: Path
) -> None:
    """options.fidelity screen (issue 30): the worker runs the screen, the result says so with its stated error
    and is the engine's screen, and the decision chart draws it as an open "screen" marker with that error bar."""
    env, http = stack
    worker = start_worker(env, "w-screen", tmp_path)
    try:
        options = {**SHORT_OPTIONS, "fidelity": "screen"}
        r = http.post("/api/v1/analyses", json={"builtin": "synthetic-bottleneck", "peak_demand_veh_h": 5500,
                                                "steps": SHORT_STEPS, "options": options})
        assert r.status_code == 202, r.text
        a = poll_analysis(http, str(r.json()["url"]))
        assert a["status"] == "succeeded", f"{a}\n{worker.log()}"
        assert a["options"]["fidelity"] == "screen"
        s = a["result"]
        assert (s["fidelity"], s["screen_error_points"], s["screen_error_basis"]) == (
            "screen", SCREEN_ERROR_POINTS, SCREEN_ERROR_BASIS)
        n_p, n_c = screen_horizons(AnalysisOptions(**SHORT_OPTIONS))
        assert (s["np"], s["nc"]) == (n_p, n_c) and a["progress"]["windows_total"] == -(-SHORT_STEPS // n_c)
        from ccong.analysis.engine import run_analysis

        direct = run_analysis(synthetic_bottleneck(5500, steps=SHORT_STEPS), AnalysisOptions(**options))
        assert s["controllable_congestion"] == direct.summary["controllable_congestion"]
        chart = http.get("/api/v1/decision-chart").json()
        (trace,) = [t for t in chart["data"] if a["id"] in (t.get("customdata") or [])]
        assert trace["name"] == "screen" and trace["marker"]["symbol"] == "circle-open"
        at = trace["customdata"].index(a["id"])
        assert trace["error_y"]["array"][at] == trace["error_y"]["arrayminus"][at] == SCREEN_ERROR_POINTS
        assert chart["layout"]["showlegend"] is True
    finally:
        worker.stop()


def test_solver_processes_run_below_the_api(own_pg_url: str, redis_url: str, queue_name: str, tmp_path: Path) -> None:
    """nice +10, and where the kernel shares the CPU by session (autogroup) the worker's session at +10 too:
    nice alone does not lower a process below one in another session. The test's own session (the
    API's, in a deployment that starts both from one shell) keeps its priority."""
    import os

    from ccong.jobs.priority import autogroup_nice

    ours = autogroup_nice()
    worker = start_worker(service_env(own_pg_url, redis_url, queue_name), "w-nice", tmp_path)
    try:
        pool = wait_for(lambda: children(worker.p.pid), 120, "the worker's pool process")
        for pid in pool:
            wait_for(lambda pid=pid: os.getpriority(os.PRIO_PROCESS, pid) == 10, 60, f"pool process {pid} at nice 10")
            if ours is not None and Path("/proc/sys/kernel/sched_autogroup_enabled").read_text().strip() == "1":
                assert autogroup_nice(pid) == 10, worker.log()
        assert os.getpriority(os.PRIO_PROCESS, worker.p.pid) == 0  # the main process only consumes messages
        assert autogroup_nice() == ours
    finally:
        worker.stop()


def test_a_sweep_runs_across_two_workers(stack: tuple[dict[str, str], httpx.Client], tmp_path: Path) -> None:
    env, http = stack
    workers = [start_worker(env, f"w{i}", tmp_path) for i in (1, 2)]
    try:
        peaks = [5200.0, 5800.0, 6400.0]
        r = http.post("/api/v1/sweeps", json={"builtin": "synthetic-bottleneck", "steps": SHORT_STEPS,
                                              "values": peaks, "options": SHORT_OPTIONS})
        assert r.status_code == 202, r.text
        sid = r.json()["id"]
        sweep = wait_for(lambda: (lambda b: b if b["status"] not in ("queued", "running") else None)(
            http.get(f"/api/v1/sweeps/{sid}").json()), 240, "the sweep to end")
        assert sweep["status"] == "succeeded", [w.log() for w in workers]
        assert [row["peak_demand_veh_h"] for row in sweep["table"]] == peaks
        assert all(row["controllable_congestion"] is not None for row in sweep["table"])
        bars = http.get(f"/api/v1/sweeps/{sid}/figures/delay-bars")
        assert bars.status_code == 200 and bars.json()["data"]
    finally:
        for w in workers:
            w.stop()


def test_serve_refuses_an_unmigrated_database(redis_url: str, queue_name: str) -> None:
    url = create_database("ccong_unmigrated")
    try:
        env = service_env(url, redis_url, queue_name)
        p = subprocess.run([*ccong_command(), "serve", "--port", "1"], env=env, capture_output=True, text=True,
                           timeout=120)
        assert p.returncode == 2, p.stdout + p.stderr
        assert "alembic upgrade head" in p.stderr
    finally:
        drop_database(url)


def test_serve_with_two_api_processes_serves_and_stops_whole(own_pg_url: str, redis_url: str, queue_name: str,
                                                            tmp_path: Path) -> None:
    """``ccong serve --workers 2`` (production): two API processes answer, an analysis runs through them and a
    Celery worker, and a SIGTERM to the server ends every process it started."""
    env = service_env(own_pg_url, redis_url, queue_name)
    server, base = start_server(env, tmp_path, extra=["--workers", "2"])
    worker = start_worker(env, "w1", tmp_path)
    try:
        def api_processes() -> set[int] | None:
            found = {p for p in children(server.p.pid)
                     if "multiprocessing" in Path(f"/proc/{p}/cmdline").read_text()}
            return found if len(found) >= 2 else None

        started = wait_for(api_processes, 60, "two API processes")
        with httpx.Client(base_url=base, timeout=30) as http:
            url = submit(http, SHORT_STEPS)
            a = poll_analysis(http, url)
            assert a["status"] == "succeeded", f"{a}\n{worker.log()}\n{server.log()}"
            assert http.get(url + "/figures/time-space").status_code == 200
        descendants = started | {c for p in started for c in children(p)}
        server.p.terminate()
        server.p.wait(timeout=60)
        wait_for(lambda: not any(alive(p) for p in descendants), 15, "the API processes to end")
    finally:
        worker.stop()
        server.stop()
    assert "Traceback" not in server.log(), server.log()


def test_serve_refuses_several_processes_in_embedded_mode(tmp_path: Path) -> None:
    env = service_env(f"sqlite:///{tmp_path / 'ccong.db'}", None, "unused")
    p = subprocess.run([*ccong_command(), "serve", "--port", "1", "--workers", "2"], env=env, capture_output=True,
                       text=True, timeout=120, cwd=tmp_path)
    assert p.returncode == 2, p.stdout + p.stderr
    assert "--workers" in p.stderr and "CCONG_BROKER_URL" in p.stderr, p.stderr


def test_a_study_runs_its_days_across_two_workers(stack: tuple[dict[str, str], httpx.Client], tmp_path: Path) -> None:
    """POST /studies with three short days (11/30 and two synthetic days of its model, one without congestion);
    each day is one job, taken by the two Celery workers; the study ends with its table, summary and report."""
    import io
    import json
    import shutil
    import zipfile

    from ccong_testkit.observed import truncated_i24
    from ccong_testkit.study_days import STUDY_DAYS, make_day

    env, http = stack
    fields, params = truncated_i24(tmp_path / "src", steps=SHORT_STEPS)
    real = tmp_path / "days" / "i24-2022-11-30"
    shutil.copytree(fields, real)
    folders = [real] + [make_day(spec, tmp_path / "days", SHORT_STEPS) for spec in (STUDY_DAYS[0], STUDY_DAYS[3])]
    parts = []
    for folder in folders:
        shutil.copyfile(params, folder / "params.json")
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w") as z:
            for p in sorted(folder.iterdir()):
                z.write(p, p.name)
        parts.append(("days", (f"{folder.name}.zip", buf.getvalue(), "application/zip")))
    workers = [start_worker(env, f"w{i}", tmp_path) for i in (1, 2)]
    try:
        r = http.post("/api/v1/studies", files=parts, data={"options": json.dumps({"analysis": SHORT_OPTIONS})})
        assert r.status_code == 202, r.text
        sid = r.json()["id"]
        study = wait_for(lambda: (lambda b: b if b["status"] not in ("queued", "running") else None)(
            http.get(f"/api/v1/studies/{sid}").json()), 300, "the study to end")
        assert study["status"] == "succeeded", (study, [w.log() for w in workers])
        assert [d["synthetic"] for d in study["days"]] == [False, True, True]
        rows = {row["date"]: row for row in study["table"]}
        assert rows[STUDY_DAYS[3].date]["controllable_congestion"] == 0.0
        assert rows["2022-11-30"]["controllable_congestion"] is not None
        with session_scope(env["CCONG_DATABASE_URL"]) as s:
            ran_on = {s.get(Analysis, d["analysis_id"]).worker for d in study["days"]}  # type: ignore[union-attr]
        assert len(ran_on) >= 1 and all(ran_on)
        report = http.get(f"/api/v1/studies/{sid}/report")
        assert report.status_code == 200 and "2 of 3 days are synthetic" in report.text
        assert http.get(f"/api/v1/studies/{sid}/figures/delay-bars").json()["data"]
    finally:
        for w in workers:
            w.stop()


def test_an_ensemble_day_runs_its_members_as_separate_jobs_and_a_cancel_ends_them(
        stack: tuple[dict[str, str], httpx.Client], tmp_path: Path) -> None:
    """POST /studies with options.ensemble 2 and one short synthetic day (no parameters beside it: calibrated):
    two member analyses, each one Celery task on the two workers (calibrate member i, then its MPC), and the
    day's row, which ran no task, carries the range over the kept members when the last has ended. Then a
    study of ensemble 3 on one worker, cancelled while its first member runs: the queued members end at once,
    the running one at its next check, the day ends cancelled and nothing is left queued or running."""
    import io
    import json
    import zipfile

    from ccong_testkit.study_days import STUDY_DAYS, make_day

    from ccong.db.models import StudyDayMember

    env, http = stack
    folder = make_day(STUDY_DAYS[2], tmp_path / "days", 30)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for p in sorted(folder.iterdir()):
            z.write(p, p.name)
    part = [("days", (f"{folder.name}.zip", buf.getvalue(), "application/zip"))]

    def post(k: int) -> str:
        r = http.post("/api/v1/studies", files=part, data={"options": json.dumps({"analysis": SHORT_OPTIONS,
                                                                                 "ensemble": k})})
        assert r.status_code == 202, r.text
        return str(r.json()["id"])

    def ended(sid: str) -> dict[str, Any] | None:
        body = http.get(f"/api/v1/studies/{sid}").json()
        return body if body["status"] not in ("queued", "running") else None

    def members(day_id: str) -> list[Analysis]:
        with session_scope(env["CCONG_DATABASE_URL"]) as s:
            out = list(s.scalars(select(Analysis).join(StudyDayMember, StudyDayMember.analysis_id == Analysis.id)
                                 .where(StudyDayMember.day_analysis_id == day_id).order_by(StudyDayMember.member)))
            s.expunge_all()
            return out

    workers = [start_worker(env, f"w{i}", tmp_path) for i in (1, 2)]
    try:
        sid = post(2)
        study = wait_for(lambda: ended(sid), 300, "the ensemble study to end")
        assert study["status"] == "succeeded", (study, [w.log() for w in workers])
        (day,) = study["days"]
        ran = members(day["analysis_id"])
        assert [m.status for m in ran].count("succeeded") >= 1 and all(m.status in ("succeeded", "failed") for m in ran)
        assert len(ran) == 2
        assert all(m.attempts == 1 and m.worker and ":" in m.worker for m in ran)  # each taken by a worker
        tasks = sum(w.whole_log().count("] received") for w in workers)
        assert tasks == 2, [w.log() for w in workers]  # one Celery task per member, none for the day
        with session_scope(env["CCONG_DATABASE_URL"]) as s:
            assert s.get(Analysis, day["analysis_id"]).worker == "ensemble of 2 member jobs"  # type: ignore[union-attr]
        (row,) = study["table"]
        assert row["ensemble_kept"] == [m.status for m in ran].count("succeeded")
        assert row["controllable_congestion_min"] <= row["controllable_congestion"] <= row["controllable_congestion_max"]
    finally:
        workers[1].stop()
    try:
        sid = post(3)  # a new content key: the same day with another ensemble
        day_id = http.get(f"/api/v1/studies/{sid}").json()["days"][0]["analysis_id"]
        wait_for(lambda: any(m.status == "running" for m in members(day_id)), 120, "a member to start")
        r = http.post(f"/api/v1/studies/{sid}/cancel")  # one worker: the other two members are queued
        assert r.status_code == 200, r.text
        assert [m.status for m in members(day_id)][1:] == ["cancelled", "cancelled"]
        study = wait_for(lambda: ended(sid), 300, "the cancelled study to end")
        left = members(day_id)
        assert study["status"] == "cancelled" and left[0].status in ("cancelled", "succeeded", "failed"), \
            [m.status for m in left]
        with session_scope(env["CCONG_DATABASE_URL"]) as s:
            assert not s.scalar(select(func.count()).select_from(Analysis).where(
                Analysis.status.in_(("queued", "running"))))
    finally:
        workers[0].stop()
