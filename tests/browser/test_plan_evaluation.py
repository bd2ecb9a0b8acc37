"""Issue 12 in the dashboard (headless Chromium, a real `ccong serve`): an analysis run with the deployable
controllers shows MPC | each controller with delays and realizable shares; from it, an agency uploads its
own plan CSV and sees the plan's delay, its share and its time-space diagram beside the MPC's. A refused
plan names the fix."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from ccong_testkit.browser import Server, shot
from ccong_testkit.scenarios import jammed

pytestmark = pytest.mark.browser

STEPS = 30


def _succeeded_analysis(server: Server) -> tuple[str, str, dict[str, Any]]:
    scenario = jammed(steps=STEPS)
    r = httpx.post(server.base + "/api/v1/corridors", json=json.loads(scenario.model_dump_json()), timeout=30)
    assert r.status_code == 201, r.text
    sid = r.json()["scenario_id"]
    r = httpx.post(server.base + "/api/v1/analyses", timeout=30, json={"scenario_id": sid, "label": "plan check", "options": {
        "np": 20, "nc": 5, "controllers": ["mtfc", "thresholds"], "posting": {"hold_steps": 5}}})
    assert r.status_code == 202, r.text
    aid = r.json()["id"]
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline:
        a = httpx.get(f"{server.base}/api/v1/analyses/{aid}", timeout=30).json()
        if a["status"] in ("succeeded", "failed", "cancelled"):
            break
        time.sleep(0.5)
    assert a["status"] == "succeeded", a
    return sid, aid, a["result"]


def _share_text(v: float | None) -> str:
    return "–" if v is None else f"{100 * v:.0f} %"


def test_controllers_and_an_agency_plan_beside_the_mpc(page: Any, server: Server, tmp_path: Path) -> None:
    sid, aid, result = _succeeded_analysis(server)
    page.goto(f"/#/analyses/{aid}")
    panel = page.locator("[data-panel=comparison]")
    panel.wait_for(timeout=60_000)
    for name, c in result["controllers"].items():
        row = panel.locator(f"[data-row=controller-{name}]")
        assert row.count() == 1
        assert row.locator(f"[data-share=controller-{name}]").inner_text().replace("\u2212", "-") == _share_text(
            c["realizable_share"]).replace("\u2212", "-")
    assert panel.locator("[data-row=mpc] [data-share=mpc]").inner_text() == "100 %"

    page.click("a[data-action=plan]")
    page.wait_for_selector("[data-form=plan]")
    plan = np.full((STEPS, 15), 150.0)
    plan[3:25, :8] = 60.0
    good = tmp_path / "agency-plan.csv"
    good.write_text("\n".join(",".join(f"{x:g}" for x in row) for row in plan) + "\n")
    bad = tmp_path / "short-plan.csv"
    bad.write_text("\n".join(",".join(f"{x:g}" for x in row) for row in plan[:-3]) + "\n")

    page.set_input_files("#plan-file", str(bad))
    page.click("[data-form=plan] button[type=submit]")
    alert = page.locator("[data-form=plan] .msg.error")
    alert.wait_for()
    assert f"must be {STEPS} rows (steps) x 15 columns" in alert.inner_text()

    page.set_input_files("#plan-file", str(good))
    page.click("[data-form=plan] button[type=submit]")
    page.wait_for_selector("[data-figure=plan-time-space] .js-plotly-plot", timeout=60_000)
    with open(good, "rb") as f:
        expected = httpx.post(f"{server.base}/api/v1/scenarios/{sid}/evaluations", timeout=60,
                              files={"file": ("agency-plan.csv", f, "text/csv")}).json()
    table = page.locator("[data-panel=comparison]")
    assert table.locator("[data-row=plan] [data-share=plan]").inner_text().replace("\u2212", "-") == _share_text(
        expected["realizable_share"]).replace("\u2212", "-")
    assert f"{expected['delay_veh_h']:.1f}" in table.locator("[data-row=plan]").inner_text()
    assert table.locator("[data-row^=controller-]").count() == 2  # the analysis's controllers beside the plan
    assert page.locator("[data-figure=plan-time-space] .heatmaplayer, [data-figure=plan-time-space] .hm").count() >= 1
    shot(page, "plan-evaluation")
