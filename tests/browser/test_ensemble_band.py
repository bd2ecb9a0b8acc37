"""An ensemble's controllable congestion as a band on the dashboard (issue 29): two members of the short I-24
day uploaded, one analysis per member as an ensemble sweep, and the sweep page shows the range the API gives."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import httpx
import pytest
from fixtures.browser import Server, shot
from fixtures.observed import truncated_i24

pytestmark = pytest.mark.browser


def _upload(server: Server, fields: Path, params: dict[str, Any], name: str) -> str:
    files = [("observed", (p.name, p.read_bytes(), "application/octet-stream")) for p in sorted(fields.iterdir())]
    files.append(("params", (f"{name}.json", json.dumps(params).encode(), "application/json")))
    r = httpx.post(server.base + "/api/v1/corridors", files=files, timeout=60)
    assert r.status_code == 201, r.text
    return str(r.json()["scenario_id"])


def test_an_ensemble_sweep_shows_its_cc_band(page: Any, server: Server, tmp_path: Path) -> None:
    fields, params_path = truncated_i24(tmp_path / "day")
    shipped = json.loads(params_path.read_text())
    other = {**shipped, "segments": [{**s, "rho_cr_veh_km_lane": 0.97 * s["rho_cr_veh_km_lane"]}
                                     for s in shipped["segments"]]}
    ids = [_upload(server, fields, shipped, "member-00"), _upload(server, fields, other, "member-03")]
    r = httpx.post(server.base + "/api/v1/sweeps", timeout=30, json={
        "parameter": "ensemble_member", "scenario_ids": ids, "values": [0, 3], "options": {"np": 10, "nc": 5}})
    assert r.status_code == 202, r.text
    sweep_id = r.json()["id"]
    deadline = time.monotonic() + 300
    while (sw := httpx.get(f"{server.base}/api/v1/sweeps/{sweep_id}", timeout=30).json())["status"] != "succeeded":
        assert sw["status"] in ("queued", "running") and time.monotonic() < deadline, sw
        time.sleep(1)
    band = sw["controllable_congestion_range"]
    page.goto(f"/#/sweeps/{sweep_id}")
    text = page.wait_for_selector("[data-testid=cc-range]").inner_text()
    assert f"{100 * band['min']:.1f}–{100 * band['max']:.1f} %" in text and "over 2 members" in text, text
    assert page.locator("#main table tbody tr").count() == 2
    # a member's result page: the band beside the headline number and the members' table (issue 29)
    member = band["members"][0]
    page.goto(f"/#/analyses/{member['analysis_id']}")
    card = page.wait_for_selector("[data-testid=cc-band]").inner_text()
    assert f"range {100 * band['min']:.1f}–{100 * band['max']:.1f} % over 2 fits" in card, card
    members = page.locator("[data-testid=cc-range-members] table tbody tr")
    assert members.count() == 2
    assert f"{100 * member['controllable_congestion']:.1f} %" in members.first.inner_text()
    shot(page, "analysis-ensemble-band")
    # the form offers no ensemble sweep: its members come from uploads, not from a list of values
    page.goto("/#/sweeps")
    page.wait_for_selector("h1:has-text('Sweeps')")
    assert page.locator("select[name=parameter] option[value=ensemble_member]").count() == 0
    shot(page, "sweep-ensemble-band")
