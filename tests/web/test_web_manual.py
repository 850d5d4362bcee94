"""A rig with a manual digitizer: the run waits at each waypoint for a reading typed in the Run
view; a reading the service refuses shows its error by the fields, a good one lets it go on."""

from __future__ import annotations

import re

import pytest

from tests.web.webui import Server, expect

pytestmark = pytest.mark.browser

RIG = """name = "manual-sim"
[digitizer]
kind = "manual"
[run]
settle_s = 0.05
"""


@pytest.fixture(scope="module")
def manual_server(tmp_path_factory, playwright_browser):
    folder = tmp_path_factory.mktemp("web-manual")
    rig = folder / "manual.toml"
    rig.write_text(RIG)
    s = Server(folder, rig=rig)
    yield s
    s.stop()


def test_manual_digitizer_readings(ui, manual_server):
    ui.server = manual_server
    page = ui.open("/#plan")
    expect(page.locator("#rig-conn")).to_contain_text("digitizer manual")
    page.click("#wp-add")
    for k, v in enumerate(("6.94", "-1.16", "-29.83")):
        page.fill(f'#wp-body tr[data-row="0"] input[data-k="{k}"]', v)
    page.check("#method-exact")
    page.click("#run-button")
    expect(page).to_have_url(re.compile(r"#run/\d+$"))
    run_id = int(page.url.rsplit("/", 1)[1])

    panel = page.locator("#manual-panel")
    expect(panel).to_be_visible()
    expect(page.locator("#manual-prompt")).to_contain_text("waits at step")
    expect(page.locator("#run-state")).to_have_text("running")

    # 5 m from the base: far from the prediction, so the UI asks first; sent anyway, the
    # service refuses it (wrong unit?), shown by the reading
    page.fill("#manual-x", "500")
    page.fill("#manual-y", "0")
    page.fill("#manual-z", "0")
    page.select_option("#manual-unit", "cm")
    page.click("#manual-submit")
    page.locator("#confirm-dialog").get_by_role("button", name="Send it").click()
    expect(page.locator("#err-tip")).to_contain_text("wrong unit")
    ui.screenshot("manual")

    # a good reading in mm: the run goes on and ends
    page.fill("#manual-x", "65.3")
    page.fill("#manual-y", "-4.1")
    page.fill("#manual-z", "-299.9")
    page.select_option("#manual-unit", "mm")
    page.click("#manual-submit")
    expect(page.locator("#run-state")).to_have_text("done")
    expect(panel).to_be_hidden()
    expect(page.locator("#samples-table tbody tr")).to_have_count(1)
    expect(page.locator("#samples-table tbody tr").first).to_contain_text("6.53, -0.41, -29.99")

    page.click("#run-report-link")
    expect(page.locator("#report-title")).to_contain_text(f"Run {run_id}")
    measured = page.locator("#report-table tbody tr").first.locator("td").nth(6)
    expect(measured).to_have_text("6.53, -0.41, -29.99")
