"""The embedded default: `ccong serve` with no environment (SQLite ./ccong.db, jobs in a local pool)."""

from __future__ import annotations

import os
from pathlib import Path

import httpx
import pytest
from ccong_testkit.egress import Server
from ccong_testkit.service import SHORT_OPTIONS, SHORT_STEPS, poll_analysis, start_server, wait_for

from ccong.analysis.options import AnalysisOptions
from ccong.builtin import synthetic_bottleneck

pytestmark = pytest.mark.service


def test_embedded_default_on_sqlite(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if not k.startswith("CCONG_")}
    env["PYTHONUNBUFFERED"] = "1"
    server, base = start_server(env, tmp_path, cwd=tmp_path)
    try:
        with httpx.Client(base_url=base, timeout=30) as http:
            health = http.get("/healthz").json()
            assert health["mode"] == "embedded" and health["database"]["dialect"] == "sqlite"
            assert health["broker"]["kind"] == "embedded"
            assert (tmp_path / "ccong.db").is_file()
            r = http.post("/api/v1/analyses", json={"builtin": "synthetic-bottleneck", "peak_demand_veh_h": 5500,
                                                    "steps": SHORT_STEPS, "options": SHORT_OPTIONS})
            assert r.status_code == 202 and r.json()["status"] == "queued"
            url = r.json()["url"]
            a = poll_analysis(http, url)
            assert a["status"] == "succeeded", f"{a}\n{server.log()}"
            fig = http.get(url + "/figures/speed-limits?units=us")
            assert fig.status_code == 200 and fig.json()["data"]
            assert http.get("/api/v1/decision-chart").status_code == 200
    finally:
        server.stop()
    assert "no API keys" in server.log()

    from ccong.analysis.engine import run_analysis

    direct = run_analysis(synthetic_bottleneck(5500, steps=SHORT_STEPS), AnalysisOptions(**SHORT_OPTIONS))
    assert a["result"]["controllable_congestion"] == direct.summary["controllable_congestion"]

    # a restart finds the same database: the result is still there, and keys are enforced on request
    server, base = start_server(env, tmp_path, cwd=tmp_path, extra=["--require-keys"])
    try:
        with httpx.Client(base_url=base, timeout=30) as http:
            assert http.get(url).status_code == 401
    finally:
        server.stop()
    server, base = start_server(env, tmp_path, cwd=tmp_path)
    try:
        with httpx.Client(base_url=base, timeout=30) as http:
            again = http.get(url).json()
            assert again["status"] == "succeeded" and again["result"] == a["result"]
    finally:
        server.stop()


def test_agency_keys_scope_the_embedded_service(tmp_path: Path) -> None:
    import subprocess

    from ccong_testkit.service import ccong_command

    env = {k: v for k, v in os.environ.items() if not k.startswith("CCONG_")}
    made = subprocess.run([*ccong_command(), "agency", "create", "county-dot"], env=env, cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)
    assert made.returncode == 0, made.stderr
    key = made.stdout.strip()  # the key alone on stdout: KEY=$(ccong agency create NAME)
    assert key.startswith("ccg_") and "\n" not in key, made.stdout
    again = subprocess.run([*ccong_command(), "agency", "create", "county-dot"], env=env, cwd=tmp_path,
                           capture_output=True, text=True, timeout=120)
    assert again.returncode == 1 and "exists already" in again.stderr
    server, base = start_server(env, tmp_path, cwd=tmp_path, extra=["--require-keys"])
    try:
        with httpx.Client(base_url=base, timeout=30) as http:
            assert http.get("/api/v1/corridors").status_code == 401
            assert http.get("/healthz").status_code == 200
            auth = {"Authorization": f"Bearer {key}"}
            r = http.post("/api/v1/analyses", headers=auth, json={"builtin": "synthetic-bottleneck",
                                                                  "steps": SHORT_STEPS, "options": SHORT_OPTIONS})
            assert r.status_code == 202
            assert http.get(r.json()["url"], headers=auth).status_code == 200
            assert http.get(r.json()["url"], headers={"Authorization": "Bearer ccg_wrong"}).status_code == 401
            assert http.post(r.json()["url"] + "/cancel", headers=auth).status_code == 200
    finally:
        server.stop()
    assert "API keys required" in server.log()


def test_serve_sends_webhooks_only_where_the_operator_allows(tmp_path: Path) -> None:
    """`ccong serve` with CCONG_WEBHOOK_ALLOW=127.0.0.1 says so at start-up and delivers to a receiver there (the
    system's resolver reads the address; no DNS); without it the same callback_url is a 422."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("CCONG_")}
    receiver = Server()
    hook = f"http://127.0.0.1:{receiver.port}/hook"
    body = {"builtin": "synthetic-bottleneck", "steps": SHORT_STEPS, "options": SHORT_OPTIONS, "callback_url": hook}
    try:
        server, base = start_server({**env, "CCONG_WEBHOOK_ALLOW": "127.0.0.1"}, tmp_path, cwd=tmp_path)
        try:
            with httpx.Client(base_url=base, timeout=30) as http:
                r = http.post("/api/v1/analyses", json=body)
                assert r.status_code == 202, r.text
                url = r.json()["url"]
                assert http.post(url + "/cancel").status_code == 200
                poll_analysis(http, url)
                webhook = wait_for(lambda: (w := http.get(url + "/webhooks").json())["state"] == "delivered" and w,
                                   30, "the webhook to be delivered")
                assert [(d["ok"], d["status_code"]) for d in webhook["items"]] == [(True, 204)]
                r = http.post("/api/v1/analyses", json={**body, "callback_url": f"http://[::1]:{receiver.port}/"})
                assert r.status_code == 422 and "::1 is a loopback address" in r.json()["errors"][0]["message"]
        finally:
            server.stop()
        assert "ccong serve: webhooks may also reach 127.0.0.1/32 (CCONG_WEBHOOK_ALLOW)" in server.log()
        assert len(receiver.got) == 1 and receiver.got[0][0] == "/hook"

        server, base = start_server(env, tmp_path, cwd=tmp_path)  # the default: the allow list is off
        try:
            with httpx.Client(base_url=base, timeout=30) as http:
                r = http.post("/api/v1/analyses", json=body)
                assert r.status_code == 422 and r.json()["errors"][0]["field"] == "callback_url"
                assert "127.0.0.1 is a loopback address" in r.json()["errors"][0]["message"]
        finally:
            server.stop()
        assert "webhooks may also reach" not in server.log()
        assert len(receiver.got) == 1
    finally:
        receiver.close()
