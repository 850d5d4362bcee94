"""A rig with a manual digitizer: the run waits at each waypoint for a reading typed in the Run
view, in the rig file's unit; a reading far from the prediction is asked about before it is
sent; a reading the service refuses shows its error by the fields, a good one lets it go on."""

from __future__ import annotations

import re

import pytest

from tests.web.webui import Server, expect

pytestmark = pytest.mark.browser

RIG = """name = "manual-sim"
[digitizer]
kind = "manual"
unit = "cm"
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
    # the form's unit is the rig file's (GET /health's digitizer_unit)
    assert ui.server.api("GET", "/health")["digitizer_unit"] == "cm"
    expect(page.locator("#manual-unit")).to_have_value("cm")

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


def test_a_reading_far_from_the_prediction_asks_before_it_is_sent(ui, manual_server):
    ui.server = manual_server
    page = ui.open("/#plan")
    page.click("#wp-add")
    for k, v in enumerate(("6.94", "-1.16", "-29.83")):
        page.fill(f'#wp-body tr[data-row="0"] input[data-k="{k}"]', v)
    page.check("#method-exact")
    page.click("#run-button")
    expect(page).to_have_url(re.compile(r"#run/\d+$"))
    run_id = int(page.url.rsplit("/", 1)[1])
    expect(page.locator("#manual-panel")).to_be_visible()
    plan = manual_server.api("GET", f"/runs/{run_id}")["plan"]
    predicted = [100 * v for v in plan["waypoints"][0]["predicted_tip_m"]]

    # 5 cm off in x (in the form's cm): the UI asks; a cancel sends nothing, the run still waits
    far = [predicted[0] + 5.0, predicted[1], predicted[2]]
    for axis, v in zip("xyz", far):
        page.fill(f"#manual-{axis}", f"{v:.2f}")
    page.click("#manual-submit")
    dialog = page.locator("#confirm-dialog")
    expect(dialog).to_contain_text("far from the prediction")
    expect(dialog).to_contain_text("5.00 cm from the predicted tip")
    page.locator("#estop").click(trial=True)      # the e-stop still takes clicks
    ui.screenshot("manual-far")
    dialog.get_by_role("button", name="Cancel").click()
    expect(page.locator("#err-tip")).to_contain_text("Not sent")
    assert ui.posted(f"/runs/{run_id}/samples") == []
    expect(page.locator("#manual-panel")).to_be_visible()
    expect(page.locator("#run-state")).to_have_text("running")

    # 1 cm off is near enough: sent without a question, and the run ends
    for axis, v in zip("xyz", [predicted[0] + 1.0, predicted[1], predicted[2]]):
        page.fill(f"#manual-{axis}", f"{v:.2f}")
    page.click("#manual-submit")
    expect(page.locator("#run-state")).to_have_text("done")
    (body,) = ui.posted(f"/runs/{run_id}/samples")
    assert body["unit"] == "cm" and body["tip"][0] == pytest.approx(predicted[0] + 1.0, abs=0.01)
