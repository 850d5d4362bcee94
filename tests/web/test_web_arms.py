"""The web UI draws the arm the service describes (issue 20), in Chromium against a real
``br2lab serve``: the gauges are GET /arm's channels with their limits and exclusive groups, and
on the two-segment arm (its nominal model in the data folder, chosen in the page) the Plan view
plans with the continuous planner, tables and charts its six channels and draws the arm in its
two segments; a two-segment run written into the store (before the service starts: it holds
its data folder) reads in the History view with its six channels; and on ``br2lab serve --arm
br2-two-segment`` a run is planned, run on the simulated rig and read: six gauges, a chart
line and applied dots per channel, the report by channel."""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest

from br2lab.control.planner import Planner
from br2lab.physics.arm import load_arm
from br2lab.physics.model import RodModel
from br2lab.physics.modelfile import nominal_model_file, save_model
from br2lab.runs.store import RunStore
from tests.runs.written import stored_run
from tests.service.svc import fast_rig
from tests.web.webui import UI_CEILING_MS, VIEWPORT, Browser, Server, cm_rows, expect, number_in

pytestmark = pytest.mark.browser

TWO = "br2-two-segment"
SETPOINTS = ({"prox_bend": 120.0, "prox_rot1": 90.0}, {"dist_bend": 100.0, "dist_rot2": 60.0})
"""Two poses the two-segment model reaches: their tips are the test's waypoints."""


@pytest.fixture(scope="module")
def server(tmp_path_factory, playwright_browser):
    """A BR² service of its own whose data folder also holds the two-segment arm's nominal
    model (``two``): the shared one's model list stays the BR²'s."""
    work = tmp_path_factory.mktemp("web-arms")
    save_model(dataclasses.replace(nominal_model_file(load_arm(TWO)), name="two"),
               work / "data" / "models" / "two.json")
    store = RunStore(work / "data" / "runs.sqlite3")     # before the service holds the folder
    try:
        written = stored_run(store, _two_plan(), label="two-segment, written")
    finally:
        store.close()
    s = Server(work)
    s.written_run = written
    yield s
    s.stop()


def _targets_cm() -> list[list[float]]:
    arm = load_arm(TWO)
    kpa = np.array([arm.vector(dict.fromkeys(arm.channel_names, 0.0) | p) for p in SETPOINTS])
    return (100 * RodModel(arm).tip_positions(kpa)).round(2).tolist()


def _two_plan() -> dict:
    arm = load_arm(TWO)
    return Planner(RodModel(arm)).plan(np.array(_targets_cm()) / 100, 0.0,
                                       method="continuous").to_dict()


def _choose_two(ui):
    """The two-segment model chosen for the session (as the Calibrate view's choice does)."""
    page = ui.open("/#plan")
    page.evaluate("sessionStorage.setItem('br2lab.model', 'two')")
    page.reload()
    page.wait_for_function("() => document.body.dataset.ready === '1'")
    expect(page.locator("#view-plan")).to_have_attribute("data-arm", TWO)
    return page


def test_the_gauges_are_the_arms_channels_with_their_limits_and_groups(ui, server):
    page = ui.open("/#plan")
    arm = server.api("GET", "/arm")
    limits = server.api("GET", "/health")["limits_kpa"]
    run_id = server.run([[0.0694, -0.0116, -0.2983]], label="gauges")
    page.goto(f"{server.url}/#run/{run_id}")
    gauges = page.locator("#run-gauges .gauge")
    expect(gauges).to_have_count(len(arm["channels"]))
    names = [c["name"] for c in arm["channels"]]
    assert [gauges.nth(i).get_attribute("data-channel") for i in range(len(names))] == names
    for i, c in enumerate(names):
        limit = float(gauges.nth(i).get_attribute("data-limit"))
        assert limit == pytest.approx(limits[c], abs=0.05)
    note = page.locator("#run-gauges p").inner_text()
    for group in arm["exclusive"]:
        assert f"{' and '.join(group)} never together" in note


def test_the_plan_view_plans_and_draws_the_two_segment_arm(ui, server):
    arm = load_arm(TWO)
    channels = list(arm.channel_names)
    page = _choose_two(ui)
    # no lattice: only the continuous planner is offered, and no lattice is drawn
    expect(page.locator("#method-continuous")).to_be_checked()
    expect(page.locator("#method-exact")).to_be_disabled()
    expect(page.locator("#ws-caption")).to_contain_text("no lattice")
    targets = _targets_cm()
    for i, point in enumerate(targets):
        page.click("#wp-add")
        for k, value in enumerate(point):
            page.fill(f'#wp-body tr[data-row="{i}"] input[data-k="{k}"]', str(value))
    assert len(cm_rows(page)) == 2
    with page.expect_response(lambda r: r.url.endswith("/plan")) as reply:
        page.click("#plan-button")
    plan = reply.value.json()
    assert plan["method"] == "continuous", plan
    assert ui.posted("/plan")[-1]["model"] == "two"

    # the plan table: a column of the six channels, each waypoint's pressures in their order
    table = page.locator("#plan-waypoints")
    expect(table.locator("th").nth(3)).to_have_text(f"{' / '.join(channels)} (kPa)")
    for w in plan["waypoints"]:
        cell = table.locator(f'tr[data-wp="{w["index"]}"] td').nth(3)
        expect(cell).to_have_text(" / ".join(f"{w['pressures_kpa'][c]:.1f}" for c in channels))
    # the chart: a line per channel, one held value per step
    n_steps = len(plan["steps"])
    expect(page.locator("#plan-chart polyline.series")).to_have_count(6)
    for c in channels:
        expect(page.locator(f'#plan-chart polyline[data-channel="{c}"]')).to_have_attribute(
            "data-steps", str(n_steps))
    # the arm at the last waypoint, in its two segments (GET /arm?model=two's lengths)
    canvas = page.locator("#plan-canvas")
    expect(canvas).to_have_attribute("data-backbone", re.compile(r"^[1-9]"))
    expect(canvas).to_have_attribute("data-segments", "2")
    expect(canvas).to_have_attribute("data-sheets", "")
    legend = page.locator("#plan-legend").inner_text()
    for seg in arm.segments:
        assert f"segment {seg.name}" in legend
    ui.screenshot("arms-two-segment-plan")


