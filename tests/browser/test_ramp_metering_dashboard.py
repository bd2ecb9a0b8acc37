"""Issue 13 in the dashboard (headless Chromium, a real `ccong serve`): the new-analysis form offers ramp
metering only where the scenario has a queued ramp, runs a short VSL + RM analysis of the built-in
synthetic merge with the full-horizon bound and ramp rules, and the result page shows the emissions table,
the bound report, the ramp-queue figure with its limit and the metering-rate field beside the speed limits."""

from __future__ import annotations

from typing import Any

import httpx
import pytest
from ccong_testkit.browser import Server, shot

pytestmark = pytest.mark.browser

STEPS = 100  # into the peak (steps 19..198): the ramp queues and metering acts
MAX_QUEUE = 15
RUN_TIMEOUT_MS = 150_000
FIGURE_TIMEOUT_MS = 60_000


def _plot_traces(page: Any, figure: str) -> list[dict[str, Any]]:
    selector = f'[data-figure="{figure}"]'
    page.wait_for_selector(f"{selector} .js-plotly-plot, {selector} .msg.error", timeout=FIGURE_TIMEOUT_MS)
    assert page.locator(f"{selector} .msg.error").count() == 0, page.locator(selector).inner_text()
    return page.evaluate(  # type: ignore[no-any-return]
        f"() => document.querySelector('{selector} .js-plotly-plot').data.map(t => ({{name: t.name, meta: t.meta || null, y: t.y ? Array.from(t.y) : null}}))")


def test_vsl_and_ramp_metering_from_the_form(page: Any, server: Server) -> None:
    page.goto("/#/new")
    page.check("#src-builtin")
    page.select_option("#builtin-sel", "synthetic-bottleneck")
    assert page.is_disabled("#iv-rm")  # no queued ramp on the bottleneck: RM is offered with a hint
    assert "no on-ramp with a capacity" in page.inner_text("#iv-rm-hint")
    page.select_option("#builtin-sel", "synthetic-merge")
    assert page.is_enabled("#iv-rm")
    assert page.input_value('[name="peak_demand_veh_h"]') == "1200"
    page.check("#iv-rm")
    page.check("#iv-bound")
    page.fill('[name="steps"]', str(STEPS))
    page.fill('[name="options.np"]', "20")
    page.fill('[name="options.nc"]', "5")
    page.fill('[name="options.ramp_metering.min_rate_veh_h"]', "200")
    page.fill('[name="options.ramp_metering.max_queue_veh"]', str(MAX_QUEUE))
    for box in page.locator('input[name="options.controllers"]').all():
        box.uncheck()  # the deployable controllers have their own test; keep this run short
    page.fill('[name="label"]', "merge: VSL + ramp metering")
    page.locator("[data-fieldset=interventions]").scroll_into_view_if_needed()
    shot(page, "new-analysis-ramp-metering")
    page.click("button:has-text('Start analysis')")
    page.wait_for_url("**/#/analyses/*")
    aid = page.url.rsplit("/", 1)[1]

    page.wait_for_selector("[data-panel=emissions]", timeout=RUN_TIMEOUT_MS)
    a = httpx.get(f"{server.base}/api/v1/analyses/{aid}", timeout=30).json()
    s = a["result"]
    assert a["options"]["interventions"] == ["vsl", "rm"] and a["options"]["bound"] == "full-horizon"
    assert a["options"]["ramp_metering"]["max_queue_veh"] == MAX_QUEUE

    table = page.locator("[data-testid=emissions]")
    assert table.locator("tbody tr").count() == len(s["measures"])
    co2 = f"{100 * s['measures']['co2']['controllable']:.1f} %"
    shown = table.locator("[data-share=co2]").inner_text().replace("\u2212", "-").replace("\u00a0", " ")
    assert shown.replace(",", "") == co2, (shown, co2)
    assert "kg" in table.locator("[data-measure=co2]").inner_text()

    bound = page.locator("[data-panel=bound]")
    assert f"{100 * s['bound']['full_horizon']:.1f}" in bound.locator('[data-key="bound.full_horizon"] td').inner_text().replace("\u2212", "-")
    assert "pp" in bound.locator('[data-key="bound.gap_pp"]').inner_text()
    stopped = bound.locator('[data-key="bound.limit_stopped_a_solve"] td').inner_text().strip()
    assert stopped == ("yes: raise max_iter or max_cpu_s" if s["bound"]["limit_stopped_a_solve"] else "no")
    assert "upper bound" in bound.locator("[data-testid=upper-bound-note]").inner_text()

    # VSL alone, RM alone and both: one row per MPC the analysis ran, then no control, the reported one marked
    rows = page.locator("[data-testid=candidates] tbody tr")
    assert rows.count() == len(s["candidates"]) == 4
    assert "no control" in rows.nth(3).inner_text()
    for c in s["candidates"]:
        row = page.locator(f'[data-testid=candidates] tr[data-candidate="{c["label"]}"]')
        assert f"{100 * c['controllable']['tts']:.1f}" in row.inner_text().replace("\u2212", "-").replace(",", "")
        assert ("reported" in row.inner_text()) == c["chosen"]

    ramp = _plot_traces(page, "ramp-queues")
    limit = [t for t in ramp if t["meta"] == "max-queue"]
    assert len(limit) == 1 and set(limit[0]["y"]) == {MAX_QUEUE}
    assert any(t["name"].endswith("metering rate") for t in ramp)
    fields = _plot_traces(page, "control-fields")
    assert [t["name"] for t in fields] == ["Speed limits", "Ramp metering rates"]
    page.locator("[data-panel=ramps]").scroll_into_view_if_needed()
    shot(page, "result-ramp-metering")
