"""A planner's session in the dashboard, in headless Chromium against a real `ccong serve`:
upload a corridor (a refused one first: the error sits on the row it names), open its schematic, run the
built-in synthetic bottleneck with a short horizon and watch the progress move, read the result, find it
on the decision chart, switch to US units, run a small sweep, cancel a long analysis."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import httpx
import pytest
from ccong_testkit.browser import Server, shot

from ccong.builtin import synthetic_bottleneck

pytestmark = pytest.mark.browser

STEPS = 40  # the uploaded corridor and the sweep: a few windows each
RUN_STEPS = 240  # the watched analysis: enough windows (48 at Nc = 5) to see the progress bar move
RUN_OPTIONS = {"np": "20", "nc": "5"}  # ~10 s; Np = 20 already finds some controllable congestion here
SHORT = {"np": "10", "nc": "5"}
FIGURE_TIMEOUT_MS = 60_000
RUN_TIMEOUT_MS = 150_000


def scenario_file(tmp_path: Path, name: str, broken: bool = False, zone_outside: bool = False) -> Path:
    body: dict[str, Any] = json.loads(synthetic_bottleneck(5500, steps=STEPS).model_dump_json())
    body["name"] = name
    if broken:
        body["segments"][3]["tau_s"] = -1.0
    if zone_outside:
        body["control_zone"]["last_segment"] = 99
    path = tmp_path / f"{name}.json"
    path.write_text(json.dumps(body))
    return path


def wait_plot(page: Any, selector: str) -> None:
    """Wait until the figure is drawn; fail at once with the service's message where it could not load."""
    page.wait_for_selector(f"{selector} .js-plotly-plot, {selector} .msg.error", timeout=FIGURE_TIMEOUT_MS)
    assert page.locator(f"{selector} .msg.error").count() == 0, page.locator(selector).inner_text()


def fill_short_options(page: Any, options: dict[str, str] = SHORT) -> None:
    for key, value in options.items():
        page.fill(f'[name="options.{key}"]', value)


def watch_progress(page: Any) -> None:
    """Record every text the progress line shows (the page is one document across hash routes)."""
    page.evaluate("""() => {
        window.__seen = [];
        new MutationObserver(() => {
            const el = document.querySelector('[data-testid=windows]');
            if (el && window.__seen[window.__seen.length - 1] !== el.textContent) window.__seen.push(el.textContent);
        }).observe(document.body, {subtree: true, childList: true, characterData: true});
    }""")


def test_planner_session(page: Any, server: Server, tmp_path: Path) -> None:
    api = httpx.Client(base_url=server.base, timeout=30)

    # ---- corridors: a refused upload shows the error on the segment row it names ----
    page.goto("/#/corridors")
    page.wait_for_selector("h1:has-text('Corridors')")
    page.set_input_files("#main form input[name=file]", str(scenario_file(tmp_path, "broken", broken=True)))
    page.click("button:has-text('Upload corridor')")
    row_error = page.wait_for_selector("tr.bad .row-error")
    assert "segment 3" in row_error.inner_text() and "tau_s" in row_error.inner_text()
    assert page.locator("td.bad").count() >= 1
    assert "segments[3].tau_s" in page.locator("[role=alert]").first.inner_text()
    shot(page, "corridors-upload-error")
    # ... and an error of the control zone next to the control zone
    page.set_input_files("#main form input[name=file]", str(scenario_file(tmp_path, "zone", zone_outside=True)))
    page.click("button:has-text('Upload corridor')")
    zone_error = page.wait_for_selector("[data-field=control_zone] .field-error")
    assert "outside the corridor" in zone_error.inner_text()

    page.set_input_files("#main form input[name=file]", str(scenario_file(tmp_path, "I-bottleneck test corridor")))
    page.wait_for_selector("#main svg[role=img]")  # the preview's schematic
    page.click("button:has-text('Upload corridor')")
    ok = page.wait_for_selector(".msg.ok")
    assert "Stored corridor" in ok.inner_text()
    page.wait_for_selector("table a:has-text('I-bottleneck test corridor')")
    shot(page, "corridors")

    # ---- the corridor's page: schematic with the control zone, lengths in km ----
    page.click("table a:has-text('I-bottleneck test corridor')")
    page.wait_for_selector("h1:has-text('I-bottleneck test corridor')")
    schem = page.locator("[data-testid=schematic] svg")
    assert "control zone" in schem.inner_html() and "lane drop" in schem.inner_html()
    assert "length (km)" in page.locator("#main").inner_text()
    shot(page, "corridor")

    # ---- new analysis: the built-in synthetic bottleneck with a short horizon ----
    page.goto("/#/new")
    page.wait_for_selector('[name="options.np"]')
    assert page.locator("text=default 40 steps").count() == 1  # defaults are shown
    page.check("#src-builtin")
    page.fill('[name="peak_demand_veh_h"]', "5500")
    page.fill('[name="steps"]', str(RUN_STEPS))
    fill_short_options(page, RUN_OPTIONS)
    shot(page, "new-analysis")
    watch_progress(page)
    page.click("button:has-text('Start analysis')")
    page.wait_for_url(re.compile(r"#/analyses/[0-9a-f]+$"))
    analysis_id = page.url.rsplit("/", 1)[1]
    page.wait_for_function(
        "() => (window.__seen || []).some(t => /windows [1-9]/.test(t)) || document.querySelector('.cards, .msg.error')",
        timeout=RUN_TIMEOUT_MS,
    )
    assert page.locator("#main .msg.error").count() == 0, f"{page.locator('#main').inner_text()}\n{server.log()}"
    shot(page, "analysis-progress")

    # ---- the result ----
    cc_card = page.wait_for_selector("[data-metric=controllable_congestion] .v", timeout=RUN_TIMEOUT_MS)
    seen = page.evaluate("() => window.__seen")
    done = [tuple(map(int, m.groups())) for t in seen if (m := re.search(r"windows (\d+) / (\d+)", t))]
    assert any(0 < d < n for d, n in done), f"the progress bar never showed a partial run: {seen}"
    assert [d for d, _ in done] == sorted(d for d, _ in done), seen
    result = api.get(f"/api/v1/analyses/{analysis_id}").json()
    assert result["status"] == "succeeded"
    assert cc_card.inner_text().startswith(f"{result['result']['controllable_congestion'] * 100:.1f}")
    for metric in ("uncontrolled_tts", "controlled_tts", "delay_per_vehicle", "minutes_saved"):
        assert page.locator(f"[data-metric={metric}] .v").inner_text() != "–", metric
    with page.expect_download() as dl:
        page.click("button:has-text('Download CSV')")
    assert "controllable congestion" in Path(dl.value.path()).read_text()
    wait_plot(page, "[data-figure=time-space]")
    wait_plot(page, "[data-figure=speed-limits]")
    assert "distance (km" in page.locator("#ts-h + .hint").inner_text()
    shot(page, "result")

    # ---- units: US customary changes the labels and refetches the figures ----
    with page.expect_response(lambda r: "figures/time-space" in r.url and "units=us" in r.url):
        page.check("#units-us")
    page.wait_for_function("() => document.querySelector('#ts-h + .hint').textContent.includes('(mi')")
    wait_plot(page, "[data-figure=time-space]")
    assert "mph" in page.locator("[data-key='constraints.min_speed_limit_kmh']").inner_text()
    shot(page, "result-us")
    page.check("#units-metric")
    page.wait_for_function("() => document.querySelector('#ts-h + .hint').textContent.includes('(km')")

    # ---- portfolio: the decision chart has the point; clicking it opens the result ----
    page.goto("/#/portfolio")
    wait_plot(page, "[data-figure=decision-chart]")
    page.wait_for_selector(f"table a[href='#/analyses/{analysis_id}']")
    points = page.locator("[data-figure=decision-chart] .scatterlayer .point")
    assert points.count() >= 1
    shot(page, "portfolio")
    box = points.first.bounding_box()
    assert box is not None
    page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    page.wait_for_url(re.compile(rf"#/analyses/{analysis_id}$"))
    page.wait_for_selector("[data-metric=controllable_congestion] .v")


