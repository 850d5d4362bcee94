"""E-stop during a run, from the browser: the rig shows the latched fault, the run fails with the
reason, a new run is refused, and clearing the fault asks for confirmation first."""

from __future__ import annotations

import re

import pytest

from tests.web.webui import expect

pytestmark = pytest.mark.browser


def test_estop_during_run_then_clear_with_confirmation(ui):
    page = ui.open("/#plan")
    # the page's inputs come with the schema: Start run before them is refused (at load 17)
    page.wait_for_function("() => document.body.dataset.ready === '1'")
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
    expect(page.locator("#run-state")).to_have_text("estopped")
    expect(page.locator("#run-reason")).to_contain_text("e-stop")
    expect(page.locator("#banner")).to_contain_text("E-STOP")
    expect(page.locator("#rig-vented")).to_have_text("vented")
    applied = int(page.locator("#run-progress").get_attribute("data-applied"))
    assert 0 < applied < int(page.locator("#run-progress").get_attribute("data-total"))
    ui.screenshot("estop")

    # the e-stop button and the rig's state are on every view
    for view in ("plan", "history", "calibrate"):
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
    estop.click(trial=True)        # the e-stop still takes clicks under a dialog
    dialog.get_by_role("button", name="Cancel").click()
    expect(dialog).to_be_hidden()
    expect(rig_state).to_have_text("FAULT")
    assert clears == []
    page.click("#clear-fault")
    dialog.get_by_role("button", name="Clear fault").click()
    expect(rig_state).to_have_text("SAFE")
    expect(page.locator("#clear-fault")).to_be_hidden()
    assert len(clears) == 1


@pytest.mark.parametrize("stored_token", [None, "stale-token"])
def test_estop_needs_no_token_in_any_tab(ui, playwright_browser, stored_token):
    """No token (a fresh tab) or a stale one: one click vents, and sends no token at all."""
    page = ui.open("/#plan", token=False)
    expect(page.locator("#rig-state")).to_have_text("SAFE")
    if stored_token:
        page.evaluate(f"sessionStorage.setItem('br2lab.token', '{stored_token}')")
    sent = []
    page.on("request", lambda r: sent.append(r.headers) if r.url.endswith("/estop") else None)
    expect(page.locator("#token-dialog")).to_be_visible()    # it asks, but the e-stop is free
    page.click("#estop")
    expect(page.locator("#rig-state")).to_have_text("FAULT")
    expect(page.locator("#banner")).to_contain_text("every channel vented")
    assert len(sent) == 1 and "authorization" not in sent[0]
    rig = ui.server.api("GET", "/rig")
    assert rig["state"] == "FAULT" and rig["vented"] and rig["estop"] == "e-stop from the web UI"


def test_a_clear_confirmed_before_a_newer_estop_does_not_release_it(ui):
    page = ui.open("/#plan")
    page.click("#estop")
    expect(page.locator("#rig-state")).to_have_text("FAULT")
    page.click("#clear-fault")
    expect(page.locator("#confirm-dialog")).to_be_visible()
    with page.expect_response(lambda r: r.url.endswith("/rig") and r.ok):
        ui.server.api("POST", "/estop", {"reason": "a second e-stop, from elsewhere"})
    # the page has polled the rig since: it knows the newer latch, the operator has not seen it
    page.locator("#confirm-dialog").get_by_role("button", name="Clear fault").click()
    expect(page.locator("#banner")).to_contain_text("Could not clear the fault")
    expect(page.locator("#banner")).to_contain_text("a second e-stop, from elsewhere")
    expect(page.locator("#rig-state")).to_have_text("FAULT")
    assert ui.server.api("GET", "/rig")["estop"] == "a second e-stop, from elsewhere"


def test_the_token_travels_in_the_fragment_only(ui):
    page = ui.open("/#history")                           # /#history&token=...
    expect(page.locator("#token-button")).to_have_text("token ✓")
    expect(page.locator("#view-history")).to_be_visible()
    assert "token" not in page.url
    assert not [u for u in ui.requests if "token" in u]    # no request carried it


CLICK_TO_BANNER_JS = """() => {
  const button = document.querySelector('#estop'), banner = document.querySelector('#banner');
  let clicked = null;
  button.addEventListener('click', () => { clicked = performance.now(); }, { capture: true });
  new MutationObserver((_, observer) => {
    if (clicked !== null && !banner.hidden && banner.textContent.includes('E-STOP')) {
      observer.disconnect();
      window.__estopToBannerMs = performance.now() - clicked;
    }
  }).observe(banner, { childList: true, characterData: true, subtree: true, attributes: true });
}"""


def test_the_estop_banner_follows_the_click_at_once(ui):
    """Issue 22: the banner came 1.99 s after the click during a run (the request itself took
    88 ms). Measured in the page, from the click's event to the banner saying E-STOP (target
    200 ms in Chromium; the bound here is generous: a loaded machine must not fail it)."""
    page = ui.open("/#plan")
    page.wait_for_function("() => document.body.dataset.ready === '1'")
    page.click("#wp-example")
    page.check("#method-exact")
    page.fill("#settle", "0.5")
    page.click("#run-button")
    expect(page).to_have_url(re.compile(r"#run/\d+$"))
    expect(page.locator("#run-progress")).not_to_have_attribute("data-applied", "0")
    page.evaluate(CLICK_TO_BANNER_JS)
    page.click("#estop")
    ms = float(page.wait_for_function("() => window.__estopToBannerMs").json_value())
    print(f"e-stop click to banner: {ms:.1f} ms")
    assert ms < 1000.0, ms
    # then the reply's words or the run's fault event's, whichever comes last: both say vented
    expect(page.locator("#banner")).to_contain_text(re.compile(r"vented(: yes)?"))
    expect(page.locator("#banner")).not_to_contain_text("E-STOP sent")
    expect(page.locator("#rig-state")).to_have_text("FAULT")
