"""The dashboard in a real browser: a real `ccong serve` (embedded default: temp SQLite, local process
pool) and Debian's headless Chromium driven by Playwright. No mocks of the API.

Screenshots go to test-artifacts/ and, with CCONG_SCREENSHOTS=docs/screenshots, there too.
"""

from __future__ import annotations

import os
import shutil
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from ccong_testkit.browser import CHROMIUM, CHROMIUM_ARGS, REPO, VIEWPORT, Server, plotly_js


@pytest.fixture(scope="session")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """The embedded default on a fresh SQLite file, the dashboard of frontend/ at /."""
    work = tmp_path_factory.mktemp("serve")
    env = {k: v for k, v in os.environ.items() if not k.startswith("CCONG_")}
    env.update(PYTHONUNBUFFERED="1", CCONG_DATABASE_URL=f"sqlite:///{work / 'ccong.db'}")
    srv = Server(work, env)
    if httpx.get(srv.base + "/vendor/plotly.min.js", timeout=10).status_code != 200:
        # the service does not serve plotly.js (yet): serve a copy of the dashboard that holds it
        warnings.warn("the service does not serve /vendor/plotly.min.js; the test serves a copy of frontend/ "
                      "with plotly.js from the installed plotly package", stacklevel=1)
        srv.stop()
        front = work / "frontend"
        shutil.copytree(REPO / "frontend", front, ignore=shutil.ignore_patterns("plotly.min.js"))
        (front / "vendor").mkdir(exist_ok=True)
        shutil.copy(plotly_js(), front / "vendor" / "plotly.min.js")
        env["CCONG_FRONTEND_DIR"] = str(front)
        srv = Server(work, env)
        srv.frontend_copy = True
    try:
        yield srv
    finally:
        srv.stop()


@pytest.fixture(scope="session")
def browser() -> Iterator[Any]:
    from playwright.sync_api import sync_playwright

    if not Path(CHROMIUM).exists():
        pytest.fail(f"headless Chromium is needed at {CHROMIUM} (Debian package 'chromium')")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()


@pytest.fixture()
def page(browser: Any, server: Server) -> Iterator[Any]:
    context = browser.new_context(viewport=VIEWPORT, base_url=server.base)
    pg = context.new_page()
    pg.set_default_timeout(30_000)
    errors: list[str] = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.errors = errors  # type: ignore[attr-defined]
    try:
        yield pg
    finally:
        context.close()
    assert not errors, f"JavaScript errors on the page: {errors}"


