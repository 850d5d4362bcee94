"""Fixtures of the browser tests: a real ``br2lab serve`` on a free loopback port (simulated rig,
its own run store and token), Debian's Chromium headless driven by Playwright's sync API, and a
folder for the screenshots (``$BR2LAB_ARTIFACTS_DIR`` or ``tests/web/artifacts/``).

Without /usr/bin/chromium (or Playwright) the tests skip, unless ``BR2LAB_REQUIRE_BROWSER=1``,
where they fail: CI must run them.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tests.web.webui import (
    CHROMIUM,
    CHROMIUM_ARGS,
    UI_CEILING_MS,
    VIEWPORT,
    Browser,
    Server,
    unavailable,
)


@pytest.fixture(scope="session")
def playwright_browser():
    if not CHROMIUM.exists():
        unavailable(f"{CHROMIUM} is missing (apt-get install chromium)")
    try:
        from playwright.sync_api import expect, sync_playwright
    except ImportError:
        unavailable("Playwright for Python is not installed (pip install -e '.[test]')")
    expect.set_options(timeout=UI_CEILING_MS)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        yield browser
        browser.close()


@pytest.fixture(scope="session")
def server(tmp_path_factory, playwright_browser):
    s = Server(tmp_path_factory.mktemp("web-serve"))
    yield s
    s.stop()


@pytest.fixture(scope="session")
def artifacts() -> Path:
    folder = Path(os.environ.get("BR2LAB_ARTIFACTS_DIR") or Path(__file__).parent / "artifacts")
    folder.mkdir(parents=True, exist_ok=True)
    return folder


@pytest.fixture
def ui(playwright_browser, server, artifacts):
    server.make_idle()
    context = playwright_browser.new_context(viewport=VIEWPORT, accept_downloads=True)
    context.set_default_timeout(UI_CEILING_MS)
    page = context.new_page()
    b = Browser(page, server, artifacts)
    yield b
    context.close()
    assert not b.errors, b.errors
    assert b.requests and not b.offsite_requests(), b.offsite_requests()


