"""The Queue view in Chromium: a plan added from the Plan view, a prompt and a calibration from
the view's form (a bad field shown by it), reordered, started; the prompt waits for the
operator on every view (the tab says so) until Continue, and the history shows what ran."""

from __future__ import annotations

import pytest

from tests.web.webui import Server, expect

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def queue_server(tmp_path_factory, playwright_browser):
    s = Server(tmp_path_factory.mktemp("web-queue"))
    yield s
    s.stop()


def test_a_queued_session_from_the_plan_view_and_the_queue_view(ui, queue_server):
    ui.server = queue_server
    page = ui.open("/#plan")
    page.click("#wp-add")
    for k, v in enumerate(("6.94", "-1.16", "-29.83")):
        page.fill(f'#wp-body tr[data-row="0"] input[data-k="{k}"]', v)
    page.check("#method-exact")
    page.fill("#label", "queued plan")
    page.click("#queue-button")
    expect(page.locator("#run-status")).to_contain_text("Queued as item")
    assert not queue_server.api("GET", "/runs")            # queued, not started

    page.click("#tab-queue-link")
    rows = page.locator("#queue-pending-table tbody tr")
    expect(rows).to_have_count(1)
    expect(rows.first).to_contain_text("queued plan")

    page.select_option("#queue-kind", "calibration")
    page.fill("#queue-load", "-1")
    page.click("#queue-add-button")
    expect(page.locator('[data-field="calibration.request.load_g"]')).to_contain_text(
        "greater than or equal to 0")
    expect(rows).to_have_count(1)                          # nothing added

    page.select_option("#queue-kind", "prompt")
    expect(page.locator("#queue-load")).to_be_hidden()
    page.fill("#queue-text", "hang 6 g on the tip, then continue")
    page.click("#queue-add-button")
    expect(rows).to_have_count(2)
    rows.nth(1).locator('button[data-action="move"]', has_text="↑").click()
    expect(rows.first).to_contain_text("hang 6 g")

    page.click("#queue-start")
    expect(page.locator("#queue-prompt")).to_be_visible()
    expect(page.locator("#queue-prompt-text")).to_have_text("hang 6 g on the tip, then continue")
    page.click('#tabs a[data-view="plan"]')                # the tab says so on another view
    expect(page.locator("#tab-queue-link")).to_have_text("Queue (waiting)")
    assert not queue_server.api("GET", "/runs")            # nothing past the prompt
    page.click("#tab-queue-link")
    page.click("#queue-continue")
    history = page.locator("#queue-history-table tbody tr")
    expect(history).to_have_count(2)
    expect(page.locator("#queue-state")).to_contain_text("done: every item has ended")
    expect(history.first).to_contain_text("queued plan")
    expect(history.first.locator(".badge")).to_have_text("done")
    run_id = queue_server.api("GET", "/runs")[0]["id"]
    expect(history.first.locator("a")).to_have_attribute("href", f"#run/{run_id}")
    assert queue_server.api("GET", f"/runs/{run_id}")["state"] == "done"
