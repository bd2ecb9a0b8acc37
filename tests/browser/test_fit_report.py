"""The model fit of an observed day on the dashboard, in headless Chromium against a real `ccong serve`:
after the upload, the scenario chosen for an analysis shows the fit report (TTS error, MAPE speed and
density, per-segment speed error) before any analysis runs, with the numbers the API computed."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from ccong_testkit.browser import Server, shot
from ccong_testkit.observed import truncated_i24

from ccong.calibration.fit import fit_report
from ccong.io.observed import load_observed
from ccong.io.params import load_params

pytestmark = pytest.mark.browser
PANEL = "[data-testid=observed-upload]"


def test_the_scenario_of_an_observed_day_shows_its_model_fit(page: Any, server: Server, tmp_path: Path) -> None:
    fields, params = truncated_i24(tmp_path / "day")
    page.goto("/#/corridors")
    page.wait_for_selector(f"{PANEL} h2:has-text('Upload an observed day')")
    page.set_input_files(f"{PANEL} input[name=observed]", [str(p) for p in sorted(fields.iterdir())])
    page.set_input_files(f"{PANEL} input[name=params]", str(params))
    page.click(f"{PANEL} button:has-text('Upload observed day')")
    page.wait_for_selector(f"{PANEL} .msg.ok")
    page.click(f"{PANEL} .msg.ok a:has-text('analyse it')")
    fit = page.wait_for_selector("[data-testid=fit-report]")
    expected, _ = fit_report(load_observed(fields), load_params(params))
    text = fit.inner_text()
    assert "Model fit to the observed day" in text
    for key in ("tts_error", "mape_speed", "mape_density"):
        shown = page.locator(f"[data-testid=fit-report] [data-key={key}]").inner_text()
        assert shown == f"{100 * expected[key]:.1f} %", (key, shown)
    stability = page.locator("[data-testid=fit-report] [data-key=stability]")
    assert stability.get_attribute("data-stable") == str(expected["stability"]["stable"]).lower()
    assert f"{expected['stability']['tried']} changes of ±2 %" in stability.inner_text()
    assert page.locator("[data-testid=fit-unstable]").count() == (0 if expected["stability"]["stable"] else 1)
    rows = page.locator("[data-testid=fit-report] tbody tr")
    assert rows.count() == len(expected["segment_mape_speed"]) == 14
    shot(page, "new-analysis-observed-fit")
