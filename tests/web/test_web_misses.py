"""Plans that say when they miss, and the run as the operator watches it: a waypoint the plan
misses is red with its size, the plan's warnings are in words, a plan with misses runs only
after a confirmation (a cancel sends no run); the tolerance is sent; waypoints are numbered
from 1 and the optimum is Table I's. The run shows "step k of n" with elapsed and remaining
time, the gauges fall to the vented pressures, and the arm is drawn (GET /backbone); the 3D
view fills its canvas and zooms about the cursor."""

from __future__ import annotations

import re

import pytest

from tests.web.webui import expect, wait_for_colour

pytestmark = pytest.mark.browser

BACKBONE_RGB = (15, 118, 110)         # view3d.js BACKBONE_COLOUR
BAD_RGB = "rgb(185, 28, 28)"          # app.css --bad


def plan_with(page, policy: str | None = None) -> dict:
    """Plan the paper's four waypoints; the plan the service replied."""
    page.click("#wp-example")
    if policy:
        page.check("#method-policy")
        page.select_option("#policy", policy)
    else:
        page.check("#method-exact")
    with page.expect_response(lambda r: r.url.endswith("/plan")) as reply:
        page.click("#plan-button")
    return reply.value.json()


def test_a_miss_is_red_with_its_size_and_running_it_asks_first(ui):
    page = ui.open("/#plan")
    expect(page.locator("#tolerance")).to_have_value("1.5")       # the service's default, in cm
    # the paper's policy at 0 g stops short of waypoint 2 (issue 12's example)
    plan = plan_with(page, "paper")
    assert ui.posted("/plan")[-1]["tolerance_m"] == pytest.approx(0.015)
    misses = [w for w in plan["waypoints"] if not w["on_target"]]
    assert [w["index"] for w in misses] == [1] and misses[0]["reachable"]
    size = f"{100 * misses[0]['predicted_error_m']:.2f}"

    # next to the waypoint (row 2, numbered from 1) and in the plan's table: red, with its size
    cell = page.locator('[data-plan-cell="1"]')
    expect(cell).to_have_text(f"✗ misses {size}")
    expect(cell).to_have_css("color", BAD_RGB)
    expect(page.locator('[data-plan-cell="0"]')).to_contain_text("✓")
    assert page.locator("#wp-body td.idx").all_inner_texts() == ["1", "2", "3", "4"]
    row = page.locator('#plan-waypoints tr[data-wp="1"]')
    expect(row).to_have_class(re.compile(r"\bmiss\b"))
    expect(row.locator("td").first).to_have_text("2")
    expect(row).to_contain_text(f"misses by {size} cm")
    expect(row.locator("td.predicted")).to_have_css("color", BAD_RGB)
    expect(page.locator("#plan-canvas")).to_have_attribute("data-misses", "1")
    # the plan's warnings, in words
    warnings = page.locator("#plan-warnings li")
    expect(warnings).to_have_count(1)
    expect(warnings.first).to_have_text(plan["warnings"][0])
    expect(warnings.first).to_contain_text(f"waypoint 2 misses by {size} cm")
    expect(page.locator("#plan-status")).to_contain_text("1 misses the tolerance of 1.50 cm")
    # one meaning of the optimum: Table I's, beside the exact planner's steps
    heads = page.locator("#plan-waypoints thead th").all_inner_texts()
    assert "optimum (Table I)" in heads and "exact planner" in heads
    col = heads.index("optimum (Table I)")
    cells = page.locator(f"#plan-waypoints tbody td:nth-child({col + 1})")
    shown = [int(t) for t in cells.all_inner_texts()]
    assert shown == [w["optimal_steps"] for w in plan["waypoints"]]
    ui.at_widths("plan-miss")

    # running it asks first; a cancel sends no run, and the e-stop still takes clicks
    page.fill("#settle", "0")
    page.click("#run-button")
    dialog = page.locator("#confirm-dialog")
    expect(dialog).to_contain_text("Run a plan that misses?")
    expect(dialog).to_contain_text(f"waypoint 2 misses by {size} cm")
    page.locator("#estop").click(trial=True)
    ui.screenshot("plan-miss-confirm")
    dialog.get_by_role("button", name="Cancel").click()
    expect(dialog).to_be_hidden()
    expect(page.locator("#run-status")).to_have_text("Not started.")
    assert ui.posted("/runs") == []
    assert page.url.endswith("#plan")

    # a tolerance past the service's bound is refused by its field (continuous sent too)
    page.check("#continuous")
    page.fill("#tolerance", "12")
    expect(page.locator("#view-plan")).to_have_class(re.compile(r"\bstale\b"))
    page.click("#plan-button")
    expect(page.locator('.field-error[data-field="tolerance_m"]')).to_contain_text("0.1")
    expect(page.locator("#tolerance")).to_have_attribute("aria-invalid", "true")
    assert ui.posted("/plan")[-1]["tolerance_m"] == pytest.approx(0.12)
    assert ui.posted("/plan")[-1]["continuous"] is True
    page.uncheck("#continuous")

    # the exact method reaches every waypoint: nothing misses, the run starts unasked
    page.fill("#tolerance", "1.5")
    page.check("#method-exact")
    page.click("#plan-button")
    expect(page.locator("#plan-status")).to_contain_text("all within 1.50 cm")
    expect(page.locator("#plan-warnings")).to_be_hidden()
    expect(cell).to_contain_text("✓")
    page.click("#run-button")
    expect(page).to_have_url(re.compile(r"#run/\d+$"))
    (body,) = ui.posted("/runs")
    assert body["plan"]["method"] == "exact" and body["plan"]["warnings"] == []
    expect(page.locator("#run-state")).to_have_text("done")


