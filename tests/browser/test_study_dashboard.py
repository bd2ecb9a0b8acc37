"""A study in the dashboard, in headless Chromium against a real `ccong serve` (embedded: its local pool runs
the days): three short days uploaded as zips (11/30 and two synthetic days of its model, one without
congestion), the study's page with each day's status, the day table with each day linking to its analysis,
the bar chart, the weighted mean and the pair's time-space diagrams; synthetic days are labelled."""

from __future__ import annotations

import re
import shutil
import zipfile
from pathlib import Path
from typing import Any

import pytest
from ccong_testkit.browser import Server, shot
from ccong_testkit.observed import truncated_i24
from ccong_testkit.study_days import STUDY_DAYS, make_day
from test_dashboard import RUN_TIMEOUT_MS, wait_plot

pytestmark = pytest.mark.browser
STEPS = 30
PANEL = "[data-testid=study-upload]"


def day_zips(tmp_path: Path) -> list[str]:
    fields, params = truncated_i24(tmp_path / "src", steps=STEPS)
    real = tmp_path / "days" / "i24-westbound-2022-11-30"
    shutil.copytree(fields, real)
    folders = [real] + [make_day(spec, tmp_path / "days", STEPS) for spec in (STUDY_DAYS[0], STUDY_DAYS[3])]
    out = []
    for folder in folders:
        shutil.copyfile(params, folder / "params.json")  # given parameters: no calibration, a short test
        path = tmp_path / f"{folder.name}.zip"
        with zipfile.ZipFile(path, "w") as z:
            for p in sorted(folder.iterdir()):
                z.write(p, p.name)
        out.append(str(path))
    return out


def fill_study_form(page: Any, name: str, zips: list[str], fidelity: str | None = None) -> None:
    """The study form with its name, its days and the short MPC of the tests (Np 10, Nc 5), at ``fidelity``
    (None: the form's default); the caller starts it."""
    page.goto("/#/studies")
    page.wait_for_selector(f"{PANEL} h2:has-text('New study')")
    page.fill(f"{PANEL} input[name=name]", name)
    page.set_input_files(f"{PANEL} input[name=days]", zips)
    page.click(f"{PANEL} summary")
    if fidelity is not None:
        page.select_option(f'{PANEL} select[name="options.fidelity"]', fidelity)
    page.fill(f'{PANEL} [name="options.np"]', "10")
    page.fill(f'{PANEL} [name="options.nc"]', "5")


def test_a_study_page_shows_the_table_the_chart_and_the_pair(page: Any, server: Server, tmp_path: Path) -> None:
    fill_study_form(page, "I-24 westbound, three days", day_zips(tmp_path))
    page.click(f"{PANEL} button:has-text('Start study')")
    page.wait_for_url(re.compile(r"#/studies/[0-9a-f]+$"))
    page.wait_for_selector("[data-testid=study-summary]", timeout=RUN_TIMEOUT_MS)
    assert page.locator("#main .msg.error").count() == 0, page.locator("#main").inner_text()

    days = page.locator("[data-testid=study-days] tbody tr")
    assert days.count() == 3
    text = page.locator("[data-testid=study-days]").inner_text()
    assert "2022-11-30" in text and STUDY_DAYS[3].date in text and "uncongested" in text
    assert page.locator("[data-testid=study-days] .badge.synthetic").count() == 2
    assert "2 of 3 days are synthetic" in page.locator("[data-testid=synthetic-warning]").inner_text()
    assert "%" in page.locator("[data-metric=weighted_mean_cc]").inner_text()
    wait_plot(page, "[data-figure=delay-bars]")
    wait_plot(page, "[data-figure=pair-1]")
    wait_plot(page, "[data-figure=pair-2]")
    shot(page, "study")

    # each day links to its analysis
    page.click("[data-testid=study-days] tbody tr:first-child a")
    page.wait_for_url(re.compile(r"#/analyses/[0-9a-f]+$"))
    page.wait_for_selector("[data-metric=controllable_congestion] .v")
