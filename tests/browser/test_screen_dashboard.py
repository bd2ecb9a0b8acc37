"""The screening estimate in the dashboard (issue 30), in headless Chromium against a real `ccong serve`: the
form offers Full MPC (default) or the screen with its stated error from GET /meta; a short screened analysis
shows the "screen ± N points" badge on its headline with the basis as its title and a note, and the decision
chart draws it as an open marker under the legend entry "screen" with ± N as its error bar; a study run from the
form as a screen badges its screened days in the day table and the pair's sentence; a screened sweep's table badges
each value's CC."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import httpx
import pytest
from ccong_testkit.browser import Server, shot
from test_study_dashboard import PANEL, day_zips, fill_study_form

pytestmark = pytest.mark.browser

STEPS = 180  # Np 20 / Nc 5 screened: Np 30, Nc 15, 12 windows; the jam forms and the screen removes part of it
RUN_TIMEOUT_MS = 150_000


def test_a_screened_analysis_is_labelled_on_its_page_and_on_the_decision_chart(page: Any, server: Server) -> None:
    offered = {f["key"]: f for f in httpx.get(server.base + "/api/v1/meta", timeout=30).json()["fidelities"]}
    error = offered["screen"]["error_points"]
    page.goto("/#/new")
    select = page.wait_for_selector('select[name="options.fidelity"]')
    assert select.evaluate("el => el.value") == "full"  # the full MPC unless the planner picks the screen
    texts = page.locator('select[name="options.fidelity"] option').all_inner_texts()
    assert texts == ["Full MPC (default)", f"Screen (faster estimate, stated error ± {error:g} points)"], texts
    page.check("#src-builtin")
    page.fill('[name="peak_demand_veh_h"]', "5500")
    page.fill('[name="steps"]', str(STEPS))
    page.fill('[name="options.np"]', "20")
    page.fill('[name="options.nc"]', "5")
    page.select_option('select[name="options.fidelity"]', "screen")
    page.click("button:has-text('Start analysis')")
    page.wait_for_url(re.compile(r"#/analyses/[0-9a-f]+$"))
    analysis_id = page.url.rsplit("/", 1)[1]

    badge = page.wait_for_selector("[data-metric=controllable_congestion] [data-testid=screen-badge]",
                                   timeout=RUN_TIMEOUT_MS)
    a = httpx.get(f"{server.base}/api/v1/analyses/{analysis_id}", timeout=30).json()
    assert a["options"]["fidelity"] == "screen" and a["result"]["fidelity"] == "screen", a["options"]
    assert a["result"]["controllable_congestion"] > 0  # a case the screen controls, not a trivial zero
    assert badge.inner_text() == f"screen ± {a['result']['screen_error_points']:g} points"
    assert badge.get_attribute("title") == a["result"]["screen_error_basis"]
    note = page.locator("[data-testid=screen-note]")
    assert badge.get_attribute("aria-describedby") == note.get_attribute("id")
    assert "Screening estimate" in note.inner_text() and a["result"]["screen_error_basis"] in note.inner_text()
    assert "screen" in page.locator("#main p.muted").first.inner_text()  # the options line
    shot(page, "analysis-screen")

    page.goto("/#/portfolio")
    page.wait_for_selector("[data-figure=decision-chart] .js-plotly-plot", timeout=60_000)
    trace = page.evaluate("""(id) => {
        const t = document.querySelector('[data-figure=decision-chart] .js-plotly-plot').data
            .find((t) => (t.customdata || []).includes(id));
        const at = t.customdata.indexOf(id);
        return { name: t.name, symbol: t.marker.symbol, up: t.error_y.array[at], down: t.error_y.arrayminus[at] };
    }""", analysis_id)
    # "screen", or "<group>, screen" where the portfolio holds analyses of several groups (the other browser
    # tests' analyses share this database)
    name = trace.pop("name")
    assert name == "screen" or name.endswith(", screen"), name
    assert trace == {"symbol": "circle-open", "up": error, "down": error}, trace
    legend = page.locator("[data-figure=decision-chart] .legend text.legendtext")
    assert name in legend.all_text_contents(), legend.all_text_contents()  # SVG text: no inner text
    row = page.locator(f"tr:has(a[href='#/analyses/{analysis_id}'])")
    assert row.locator("[data-testid=screen-badge]").inner_text() == f"screen ± {error:g} points"
    shot(page, "portfolio-screen")


def test_a_screened_study_marks_its_screened_days(page: Any, server: Server, tmp_path: Path) -> None:
    """The study form's fidelity goes to every day; the day table badges the screened days, not the quiet one
    (CC 0 without an MPC is no estimate), and says screen among the flags."""
    fill_study_form(page, "I-24 westbound, screened", day_zips(tmp_path), fidelity="screen")
    page.click(f"{PANEL} button:has-text('Start study')")
    page.wait_for_url(re.compile(r"#/studies/[0-9a-f]+$"))
    study_id = page.url.rsplit("/", 1)[1]
    page.wait_for_selector("[data-testid=study-summary]", timeout=RUN_TIMEOUT_MS)
    table = httpx.get(f"{server.base}/api/v1/studies/{study_id}", timeout=30).json()["table"]
    screened = {r["date"] for r in table if r["fidelity"] == "screen"}
    assert screened and screened < {r["date"] for r in table}, table  # the quiet day is full
    for r in table:
        row = page.locator(f"[data-testid=study-days] tbody tr:has-text('{r['date']}')")
        badges = row.locator("[data-testid=screen-badge]")
        if r["date"] in screened:
            assert badges.inner_text() == f"screen ± {r['screen_error_points']:g} points"
            assert "screen" in row.inner_text().split("screen ±")[1]  # the flags column too
        else:
            assert badges.count() == 0
    # the pair of days of equal delay and different CC: each screened CC of it badged as in the day table
    pair = httpx.get(f"{server.base}/api/v1/studies/{study_id}", timeout=30).json()["summary"]["pair"]
    assert pair, "the study's two congested days make a pair"
    sentence = page.locator("[data-testid=pair-sentence]")
    by_date = {r["date"]: r for r in table}
    expected = [f"screen ± {by_date[d]['screen_error_points']:g} points" for d in pair["dates"]
                if by_date[d]["fidelity"] == "screen"]
    assert expected and sentence.locator("[data-testid=screen-badge]").all_inner_texts() == expected
    assert all(d in sentence.inner_text() for d in pair["dates"]), sentence.inner_text()
    shot(page, "study-screen")


def test_a_screened_sweep_badges_each_screened_value(page: Any, server: Server) -> None:
    """The sweep's table badges each screened value's CC, as the analyses list does."""
    r = httpx.post(f"{server.base}/api/v1/sweeps", timeout=30, json={
        "builtin": "synthetic-bottleneck", "steps": 40, "values": [5000, 5500],
        "options": {"np": 10, "nc": 5, "fidelity": "screen"}})
    assert r.status_code == 202, r.text
    sweep_id = r.json()["id"]
    page.goto(f"/#/sweeps/{sweep_id}")
    page.wait_for_selector("h1:has-text('Sweep of peak demand') + .badge.succeeded", timeout=RUN_TIMEOUT_MS)
    table = httpx.get(f"{server.base}/api/v1/sweeps/{sweep_id}", timeout=30).json()["table"]
    assert [r["fidelity"] for r in table] == ["screen", "screen"], table
    for r in table:
        row = page.locator(f"tr:has(a[href='#/analyses/{r['analysis_id']}'])")
        badge = row.locator("[data-testid=screen-badge]")
        assert badge.inner_text() == f"screen ± {r['screen_error_points']:g} points"
        assert badge.get_attribute("title")  # the stated error's basis
    shot(page, "sweep-screen")


def test_a_study_refined_from_the_form_shows_its_refined_day(page: Any, server: Server, tmp_path: Path) -> None:
    """The study form's refine rule goes with the screen (a rule that does not parse is refused on its field);
    the page follows the study until its refined day has run, then the day table shows that day's full-MPC run
    beside its screen and its full CC with the screened one, while the other congested day keeps its screen
    badge."""
    fill_study_form(page, "I-24 westbound, screened then refined", day_zips(tmp_path), fidelity="screen")
    refine = f'{PANEL} [name="options.refine"]'
    page.fill(refine, "best days")
    page.click(f"{PANEL} button:has-text('Start study')")
    page.wait_for_selector(f'{refine}[aria-invalid="true"]')
    assert "is not a refine rule" in page.locator(f"{PANEL} .field-error[data-for='options.refine']").inner_text()
    page.fill(refine, "top:1")
    page.click(f"{PANEL} button:has-text('Start study')")
    page.wait_for_url(re.compile(r"#/studies/[0-9a-f]+$"))
    study_id = page.url.rsplit("/", 1)[1]
    page.wait_for_selector("[data-testid=study-summary]", timeout=RUN_TIMEOUT_MS)
    body = httpx.get(f"{server.base}/api/v1/studies/{study_id}", timeout=30).json()
    assert body["options"]["refine"] == "top:1" and body["summary"]["refine"]["refined_days"] == 1
    (refined,) = [r for r in body["table"] if r["refined"]]
    row = page.locator(f"[data-testid=study-days] tbody tr:has-text('{refined['date']}')")
    assert row.locator("[data-testid=refined-status]").inner_text().strip() == "· full MPC succeeded"
    note = row.locator("[data-testid=refined-note]").inner_text().strip()
    assert note == f"(full MPC; screen {100 * refined['screen_controllable_congestion']:.1f} %)", note
    assert row.locator("[data-testid=screen-badge]").count() == 0  # its CC is the full MPC's
    for r in body["table"]:
        if r["fidelity"] == "screen":
            other = page.locator(f"[data-testid=study-days] tbody tr:has-text('{r['date']}')")
            assert other.locator("[data-testid=screen-badge]").count() == 1
            assert other.locator("[data-testid=refined-status]").count() == 0
    shot(page, "study-refined")
