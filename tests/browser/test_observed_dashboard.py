"""An observed day in the dashboard, in headless Chromium against a real `ccong serve`: the upload refused
first (parameters for another segment count: the error sits beside the parameter input and names the
file), then stored; an analysis with a short horizon; the result shows the observed time-space panel
beside the modelled ones on one colour scale, the observed planner metrics, and follows the units switch."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import pytest
from ccong_testkit.browser import Server, shot
from ccong_testkit.observed import truncated_i24
from test_dashboard import RUN_TIMEOUT_MS, fill_short_options, wait_plot

pytestmark = pytest.mark.browser
OPTIONS = {"np": "20", "nc": "5"}  # 8 windows on the first 40 steps of the I-24 day (see tests/api/test_observed_uploads.py)
PANEL = "[data-testid=observed-upload]"


def test_observed_day_upload_and_result(page: Any, server: Server, tmp_path: Path) -> None:
    fields, params = truncated_i24(tmp_path / "day")
    files = [str(p) for p in sorted(fields.iterdir())]
    wrong = json.loads(params.read_text())
    wrong["segments"] = wrong["segments"][:12]
    bad_params = tmp_path / "i24-params-12.json"
    bad_params.write_text(json.dumps(wrong))

    # ---- refused: the parameters are for 12 segments, the fields have 14 ----
    page.goto("/#/corridors")
    page.wait_for_selector(f"{PANEL} h2:has-text('Upload an observed day')")
    page.set_input_files(f"{PANEL} input[name=observed]", files)
    assert page.locator(f"{PANEL} .file-list li").count() == len(files)
    page.set_input_files(f"{PANEL} input[name=params]", str(bad_params))
    page.click(f"{PANEL} button:has-text('Upload observed day')")
    err = page.wait_for_selector(f"{PANEL} .field:has(input[name=params]) .field-error")
    assert "i24-params-12.json" in err.inner_text() and "14 entries" in err.inner_text()
    assert page.get_attribute(f"{PANEL} input[name=params]", "aria-invalid") == "true"
    assert page.get_attribute(f"{PANEL} input[name=observed]", "aria-invalid") is None
    assert "14 entries" in page.locator(f"{PANEL} [role=alert]").inner_text()
    shot(page, "corridors-observed-error")

    # ---- stored: the corridor and its observed scenario ----
    page.set_input_files(f"{PANEL} input[name=params]", str(params))
    page.click(f"{PANEL} button:has-text('Upload observed day')")
    ok = page.wait_for_selector(f"{PANEL} .msg.ok")
    assert "14 segments" in ok.inner_text()
    assert page.locator(f"{PANEL} .field-error").count() == 0
    page.click(f"{PANEL} .msg.ok a:has-text('analyse it')")
    page.wait_for_selector('[name="options.np"]')
    assert page.is_checked("#src-stored")
    fill_short_options(page, OPTIONS)
    page.click("button:has-text('Start analysis')")
    page.wait_for_url(re.compile(r"#/analyses/[0-9a-f]+$"))

    # ---- the result: observed | without control | with control, one colour scale ----
    page.wait_for_selector("[data-metric=controllable_congestion] .v", timeout=RUN_TIMEOUT_MS)
    assert page.locator("#main .msg.error").count() == 0, page.locator("#main").inner_text()
    wait_plot(page, "[data-figure=time-space]")
    assert "observed" in page.locator("#ts-h").inner_text()
    ts = "[data-figure=time-space]"
    titles = page.locator(f"{ts} .annotation-text").all_text_contents()
    assert titles[:3] == ["observed", "without control", "with speed-limit control"], titles
    assert page.locator(f"{ts} .heatmaplayer .hm").count() == 3
    assert page.locator(f"{ts} .colorbar").count() == 1  # one scale for the three panels
    assert "km/h" in (page.locator(f"{ts} .colorbar").text_content() or "")
    observed_cells = page.locator("[data-testid=planner-metrics] td[data-tag=observed]")
    assert observed_cells.count() >= 5
    vht = page.locator("[data-testid=planner-metrics] tr[data-key='planner_metrics.vht_veh_h'] td[data-tag=observed]")
    assert re.fullmatch(r"[\d,.]+", vht.inner_text()), vht.inner_text()
    shot(page, "result-observed")

    # ---- US units: the observed panel is fetched again in mph, the metrics table in mph too ----
    with page.expect_response(lambda r: "figures/time-space" in r.url and "units=us" in r.url):
        page.check("#units-us")
    page.wait_for_function("() => document.querySelector('#ts-h + .hint').textContent.includes('(mi')")
    wait_plot(page, ts)
    page.wait_for_function(f"() => (document.querySelector('{ts} .colorbar') || {{}}).textContent?.includes('mph')")
    assert page.locator(f"{ts} .annotation-text").first.text_content() == "observed"
    speed_row = page.locator("[data-testid=planner-metrics] tr[data-key='planner_metrics.mean_speed_kmh']")
    assert "mph" in speed_row.inner_text()
    page.check("#units-metric")
    page.wait_for_function("() => document.querySelector('#ts-h + .hint').textContent.includes('(km')")
