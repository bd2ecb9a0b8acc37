"""An observed day end to end: uploaded as a zip with its parameters to a real `ccong serve` (the embedded
default: SQLite, the local process pool), analysed with a short horizon; the stored result has the observed
time-space panel and the same controllable congestion as `ccong run --observed DIR --params P.json --json`."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import httpx
import pytest
from ccong_testkit.observed import truncated_i24, zip_bytes
from ccong_testkit.service import poll_analysis, start_server

pytestmark = pytest.mark.service
OPTIONS = {"np": 20, "nc": 5}  # see tests/api/test_observed_uploads.py


def test_observed_day_through_the_service_equals_ccong_run(tmp_path: Path) -> None:
    fields, params = truncated_i24(tmp_path / "day")
    env = {k: v for k, v in os.environ.items() if not k.startswith("CCONG_")}
    env["PYTHONUNBUFFERED"] = "1"
    work = tmp_path / "serve"
    work.mkdir()
    server, base = start_server(env, work, cwd=work)
    try:
        with httpx.Client(base_url=base, timeout=60) as http:
            r = http.post("/api/v1/corridors", files=[
                ("observed", ("i24-8am.zip", zip_bytes(fields, folder="i24-8am"), "application/zip")),
                ("params", ("params.json", params.read_bytes(), "application/json"))])
            assert r.status_code == 201, r.text
            r = http.post("/api/v1/analyses", json={"scenario_id": r.json()["scenario_id"], "options": OPTIONS})
            assert r.status_code == 202, r.text
            url = r.json()["url"]
            a = poll_analysis(http, url)
            assert a["status"] == "succeeded", f"{a}\n{server.log()}"
            assert "observed" in a["result"]["planner_metrics"]
            fig = http.get(url + "/figures/time-space").json()
            titles = [x["text"] for x in fig["layout"]["annotations"]]
            assert [t["type"] for t in fig["data"]].count("heatmap") == 3 and titles[0] == "observed"
    finally:
        server.stop()

    exe = Path(sys.executable).with_name("ccong")
    cli = subprocess.run([str(exe), "run", "--observed", str(fields), "--params", str(params), "--np", "20",
                          "--nc", "5", "--json", "--quiet"], capture_output=True, text=True, timeout=600)
    assert cli.returncode == 0, cli.stderr[-3000:]
    direct = json.loads(cli.stdout.strip().splitlines()[-1])
    assert a["result"]["controllable_congestion"] == direct["controllable_congestion"]
    assert a["result"]["planner_metrics"]["observed"] == pytest.approx(direct["planner_metrics"]["observed"])
