"""A simulated arm whose load the rig file pins (6 g, whatever is planned): the Plan view shows
the true load beside the planned one, and so do the run and its report; a load estimate run from
the Plan view finds it, and its result fills the plan's load."""

from __future__ import annotations

import re

import pytest

from br2lab.service.schemas import PAPER_WAYPOINTS
from tests.web.webui import Server, expect, fast_rig

pytestmark = pytest.mark.browser

TRUE_LOAD_G = 6.0


@pytest.fixture(scope="module")
def pinned_server(tmp_path_factory, playwright_browser):
    folder = tmp_path_factory.mktemp("web-pinned")
    rig = fast_rig(folder, "sim-pinned",
                   digitizer_lines=f"noise_m = 0.0\ntrue_load_g = {TRUE_LOAD_G}")
    s = Server(folder, rig=rig)
    yield s
    s.stop()


def test_the_true_load_beside_the_planned_and_an_estimate_fills_the_load(ui, pinned_server):
    ui.server = pinned_server
    sim = pinned_server.api("GET", "/rig")["sim_arm"]
    assert sim["load_pinned"] and sim["true_load_g"] == TRUE_LOAD_G
    run_id = pinned_server.run(PAPER_WAYPOINTS[:1], label="planned at 0 g")

    page = ui.open("/#plan")
    note = page.locator("#sim-arm-note")
    expect(note).to_contain_text("carries 6.0 g whatever is planned")
    expect(note).to_contain_text("planned: 0.0 g")
    expect(note).to_have_class(re.compile(r"\bwarn\b"))
    ui.screenshot("plan-pinned-load")

    # the estimate: a short run over probe poses (the fewest the service takes), followed live
    page.locator("#estimate-box summary").click()
    expect(page.locator("#est-points")).to_have_value("7")           # the service's default
    page.fill("#est-points", "3")
    page.fill("#settle", "0.02")
    page.click("#estimate-button")
    expect(page).to_have_url(re.compile(r"#run/\d+$"))
    assert ui.posted("/load-estimates")[-1]["points"] == 3
    expect(page.locator("#run-kind")).to_have_text("load estimate")
    expect(page.locator("#run-state")).to_have_text("done")
    estimate = page.locator("#load-estimate")
    expect(estimate).to_contain_text("±")
    grams = float(estimate.get_attribute("data-g"))
    assert grams == pytest.approx(TRUE_LOAD_G, abs=1.0)
    ui.screenshot("run-load-estimate")
    page.click("#use-estimate")
    expect(page).to_have_url(re.compile(r"#plan$"))
    expect(page.locator("#load")).to_have_value(f"{grams:.1f}")
    expect(page.locator("#estimate-result")).to_contain_text(f"{grams:.2f}")
    shown = f"{grams:.1f}".rstrip("0").rstrip(".")          # the workspace of that load, drawn
    expect(page.locator("#view-plan")).to_have_attribute("data-workspace-load", shown)
    if f"{grams:.1f}" == f"{TRUE_LOAD_G:.1f}":
        expect(note).to_contain_text("carries the planned 6.0 g")

    # the run planned at 0 g: the simulated arm carried 6 g, in the run view and its report
    page.goto(pinned_server.url + f"/#run/{run_id}")
    expect(page.locator("#run-load")).to_contain_text("0.0 g planned")
    expect(page.locator("#run-load")).to_contain_text("the simulated arm carried 6.0 g")
    page.goto(pinned_server.url + f"/#history/{run_id}")
    expect(page.locator("#report-meta")).to_contain_text("the simulated arm carried 6.0 g")
    expect(page.locator(f'#runs-table tr[data-run="{run_id}"]')).to_contain_text("(arm 6.0)")
