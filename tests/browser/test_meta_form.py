"""Issue 32 in the dashboard (headless Chromium, a real `ccong serve`): the new-analysis form's controls,
their settings and the measures come from GET /api/v1/meta alone. The JS names none of them; a /meta
answer with one more control and one more measure (intercepted) puts them on the form, and the form's
request carries what was chosen, under each control's options key."""

from __future__ import annotations

import json
import re
from typing import Any

import httpx
import pytest
from ccong_testkit.browser import REPO, Server

pytestmark = pytest.mark.browser

JS = REPO / "frontend" / "js"


def test_the_js_names_no_control_measure_or_figure_list() -> None:
    text = {p.name: p.read_text() for p in JS.rglob("*.js")}
    for name, src in text.items():
        for pattern in (r"'co2'", r"\bnox\b", r"'iv-rm'", r"'iv-vsl'", r"value: 'rm'", r"value: 'vsl'",
                        r"ramp_metering\.", r"MEASURE_CHOICES", r"FIGURE_LABELS", r"constraints\.hold_steps'\)",
                        r"'min_speed_limit_kmh', 'max_spatial_step_kmh'"):
            assert not re.search(pattern, src), (name, pattern)


def test_the_form_is_built_from_meta(page: Any, server: Server) -> None:
    real = httpx.get(f"{server.base}/api/v1/meta", timeout=30).json()
    extra = json.loads(json.dumps(real))
    shoulder = {**real["controls"][1], "key": "sl", "choice": "Shoulder lane", "short": "SL", "phrase": "a shoulder lane",
                "axis": "zone", "options_key": "shoulder_lane", "enters": "opens a shoulder lane",
                "settings": [{**real["controls"][1]["settings"][0], "options_key": "shoulder_lane", "field": "open_share",
                              "label": "Share of time open", "path": "shoulder_lane.open_share", "control": "sl"}]}
    extra["controls"].append(shoulder)
    extra["measures"].append({**real["measures"][0], "key": "noise", "label": "Road noise"})

    def fake(route: Any) -> None:
        route.fulfill(status=200, content_type="application/json", body=json.dumps(extra))

    page.route("**/api/v1/meta", fake)
    page.goto("/#/new")
    page.wait_for_selector("[data-fieldset=interventions]")
    boxes = page.eval_on_selector_all('input[name="options.interventions"]', "els => els.map(e => e.value)")
    assert boxes == [c["key"] for c in extra["controls"]]
    choices = page.eval_on_selector_all('select[name="options.measure"] option', "els => els.map(e => e.value)")
    assert choices == [m["key"] for m in extra["measures"] if m["objective"]]
    assert "Shoulder lane" in page.inner_text("[data-fieldset=interventions]")
    # the paper's operational constraints (options.constraints) are /meta's settings too
    named = page.eval_on_selector_all('input[name^="options.constraints."]', "els => els.map(e => e.name)")
    assert named == [f"options.constraints.{s['field']}" for s in extra["constraints"] if s["options_key"] == "constraints"]
    page.check("#iv-sl")
    page.fill('[name="options.shoulder_lane.open_share"]', "3")
    page.select_option('select[name="options.measure"]', "noise")
    page.fill('[name="steps"]', "10")
    with page.expect_request(lambda r: r.url.endswith("/api/v1/analyses") and r.method == "POST") as sent:
        page.route("**/api/v1/analyses", lambda route: route.fulfill(status=422, content_type="application/json",
                                                                   body=json.dumps({"message": "stopped by the test", "errors": []})))
        page.click("button:has-text('Start analysis')")
    options = sent.value.post_data_json["options"]
    assert options["interventions"] == ["vsl", "sl"] and options["measure"] == "noise"
    assert options["shoulder_lane"] == {"open_share": 3}


def test_the_corridor_upload_accepts_the_formats_of_meta(page: Any, server: Server) -> None:
    real = httpx.get(f"{server.base}/api/v1/meta", timeout=30).json()
    page.goto("/#/corridors")
    accept = page.get_attribute('input[type=file][name=file]', "accept")
    assert accept == ",".join(f["extension"] for f in real["formats"]["corridor"]) == ".json,.csv"


def test_the_real_meta_runs_an_analysis(page: Any, server: Server) -> None:
    """Without interception: the lists of the service, a short VSL analysis minimising CO2 from the form."""
    page.goto("/#/new")
    page.select_option("#builtin-sel", "synthetic-merge")
    page.check("#iv-rm")
    page.fill('[name="options.ramp_metering.hold_steps"]', "4")
    page.fill('[name="steps"]', "30")
    page.fill('[name="options.np"]', "10")
    page.fill('[name="options.nc"]', "5")
    for box in page.locator('input[name="options.controllers"]').all():
        box.uncheck()
    page.select_option('select[name="options.measure"]', "co2")
    page.click("button:has-text('Start analysis')")
    page.wait_for_url("**/#/analyses/*")
    aid = page.url.rsplit("/", 1)[1]
    a = httpx.get(f"{server.base}/api/v1/analyses/{aid}", timeout=30).json()
    assert a["options"]["interventions"] == ["vsl", "rm"] and a["options"]["measure"] == "co2"
    assert a["options"]["ramp_metering"]["hold_steps"] == 4
