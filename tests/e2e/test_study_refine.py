"""Screen, then refine through the production topology (issue 30): `ccong serve` on PostgreSQL and Redis, a real
`celery` worker. A study of two short days with ``refine: threshold:100`` (a band of 100 points beyond the
screen's stated error: every congested day is refined) screens both as the study's jobs, then the service's
refine pass sends one full-fidelity job per day to the worker; the study ends once they have."""

from __future__ import annotations

import io
import json
import shutil
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from ccong_testkit.observed import truncated_i24
from ccong_testkit.service import service_env, start_server, start_worker, wait_for
from ccong_testkit.study_days import STUDY_DAYS, make_day
from sqlalchemy import select

from ccong.db.models import Analysis
from ccong.db.session import session_scope

pytestmark = pytest.mark.service
STEPS = 30


def zipped(folder: Path) -> tuple[str, bytes, str]:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for p in sorted(folder.iterdir()):
            z.write(p, p.name)
    return (f"{folder.name}.zip", buf.getvalue(), "application/zip")


@pytest.fixture()
def stack(own_pg_url: str, redis_url: str, queue_name: str, tmp_path: Path) -> Iterator[tuple[httpx.Client, Any]]:
    # the worker's reaper must not take another test's silent attempts: a stale limit no test reaches
    env = service_env(own_pg_url, redis_url, queue_name, CCONG_HEARTBEAT_STALE_S="3600")
    server, base = start_server(env, tmp_path)
    worker = start_worker(env, "w-refine", tmp_path)
    with httpx.Client(base_url=base, timeout=30) as http:
        try:
            yield http, worker
        finally:
            worker.stop()
            server.stop()


def test_a_screened_study_refines_its_days_as_worker_jobs(stack: tuple[httpx.Client, Any], own_pg_url: str,
                                                          tmp_path: Path) -> None:
    http, worker = stack
    fields, params = truncated_i24(tmp_path / "src", steps=STEPS)
    real = tmp_path / "days" / "2022-11-30"
    shutil.copytree(fields, real)
    synthetic = make_day(STUDY_DAYS[2], tmp_path / "days", STEPS)
    for day in (real, synthetic):
        shutil.copyfile(params, day / "params.json")
    options = {"analysis": {"np": 10, "nc": 5, "fidelity": "screen"}, "refine": "threshold:100"}
    r = http.post("/api/v1/studies", files=[("days", zipped(real)), ("days", zipped(synthetic))],
                  data={"options": json.dumps(options)})
    assert r.status_code == 202, r.text
    study_id = r.json()["id"]

    def ended() -> dict[str, Any] | None:
        body: dict[str, Any] = http.get(f"/api/v1/studies/{study_id}").json()
        return body if body["summary"] is not None else None

    done = wait_for(ended, 600, "the study to end", 0.5)  # a guard against a hang, not a timing
    assert done["status"] == "succeeded", f"{done}\n{worker.log()}"
    assert all(d["status"] == "succeeded" and d["refined_status"] == "succeeded" for d in done["days"]), done["days"]
    refine = done["summary"]["refine"]
    assert refine["rule"] == "threshold:100" and refine["refined_days"] == 2 == refine["eligible_days"]
    for row in done["table"]:
        assert row["refined"] and row["fidelity"] == "full" and row["screen_controllable_congestion"] is not None
        assert row["controllable_congestion"] is not None and "failed" not in row["flags"]
    # four jobs, each run by the worker: two screens, then two full-fidelity ones made after the screens ended
    ids = [(d["analysis_id"], d["refined_analysis_id"]) for d in done["days"]]
    with session_scope(own_pg_url) as s:
        rows = {a.id: a for a in s.scalars(select(Analysis).where(Analysis.id.in_([i for p in ids for i in p])))}
        for screen_id, full_id in ids:
            screen, full = rows[screen_id], rows[full_id]
            assert screen.options["fidelity"] == "screen" and full.options["fidelity"] == "full"
            assert screen.worker and full.worker and screen.attempts == full.attempts == 1
            assert full.created_at >= max(rows[i].finished_at for i, _ in ids)  # type: ignore[type-var]
    csv = http.get(f"/api/v1/studies/{study_id}/report", params={"format": "csv"}).text
    assert "screen_controllable_congestion (fraction)" in csv.splitlines()[0]