def test_the_run_shows_step_k_of_n_time_gauges_and_the_arm(ui):
    page = ui.open("/#plan")
    plan = plan_with(page)
    n = len(plan["steps"])
    # the arm at the selected waypoint (the last by default) on the plan's 3D view
    expect(page.locator("#plan-canvas")).to_have_attribute("data-backbone", re.compile(r"^[1-9]"))
    page.wait_for_function("() => window.br2lab.planView().layers.backbone !== null")
    wait_for_colour(page, "#plan-canvas", BACKBONE_RGB, 100)
    page.click('#plan-waypoints tr[data-wp="0"]')                 # another waypoint: redrawn
    expect(page.locator("#plan-canvas")).to_have_attribute("data-backbone", re.compile(r"^[1-9]"))

    page.fill("#settle", "0.2")
    page.click("#run-button")
    expect(page).to_have_url(re.compile(r"#run/\d+$"))
    progress = page.locator("#run-progress")
    expect(progress).to_have_text(re.compile(rf"^step ([2-9]|1\d) of {n}, waypoint \d of 4"))
    time_line = page.locator("#run-time")
    expect(time_line).to_contain_text("elapsed")
    expect(time_line).to_contain_text("remaining ≈")
    remaining = float(time_line.get_attribute("data-remaining"))
    assert 0 < remaining < n * 1.0, remaining
    # while the arm is pressurised the gauges show it (and the run's setpoint beside)
    gauge = '#run-gauges .gauge[data-channel="{}"]'
    expect(page.locator(gauge.format("bend"))).not_to_have_attribute("data-kpa", "0.0")
    expect(page.locator("#run-gauges")).to_contain_text("→")
    ui.screenshot("run-live")

    expect(page.locator("#run-state")).to_have_text("done")
    expect(progress).to_contain_text(f"step {n} of {n}, waypoint 4 of 4")
    expect(time_line).to_contain_text("took")
    assert float(time_line.get_attribute("data-elapsed")) > 0.2 * n * 0.5
    # after the run the bridge vents: the gauges show what it reports, not the last setpoint
    expect(page.locator("#rig-vented")).to_have_text("vented")
    for channel in ("bend", "rot1", "rot2"):
        expect(page.locator(gauge.format(channel))).to_have_attribute("data-kpa", "0.0")
    expect(page.locator("#run-gauges")).not_to_contain_text("→")
    expect(page.locator("#run-gauges")).to_contain_text("Vented")

    # the arm at the last setpoint, from GET /backbone, drawn on the run's 3D view
    backbones = [u for u in ui.requests if "/backbone?" in u]
    assert backbones, ui.requests
    expect(page.locator("#run-canvas")).to_have_attribute("data-backbone", re.compile(r"^[1-9]"))
    label = page.evaluate("() => window.br2lab.runView().layers.backbone.label")
    assert label.startswith(f"the arm at step {n} "), label
    wait_for_colour(page, "#run-canvas", BACKBONE_RGB, 100)
    ui.at_widths("run-done")


def test_the_workspace_fills_its_canvas_and_zooms_about_the_cursor(ui):
    page = ui.open("/#plan")
    expect(page.locator("#view-plan")).to_have_attribute("data-workspace-load", "0")
    canvas = page.locator("#plan-canvas")
    box = canvas.bounding_box()
    extent = page.evaluate("""() => {
        const v = window.br2lab.planView();
        v.draw();
        let x0 = Infinity, x1 = -Infinity, y0 = Infinity, y1 = -Infinity;
        for (const half of ['rot1', 'rot2']) for (const row of v.ws[half]) for (const p of row) {
            const s = v.screenOf(p);
            x0 = Math.min(x0, s.x); x1 = Math.max(x1, s.x);
            y0 = Math.min(y0, s.y); y1 = Math.max(y1, s.y);
        }
        return {x0, x1, y0, y1, w: v.size.w, h: v.size.h};
    }""")
    # framed to the lattice: inside the canvas, and filling it along one side at least
    assert extent["x0"] >= 0 and extent["y0"] >= 0, extent
    assert extent["x1"] <= extent["w"] and extent["y1"] <= extent["h"], extent
    fill = max((extent["x1"] - extent["x0"]) / extent["w"],
               (extent["y1"] - extent["y0"]) / extent["h"])
    assert fill > 0.8, extent

    # the wheel zooms about the cursor: the node under it stays, the others move away
    where = "([i, j]) => window.br2lab.planView().screenOfNode('rot2', i, j)"
    under, other = page.evaluate(where, [40, 20]), page.evaluate(where, [5, 5])
    page.mouse.move(box["x"] + under["x"], box["y"] + under["y"])
    page.mouse.wheel(0, -400)
    page.wait_for_function("() => window.br2lab.planView().cam.zoom > 1.5")
    under2, other2 = page.evaluate(where, [40, 20]), page.evaluate(where, [5, 5])
    assert abs(under2["x"] - under["x"]) < 1.5, (under, under2)
    assert abs(under2["y"] - under["y"]) < 1.5, (under, under2)
    spread = abs(other["x"] - under["x"]) + abs(other["y"] - under["y"])
    spread2 = abs(other2["x"] - under2["x"]) + abs(other2["y"] - under2["y"])
    assert spread2 > 1.5 * spread, (spread, spread2)
    ui.screenshot("plan-workspace")
