"""E-stop during a run, from the browser: the rig shows the latched fault, the run fails with the
reason, a new run is refused, and clearing the fault asks for confirmation first."""

from __future__ import annotations

import re

import pytest

from tests.web.webui import expect

pytestmark = pytest.mark.browser


def test_estop_during_run_then_clear_with_confirmation(ui):
    page = ui.open("/#plan")
    page.click("#wp-example")                     # the paper's four waypoints: ~27 steps
    page.check("#method-exact")
    page.fill("#settle", "0.5")                   # slow enough to stop it half way
    page.click("#run-button")
    expect(page).to_have_url(re.compile(r"#run/\d+$"))
    run_id = int(page.url.rsplit("/", 1)[1])
    expect(page.locator("#run-state")).to_have_text("running")
    expect(page.locator("#run-progress")).not_to_have_attribute("data-applied", "0")

    estop = page.locator("#estop")
    expect(estop).to_be_visible()
    estop.click()
    rig_state = page.locator("#rig-state")
    expect(rig_state).to_have_text("FAULT")
    expect(page.locator("#run-state")).to_have_text("failed")
    expect(page.locator("#run-reason")).to_contain_text("e-stop")
    expect(page.locator("#banner")).to_contain_text("E-STOP")
    expect(page.locator("#rig-vented")).to_have_text("vented")
    applied = int(page.locator("#run-progress").get_attribute("data-applied"))
    assert 0 < applied < int(page.locator("#run-progress").get_attribute("data-total"))
    ui.screenshot("estop")

    # the e-stop button and the rig's state are on every view
    for view in ("plan", "history"):
        page.click(f"#tabs a[data-view={view}]")
        expect(page.locator(f"#view-{view}")).to_be_visible()
        expect(estop).to_be_visible()
        expect(rig_state).to_have_text("FAULT")

    # a new run is refused while the fault is latched: the service's reason by the button
    page.click("#tabs a[data-view=plan]")
    page.click("#run-button")
    expect(page.locator("#err-run")).to_contain_text("faulted")

    # the report of the stopped run keeps the reason
    page.goto(ui.server.url + f"/#history/{run_id}")
    expect(page.locator("#report-panel .reason")).to_contain_text("e-stop")

    # clearing asks first; cancelling sends nothing
    clears = []
    page.on("request", lambda r: clears.append(r.url) if r.url.endswith("/rig/clear") else None)
    page.click("#clear-fault")
    dialog = page.locator("#confirm-dialog")
    expect(dialog).to_be_visible()
    expect(dialog).to_contain_text("Clear the fault?")
    estop.click(trial=True, timeout=5_000)        # the e-stop still takes clicks under a dialog
    dialog.get_by_role("button", name="Cancel").click()
    expect(dialog).to_be_hidden()
    expect(rig_state).to_have_text("FAULT")
    assert clears == []
    page.click("#clear-fault")
    dialog.get_by_role("button", name="Clear fault").click()
    expect(rig_state).to_have_text("SAFE")
    expect(page.locator("#clear-fault")).to_be_hidden()
    assert len(clears) == 1


def test_estop_with_a_refused_token_says_it_was_not_sent_then_sends_it(ui):
    page = ui.open("/#plan")
    expect(page.locator("#rig-state")).to_have_text("SAFE")
    page.evaluate("sessionStorage.setItem('br2lab.token', 'stale-token')")
    page.click("#estop")
    expect(page.locator("#banner")).to_contain_text("E-STOP NOT SENT YET")
    expect(page.locator("#banner")).to_contain_text("refused the token")
    expect(page.locator("#token-dialog")).to_be_visible()
    expect(page.locator("#rig-state")).to_have_text("SAFE")        # nothing was latched yet
    page.fill("#token-input", ui.server.token)
    page.click("#token-save")
    expect(page.locator("#rig-state")).to_have_text("FAULT")
    expect(page.locator("#banner")).to_contain_text("every channel vented")
