"""The pages work under their Content-Security-Policy (issue 18, item 2): every view of the UI,
and the offline API documentation (Swagger UI at /docs, ReDoc at /redoc), with not one thing
refused by the policy. (tests/service/test_service_headers.py checks the headers themselves.)"""

from __future__ import annotations

import pytest

from tests.web.webui import expect

pytestmark = pytest.mark.browser


def refusals(page) -> list[str]:
    """What the policy refused on the page, as Chromium reports it on the console."""
    found: list[str] = []
    page.on("console", lambda m: found.append(m.text)
            if "Content Security Policy" in m.text or "Content-Security-Policy" in m.text
            else None)
    return found


def test_every_view_of_the_ui_runs_under_the_strict_policy(ui):
    page = ui.page
    refused = refusals(page)
    ui.open("/#plan")
    page.wait_for_function("() => document.body.dataset.ready === '1'")
    page.click("#wp-example")
    page.check("#method-exact")
    page.click("#plan-button")
    expect(page.locator("#plan-waypoints tbody tr")).to_have_count(4, timeout=60_000)
    run_id = ui.server.run([[0.069418, -0.011553, -0.298296]], label="under the policy")
    for view in (f"#run/{run_id}", "#history", f"#history/{run_id}", "#calibrate",
                 "#calibrate/nominal"):
        page.evaluate("(h) => { location.hash = h; }", view)
        page.wait_for_timeout(400)
    expect(page.locator("#card-title")).to_have_text("Model nominal")
    expect(page.locator("#report-title")).to_be_attached()
    assert refused == []
    assert page.evaluate("getComputedStyle(document.querySelector('#plan-legend i'))"
                         ".backgroundColor") != "rgba(0, 0, 0, 0)"   # swatches kept (CSSOM)


@pytest.fixture
def page(playwright_browser, server):
    """A bare page (not ``ui``: ReDoc's footer asks the internet for its logo, which is the
    one thing its policy refuses)."""
    context = playwright_browser.new_context()
    page = context.new_page()
    page.errors = []
    page.on("pageerror", lambda e: page.errors.append(str(e)))
    yield page
    context.close()


@pytest.mark.parametrize("path, rendered", [
    ("/docs", ".swagger-ui .info .title"),
    ("/redoc", "h1"),
])
def test_the_offline_api_documentation_works_under_its_policy(page, server, path, rendered):
    refused = refusals(page)
    page.goto(server.url + path)
    expect(page.locator(rendered).first).to_contain_text("br2lab", timeout=60_000)
    expect(page.get_by_text("/estop").first).to_be_visible(timeout=60_000)
    assert page.errors == []
    outside = "https://cdn.redoc.ly/"          # ReDoc's own logo: no internet in a lab anyway
    assert [r for r in refused if outside not in r] == []
