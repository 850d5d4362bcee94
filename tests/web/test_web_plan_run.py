"""The day in the lab, in a real browser: enter waypoints, plan, see the path on the workspace and
the pressures, run to completion with live progress, read the Table II report, download CSV."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from tests.web.webui import TOKEN, cm_rows, expect, number_in

pytestmark = pytest.mark.browser

# Table II's first two waypoints (reachable) and one far outside the workspace (unreachable).
WAYPOINTS_CM = [("6.94", "-1.16", "-29.83"), ("18.84", "0", "-19.9")]
UNREACHABLE_CM = "25, 0, -10"


def test_plan_run_report(ui):
    page = ui.open("/#plan")
    # the token is taken from the address, kept for the session, and stripped from the URL
    expect(page.locator("#token-button")).to_have_text("token ✓")
    assert "token=" not in page.url
    assert page.evaluate("sessionStorage.getItem('br2lab.token')") == TOKEN
    expect(page.locator("#view-plan")).to_have_attribute("data-workspace-load", "0")

    # two waypoints typed in, a third pasted as CSV (appended)
    for i, point in enumerate(WAYPOINTS_CM):
        page.click("#wp-add")
        for k, value in enumerate(point):
            page.fill(f'#wp-body tr[data-row="{i}"] input[data-k="{k}"]', value)
    page.click("#wp-paste")
    page.fill("#paste-text", f"x, y, z\n{UNREACHABLE_CM}\n")
    page.click("#paste-append")
    assert cm_rows(page) == [list(p) for p in WAYPOINTS_CM] + [["25", "0", "-10"]]

    # both methods are offered; plan with the exact one (no shipped policy is needed)
    expect(page.locator("#method-policy")).to_be_visible()
    page.check("#method-exact")
    page.click("#plan-button")
    status = page.locator("#plan-status")
    expect(status).to_contain_text("steps for 3 waypoints")
    expect(status).to_contain_text("1 unreachable")
    n_steps = int(number_in(status.inner_text()))
    assert n_steps > 10

    # the path is drawn on the workspace: every step, both targets, the unreachable marked
    canvas = page.locator("#plan-canvas")
    expect(canvas).to_have_attribute("data-path-steps", str(n_steps))
    expect(canvas).to_have_attribute("data-waypoints", "3")
    expect(canvas).to_have_attribute("data-unreachable", "1")
    expect(canvas).to_have_attribute("data-pending", "0")
    # the chart holds one held value per step for each actuator
    for channel in ("bend", "rot1", "rot2"):
        expect(page.locator(f"#plan-chart polyline.{channel}")).to_have_attribute(
            "data-steps", str(n_steps))
    # the unreachable waypoint is flagged in the table, with its nearest reachable point
    expect(page.locator('[data-plan-cell="2"]')).to_contain_text("✗")
    expect(page.locator('[data-plan-cell="0"]')).to_contain_text("✓")
    rows = page.locator("#plan-waypoints tbody tr")
    expect(rows).to_have_count(3)
    expect(rows.nth(2)).to_contain_text("nearest")
    expect(page.locator("#plan-waypoints tbody tr.miss")).to_have_count(1)
    # a drag rotates the view: a lattice node moves on the screen
    where = "() => window.br2lab.planView().screenOfNode('rot1', 30, 10)"
    before = page.evaluate(where)
    box = canvas.bounding_box()
    page.mouse.move(box["x"] + 200, box["y"] + 200)
    page.mouse.down()
    page.mouse.move(box["x"] + 320, box["y"] + 240, steps=4)
    page.mouse.up()
    after = page.evaluate(where)
    assert abs(after["x"] - before["x"]) + abs(after["y"] - before["y"]) > 20, (before, after)
    page.click("#view-plan [data-preset=iso]")
    reset = page.evaluate(where)                  # the 3D preset puts it back
    assert abs(reset["x"] - before["x"]) + abs(reset["y"] - before["y"]) < 1, (before, reset)
    ui.screenshot("plan")

    # editing after planning makes the plan stale, planning again makes it fresh
    page.fill('#wp-body tr[data-row="0"] input[data-k="0"]', "6.9")
    expect(page.locator("#view-plan")).to_have_class(re.compile(r"\bstale\b"))
    expect(canvas).to_have_attribute("data-path-steps", "0")
    page.click("#plan-button")
    expect(page.locator("#view-plan")).not_to_have_class(re.compile(r"\bstale\b"))

    # run it, fast, with a label
    page.fill("#settle", "0.05")
    page.fill("#label", "web run")
    page.click("#run-button")
    # one waypoint is out of reach, so the plan misses it: the UI asks first
    dialog = page.locator("#confirm-dialog")
    expect(dialog).to_contain_text("waypoint 3 misses by")
    dialog.get_by_role("button", name="Run anyway").click()
    expect(page).to_have_url(re.compile(r"#run/\d+$"))
    run_id = int(page.url.rsplit("/", 1)[1])
    expect(page.locator("#run-title")).to_have_text(f"Run {run_id} — web run")
    expect(page.locator("#run-state")).to_have_text("done")
    progress = page.locator("#run-progress")
    expect(progress).to_have_attribute("data-total", str(n_steps))
    expect(progress).to_have_attribute("data-applied", str(n_steps))
    expect(progress).to_contain_text(f"step {n_steps} of {n_steps}")
    expect(progress).to_contain_text(f"{n_steps} of {n_steps} setpoints applied")
    # one sample a step from the simulated digitizer, shown against the prediction
    expect(page.locator("#samples-table tbody tr")).to_have_count(n_steps)
    expect(page.locator("#run-canvas")).to_have_attribute("data-samples", str(n_steps))
    expect(page.locator("#run-chart circle.applied.bend")).to_have_count(n_steps)
    expect(page.locator("#run-events")).to_contain_text("state done")
    expect(page.locator("#run-abort")).to_be_disabled()
    expect(page.locator("#rig-vented")).to_have_text("vented")
    ui.screenshot("run")

    # the report: Table II per waypoint, measured errors for the reachable ones
    page.click("#run-report-link")
    expect(page).to_have_url(re.compile(rf"#history/{run_id}$"))
    expect(page.locator("#report-title")).to_have_text(f"Run {run_id} — web run")
    report = page.locator("#report-table tbody tr")
    expect(report).to_have_count(3)
    for i in (0, 1):
        measured = report.nth(i).locator("td").nth(7).inner_text()
        assert 0 <= number_in(measured) < 10, measured
    expect(report.nth(2)).to_contain_text("no (")
    expect(page.locator("#report-summary")).to_contain_text(
        "Reachable waypoints: 2 of 3 (2 measured)")
    expect(page.locator(f'#runs-table tr[data-run="{run_id}"]')).to_contain_text("web run")
    ui.screenshot("history")

    # the CSV download is the service's report
    with page.expect_download() as download:
        page.click("#dl-report-csv")
    csv_text = Path(download.value.path()).read_text()
    table = [line for line in csv_text.splitlines() if not line.startswith("# ")]
    assert table[0].startswith("waypoint,target_x_cm") and "# run_id:" in csv_text
    assert len(table) == 4


def test_history_lists_runs_and_reuses_waypoints(ui):
    """Run from the API, then open History fresh: the run is listed, its waypoints go to Plan."""
    plan = ui.server.api("POST", "/plan", {"waypoints": [[0.0694, -0.0116, -0.2983]],
                                           "method": "exact"})
    created = ui.server.api("POST", "/runs", {"plan": plan, "settle_s": 0.0, "label": "api run"},
                            auth=True)
    page = ui.open(f"/#history/{created['id']}")
    expect(page.locator("#report-title")).to_contain_text(f"Run {created['id']}")
    expect(page.locator(f'#runs-table tr[data-run="{created["id"]}"]')).to_contain_text("api run")
    page.click("#report-reuse")
    expect(page).to_have_url(re.compile(r"#plan$"))
    expect(page.locator("#wp-body tr[data-row]")).to_have_count(1)
    assert cm_rows(page) == [["6.94", "-1.16", "-29.83"]]


def test_pause_resume_abort(ui):
    page = ui.open("/#plan")
    page.click("#wp-example")
    page.check("#method-exact")
    page.fill("#settle", "0.3")
    page.click("#run-button")
    expect(page).to_have_url(re.compile(r"#run/\d+$"))
    state = page.locator("#run-state")
    expect(state).to_have_text("running")
    expect(page.locator("#run-resume")).to_be_disabled()

    page.fill("#run-pause-reason", "hanging the 6 g load")
    page.click("#run-pause")
    expect(state).to_have_text("paused")
    expect(page.locator("#run-reason")).to_have_text("paused by the operator: hanging the 6 g load")
    expect(page.locator("#rig-exec")).to_contain_text("paused")
    expect(page.locator("#run-pause")).to_be_disabled()
    held = page.locator("#run-progress").get_attribute("data-applied")
    # a reload replays the run's events: the same step, still paused
    page.reload()
    expect(state).to_have_text("paused")
    expect(page.locator("#run-progress")).to_have_attribute("data-applied", held)
    expect(page.locator("#run-resume")).to_be_enabled()
    page.click("#run-resume")
    expect(state).to_have_text("running")
    expect(page.locator("#run-progress")).not_to_have_attribute("data-applied", held)

    page.click("#run-abort")
    expect(state).to_have_text("aborted")
    expect(page.locator("#run-reason")).to_contain_text("aborted")
    for button in ("#run-pause", "#run-resume", "#run-abort"):
        expect(page.locator(button)).to_be_disabled()
    expect(page.locator("#rig-vented")).to_have_text("vented")


def test_a_run_with_a_settle_too_short_for_the_regulators_says_so(ui):
    short = ui.server.run([[0.069418, -0.011553, -0.298296]], settle_s=0.01, label="hasty")
    page = ui.open(f"/#run/{short}")
    warnings = page.locator("#run-warnings")
    expect(warnings).to_be_visible()
    expect(warnings).to_contain_text("settle_s 0.01 s is shorter than the regulators take")
    calm = ui.server.run([[0.069418, -0.011553, -0.298296]], settle_s=0.3, label="calm")
    page = ui.open(f"/#run/{calm}")
    expect(page.locator("#run-load")).to_contain_text("planned")
    expect(warnings).to_be_hidden()
