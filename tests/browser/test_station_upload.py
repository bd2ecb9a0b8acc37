"""Loop-detector stations on the dashboard, in headless Chromium against a real `ccong serve`: a PeMS-layout
station file written here is refused with the file and fix shown, then converted; the fields zip is offered
for download."""

from __future__ import annotations

import io
import sys
import zipfile
from pathlib import Path
from typing import Any

import pytest
from ccong_testkit.browser import Server, shot

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "corridor"))
from test_stations import write_day  # noqa: E402  (the PeMS-layout writer of the corridor tests)

pytestmark = pytest.mark.browser
PANEL = "[data-testid=station-upload]"


def test_station_files_become_a_downloadable_fields_zip(page: Any, server: Server, tmp_path: Path) -> None:
    stations, meta = write_day(tmp_path)
    bad = tmp_path / "percent-occupancy.txt"
    bad.write_text(stations.read_text().replace(",0.08,", ",8,", 1))
    page.goto("/#/corridors")
    page.wait_for_selector(f"{PANEL} h2:has-text('Loop-detector stations')")
    page.set_input_files(f"{PANEL} input[name=stations]", str(bad))
    page.set_input_files(f"{PANEL} input[name=meta]", str(meta))
    page.select_option(f"{PANEL} select[name=direction]", "north")
    page.fill(f"{PANEL} input[name=from_mile]", "10")
    page.fill(f"{PANEL} input[name=to_mile]", "11")
    page.click(f"{PANEL} button:has-text('Convert to observed fields')")
    err = page.wait_for_selector(f"{PANEL} [role=alert]")
    assert "percent-occupancy.txt" in err.inner_text() and "fraction" in err.inner_text()
    page.set_input_files(f"{PANEL} input[name=stations]", str(stations))
    page.click(f"{PANEL} button:has-text('Convert to observed fields')")
    ok = page.wait_for_selector(f"{PANEL} .msg.ok")
    assert "x 4 cells" in ok.inner_text()
    with page.expect_download() as dl:
        page.click(f"{PANEL} .msg.ok a:has-text('observed-fields.zip')")
    names = zipfile.ZipFile(io.BytesIO(Path(dl.value.path()).read_bytes())).namelist()
    assert "v_hat.npy" in names and "meta.json" in names
    shot(page, "corridors-stations")