def test_a_two_segment_runs_report_reads_with_its_six_channels(ui, server):
    channels = list(load_arm(TWO).channel_names)
    run_id = server.written_run
    page = ui.open(f"/#history/{run_id}")
    table = page.locator("#report-table")
    expect(table.locator("th").nth(3)).to_have_text(f"{' / '.join(channels)} (kPa)")
    report = server.api("GET", f"/runs/{run_id}/report")
    assert report["channels"] == channels
    first = report["waypoints"][0]
    expect(table.locator("tbody tr").first.locator("td").nth(3)).to_have_text(
        " / ".join(f"{first['pressures_kpa'][c]:.2f}" for c in channels))
    expect(table.locator("tbody tr").first.locator("td").nth(7)).to_have_text("0.10")
    ui.screenshot("arms-two-segment-report")


@pytest.fixture(scope="module")
def two_serve(tmp_path_factory, playwright_browser):
    """``br2lab serve --arm br2-two-segment`` (``BR2LAB_ARM``): the simulated rig drives its
    six channels, on a rig file whose twins settle at once (the shipped one's five samples a
    step reach back before its regulators settle while the lattice-less arm's digitizer solves
    the rod at each reading: tests/service/test_service_arm.py)."""
    work = tmp_path_factory.mktemp("web-two-serve")
    s = Server(work, rig=fast_rig(work, "fast", settle_s=1.0), env={"BR2LAB_ARM": TWO})
    yield s
    s.stop()


@pytest.fixture
def two_ui(playwright_browser, two_serve, artifacts):
    two_serve.make_idle()
    context = playwright_browser.new_context(viewport=VIEWPORT, accept_downloads=True)
    context.set_default_timeout(UI_CEILING_MS)
    b = Browser(context.new_page(), two_serve, artifacts)
    yield b
    context.close()
    assert not b.errors, b.errors
    assert b.requests and not b.offsite_requests(), b.offsite_requests()


def test_a_two_segment_run_shows_six_gauges_its_charts_and_its_report(two_ui):
    """On the two-segment arm's own service: plan, run, watch and read the report, each view
    by its six channels."""
    arm = load_arm(TWO)
    channels = list(arm.channel_names)
    page = two_ui.open("/#plan")
    expect(page.locator("#view-plan")).to_have_attribute("data-arm", TWO)
    expect(page.locator("#method-continuous")).to_be_checked()
    for i, point in enumerate(_targets_cm()):
        page.click("#wp-add")
        for k, value in enumerate(point):
            page.fill(f'#wp-body tr[data-row="{i}"] input[data-k="{k}"]', str(value))
    with page.expect_response(lambda r: r.url.endswith("/plan")) as reply:
        page.click("#plan-button")
    n_steps = len(reply.value.json()["steps"])
    page.fill("#label", "two-segment web run")
    page.click("#run-button")
    expect(page).to_have_url(re.compile(r"#run/\d+$"))
    run_id = int(page.url.rsplit("/", 1)[1])
    expect(page.locator("#run-state")).to_have_text("done")

    # six gauges, each full at its channel's limit, the groups said
    gauges = page.locator("#run-gauges .gauge")
    expect(gauges).to_have_count(6)
    limits = two_ui.server.api("GET", "/health")["limits_kpa"]
    for i, c in enumerate(channels):
        assert gauges.nth(i).get_attribute("data-channel") == c
        assert float(gauges.nth(i).get_attribute("data-limit")) == pytest.approx(limits[c],
                                                                                 abs=0.05)
    note = page.locator("#run-gauges p").inner_text()
    for group in arm.exclusive:
        assert f"{' and '.join(group)} never together" in note
    # the run's chart: a planned line and the applied dots of every channel, every step
    for c in channels:
        expect(page.locator(f'#run-chart polyline[data-channel="{c}"]')).to_have_attribute(
            "data-steps", str(n_steps))
        expect(page.locator(f'#run-chart circle.applied[data-channel="{c}"]')).to_have_count(
            n_steps)
    expect(page.locator("#run-canvas")).to_have_attribute("data-segments", "2")
    two_ui.screenshot("arms-two-segment-run")

    # the report: its six channels, each tip measured where the model put it
    page.click("#run-report-link")
    expect(page).to_have_url(re.compile(rf"#history/{run_id}$"))
    table = page.locator("#report-table")
    expect(table.locator("th").nth(3)).to_have_text(f"{' / '.join(channels)} (kPa)")
    rows = table.locator("tbody tr")
    expect(rows).to_have_count(2)
    for i in (0, 1):
        assert 0 <= number_in(rows.nth(i).locator("td").nth(7).inner_text()) < 0.2
