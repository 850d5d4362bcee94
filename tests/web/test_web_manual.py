"""A rig with a manual digitizer: the run waits at each waypoint for a reading typed in the Run
view, in the rig file's unit; a reading the service finds far from the prediction is shown with
its words and sent again only if the operator confirms it; a reading the service refuses shows
its error by the fields, a good one lets it go on."""

from __future__ import annotations

import re

import pytest

from tests.web.webui import TOKEN, UI_CEILING_MS, Server, expect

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
    # the plan's defaults (the tolerance) come with the schema, after the rig: at load 16 the
    # run was clicked before them and refused "Fix the fields marked in red"
    page.wait_for_function("() => document.body.dataset.ready === '1'", timeout=UI_CEILING_MS)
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

    # 5 m from the base: no arm reaches there, the service refuses it (wrong unit?) with no
    # question to confirm, shown by the reading
    page.fill("#manual-x", "500")
    page.fill("#manual-y", "0")
    page.fill("#manual-z", "0")
    page.select_option("#manual-unit", "cm")
    page.click("#manual-submit")
    expect(page.locator("#err-tip")).to_contain_text("wrong unit")
    expect(page.locator("#confirm-dialog")).to_be_hidden()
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


def test_a_reading_the_service_finds_far_is_shown_and_sent_again_only_if_confirmed(
        ui, manual_server):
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
    dialog = page.locator("#confirm-dialog")
    samples = f"/runs/{run_id}/samples"

    # 8 cm off in x (in the form's cm): the service refuses it saying how far; the UI shows
    # that and asks; a cancel sends nothing more, the run still waits
    far = [predicted[0] + 8.0, predicted[1], predicted[2]]
    for axis, v in zip("xyz", far):
        page.fill(f"#manual-{axis}", f"{v:.2f}")
    page.click("#manual-submit")
    expect(dialog).to_contain_text("far from the prediction")
    expect(dialog).to_contain_text("is 8.0 cm from the tip model 'nominal' predicts")
    page.locator("#estop").click(trial=True)      # the e-stop still takes clicks
    ui.screenshot("manual-far")
    dialog.get_by_role("button", name="Cancel").click()
    expect(page.locator("#err-tip")).to_contain_text("Not sent")
    assert [b.get("confirm") for b in ui.posted(samples)] == [None]
    assert manual_server.api("GET", f"/runs/{run_id}")["n_samples"] == 0
    expect(page.locator("#manual-panel")).to_be_visible()
    expect(page.locator("#run-state")).to_have_text("running")

    # the prediction's centimetres with the unit mm: the dialog names the slip
    for axis, v in zip("xyz", predicted):
        page.fill(f"#manual-{axis}", f"{v:.2f}")
    page.select_option("#manual-unit", "mm")
    page.click("#manual-submit")
    expect(dialog).to_contain_text("typed in cm with the unit mm?")
    dialog.get_by_role("button", name="Cancel").click()
    expect(page.locator("#err-tip")).to_contain_text("Not sent")

    # the far reading again, confirmed: sent once more with confirm, recorded, the run ends
    page.select_option("#manual-unit", "cm")
    for axis, v in zip("xyz", far):
        page.fill(f"#manual-{axis}", f"{v:.2f}")
    page.click("#manual-submit")
    dialog.get_by_role("button", name="Send it").click()
    expect(page.locator("#run-state")).to_have_text("done")
    *_, last = ui.posted(samples)
    assert last["confirm"] is True and last["unit"] == "cm"
    assert last["step"] == ui.posted(samples)[0]["step"] == plan["waypoints"][0]["first_step"] \
        + plan["waypoints"][0]["n_steps"] - 1
    assert last["tip"][0] == pytest.approx(predicted[0] + 8.0, abs=0.01)
    assert manual_server.api("GET", f"/runs/{run_id}")["n_samples"] == 1


def test_a_run_waiting_for_a_reading_says_so_on_every_view_and_after_reopening(
        ui, manual_server, playwright_browser):
    """Issue 22: a run waiting for a typed reading was invisible after reopening the page (it
    landed on Plan with "running · step 6")."""
    ui.server = manual_server
    page = ui.open("/#plan")
    page.wait_for_function("() => document.body.dataset.ready === '1'", timeout=UI_CEILING_MS)
    page.click("#wp-add")
    for k, v in enumerate(("6.94", "-1.16", "-29.83")):
        page.fill(f'#wp-body tr[data-row="0"] input[data-k="{k}"]', v)
    page.check("#method-exact")
    page.click("#run-button")
    expect(page).to_have_url(re.compile(r"#run/\d+$"))
    run_id = int(page.url.rsplit("/", 1)[1])
    expect(page.locator("#manual-panel")).to_be_visible()
    banner = page.locator("#reading-banner")
    expect(banner).to_contain_text(f"Run {run_id} waits for a digitizer reading at step")
    for view in ("plan", "history", "calibrate"):
        page.click(f"#tabs a[data-view={view}]")
        expect(banner).to_be_visible()
        expect(page.locator("#reading-banner-link")).to_have_attribute("href", f"#run/{run_id}")

    # the page closed and opened again, on Plan: the banner, and its link to the form
    page.context.close()
    context = playwright_browser.new_context()
    context.set_default_timeout(UI_CEILING_MS)
    again = context.new_page()
    try:
        again.goto(manual_server.url + f"/#plan&token={TOKEN}")
        expect(again.locator("#reading-banner")).to_contain_text(f"Run {run_id} waits")
        again.click("#reading-banner-link")
        expect(again.locator("#manual-panel")).to_be_visible()
        again.fill("#manual-x", "65.3")
        again.fill("#manual-y", "-4.1")
        again.fill("#manual-z", "-299.9")
        again.select_option("#manual-unit", "mm")
        again.click("#manual-submit")
        expect(again.locator("#run-state")).to_have_text("done")
        expect(again.locator("#reading-banner")).to_be_hidden()
    finally:
        context.close()