def test_sweep_and_cancel(page: Any, server: Server) -> None:
    # ---- a peak-demand sweep of two short analyses: table, delay bars, sensitivity curves ----
    page.goto("/#/sweeps")
    page.wait_for_selector("h1:has-text('Sweeps')")
    page.fill("#sweep-values", "5000, 6000")
    page.fill('[name="steps"]', str(STEPS))
    page.click("summary:has-text('Options of every analysis')")
    fill_short_options(page)
    page.click("button:has-text('Start sweep')")
    page.wait_for_url(re.compile(r"#/sweeps/[0-9a-f]+$"))
    page.wait_for_selector("h1 + .badge.succeeded", timeout=RUN_TIMEOUT_MS)
    wait_plot(page, "[data-figure=delay-bars]")
    wait_plot(page, "[data-figure=sensitivity]")
    assert page.locator("#main table tbody tr").count() == 2
    shot(page, "sweep")
    page.check("#units-us")
    page.wait_for_selector("[data-figure=sensitivity] .js-plotly-plot")
    page.check("#units-metric")
    page.goto("/#/sweeps")
    page.wait_for_selector("table a:has-text('Peak demand')")
    shot(page, "sweeps")

    # ---- a long analysis, cancelled while it runs ----
    page.goto("/#/new")
    page.check("#src-builtin")
    page.fill('[name="steps"]', "720")
    fill_short_options(page)
    page.click("button:has-text('Start analysis')")
    page.wait_for_url(re.compile(r"#/analyses/[0-9a-f]+$"))
    page.wait_for_function(
        "() => /windows [1-9]/.test((document.querySelector('[data-testid=windows]') || {}).textContent || '')",
        timeout=RUN_TIMEOUT_MS,
    )
    page.click("button:has-text('Cancel analysis')")
    page.wait_for_selector(".msg.warn:has-text('Cancelled')", timeout=RUN_TIMEOUT_MS)
    assert page.locator(".badge.cancelled").count() == 1

    page.goto("/#/analyses")
    page.wait_for_selector("table .badge.cancelled")
    shot(page, "analyses")


def test_the_service_serves_plotly_js(server: Server) -> None:
    """From a fresh clone the dashboard's figures need plotly.js at /vendor/plotly.min.js (the copy inside
    the installed plotly package); the other tests fall back to a copy of frontend/ that holds it."""
    if server.frontend_copy:
        pytest.fail("GET /vendor/plotly.min.js answers 404: the service must serve plotly.js "
                    "(plotly/package_data/plotly.min.js) there, before the dashboard's static mount at /")
    r = httpx.get(server.base + "/vendor/plotly.min.js", timeout=30)
    assert r.status_code == 200 and "plotly" in r.text[:400].lower()
