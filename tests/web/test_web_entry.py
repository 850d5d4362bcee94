"""Entering waypoints and the token: errors by the field they concern, table editing, CSV paste,
picking a point on the workspace, the token asked for once and kept for the session."""

from __future__ import annotations

import pytest

from tests.web.webui import TOKEN, cm_rows, expect

pytestmark = pytest.mark.browser


def fill_rows(page, rows):
    for i, point in enumerate(rows):
        page.click("#wp-add")
        for k, value in enumerate(point):
            page.fill(f'#wp-body tr[data-row="{i}"] input[data-k="{k}"]', value)


def test_bad_waypoint_shows_its_error_next_to_the_field(ui):
    page = ui.open("/#plan")
    page.check("#method-exact")
    fill_rows(page, [("6.94", "-1.16", "-29.83"), ("500", "0", "-20"), ("10", "abc", "-20")])

    # typed nonsense is caught in the page, at the coordinate
    page.click("#plan-button")
    row2 = page.locator('[data-field="waypoints.2"]')
    expect(row2).to_contain_text('y: "abc" is not a number')
    expect(page.locator('#wp-body tr[data-row="2"] input[data-k="1"]')).to_have_attribute(
        "aria-invalid", "true")

    # the service's 422 goes next to the waypoint it names, and only there
    page.fill('#wp-body tr[data-row="2"] input[data-k="1"]', "0")
    page.click("#plan-button")
    row1 = page.locator('[data-field="waypoints.1"]')
    expect(row1).to_contain_text("m from the base")
    expect(page.locator('[data-field="waypoints.0"]')).to_have_text("")
    expect(row2).to_have_text("")
    expect(page.locator('#wp-body tr[data-row="1"] input[data-k="0"]')).to_have_attribute(
        "aria-invalid", "true")
    expect(page.locator("#plan-status")).to_contain_text("refused")

    # a load past the limit: the service's message by the load field
    page.fill('#wp-body tr[data-row="1"] input[data-k="0"]', "15")
    page.fill("#load", "90")
    page.click("#plan-button")
    expect(page.locator("#err-load_g")).to_contain_text("50")
    expect(row1).to_have_text("")
    ui.screenshot("errors")

    # a bad settle time, refused by the service at the start of a run, by its field
    page.fill("#load", "0")
    page.fill("#settle", "-1")
    page.click("#run-button")
    page.locator("#confirm-dialog").get_by_role("button", name="Run anyway").click()   # 2 misses
    expect(page.locator("#err-settle_s")).to_contain_text("greater than or equal to 0")


def test_waypoint_table_edit_reorder_delete_paste_pick(ui):
    page = ui.open("/#plan")
    fill_rows(page, [("1", "2", "-30"), ("3", "4", "-29")])
    page.click('#wp-body tr[data-row="1"] button[data-act="up"]')
    assert cm_rows(page) == [["3", "4", "-29"], ["1", "2", "-30"]]
    page.click('#wp-body tr[data-row="0"] button[data-act="down"]')
    assert cm_rows(page) == [["1", "2", "-30"], ["3", "4", "-29"]]
    page.click('#wp-body tr[data-row="0"] button[data-act="del"]')
    assert cm_rows(page) == [["3", "4", "-29"]]

    # paste: a bad line is refused with its number, a good paste replaces the table
    page.click("#wp-paste")
    page.fill("#paste-text", "1, 2, 3\n4, 5\n")
    page.click("#paste-replace")
    expect(page.locator("#paste-error")).to_contain_text("line 2")
    page.fill("#paste-text", "x\ty\tz\n6.94\t-1.16\t-29.83\n18.84;0;-19.9\n")
    page.click("#paste-replace")
    expect(page.locator("#paste-dialog")).to_be_hidden()
    assert cm_rows(page) == [["6.94", "-1.16", "-29.83"], ["18.84", "0", "-19.9"]]
    expect(page.locator("#plan-canvas")).to_have_attribute("data-pending", "2")

    # another load: the workspace of that load is fetched and drawn
    page.fill("#load", "20")
    expect(page.locator("#view-plan")).to_have_attribute("data-workspace-load", "20")
    expect(page.locator("#ws-caption")).to_contain_text("load 20 g")
    page.fill("#load", "0")
    expect(page.locator("#view-plan")).to_have_attribute("data-workspace-load", "0")

    # pick a lattice point of the rot2 half on the 3D view (Top view: nothing in front of it)
    expect(page.locator("#view-plan")).to_have_attribute("data-workspace-load", "0")
    page.click("#view-plan [data-preset=top]")
    page.check("#pick-toggle")
    node = page.evaluate("""() => {
        const v = window.br2lab.planView();
        v.draw();
        const s = v.screenOfNode('rot2', 40, 20);
        return {x: s.x, y: s.y, tip: v.ws.rot2[40][20]};
    }""")
    box = page.locator("#plan-canvas").bounding_box()
    page.mouse.click(box["x"] + node["x"], box["y"] + node["y"])
    expect(page.locator("#wp-body tr[data-row]")).to_have_count(3)
    expected = [f"{100 * v:.2f}" for v in node["tip"]]
    assert cm_rows(page)[2] == expected
    expect(page.locator("#plan-canvas")).to_have_attribute("data-pending", "3")


def test_token_asked_once_and_kept_for_the_session(ui):
    page = ui.open("/#plan", token=False)
    dialog = page.locator("#token-dialog")
    expect(dialog).to_be_visible()
    page.fill("#token-input", TOKEN)
    page.click("#token-save")
    expect(dialog).to_be_hidden()
    expect(page.locator("#token-button")).to_have_text("token ✓")
    page.reload()
    expect(page.locator("#rig-state")).not_to_have_text("…")
    expect(dialog).to_be_hidden()
    assert page.evaluate("sessionStorage.getItem('br2lab.token')") == TOKEN

    # a wrong token is asked for again when the service refuses it
    page.evaluate("sessionStorage.setItem('br2lab.token', 'wrong')")
    page.click("#tabs a[data-view=plan]")
    page.click("#wp-example")
    page.check("#method-exact")
    page.fill("#settle", "0")
    page.click("#run-button")
    expect(dialog).to_be_visible()
    expect(page.locator("#token-error")).to_contain_text("refused")
    page.fill("#token-input", TOKEN)
    page.click("#token-save")
    expect(page.locator("#run-status")).to_contain_text("started")


def test_policies_from_the_service_and_both_methods(ui):
    cards = ui.server.api("GET", "/policies")
    page = ui.open("/#plan")
    expect(page.locator("#policy-note")).not_to_have_text("")
    page.click("#wp-example")
    if not cards:       # nothing shipped: the policy method is offered, exact is the default
        expect(page.locator("#method-exact")).to_be_checked()
        expect(page.locator("#policy-note")).to_contain_text("No policies")
        return
    names = [c["name"] for c in cards]
    assert page.eval_on_selector_all("#policy option", "os => os.map(o => o.value)") == names
    default = next((c["name"] for c in cards if c.get("default")), names[0])
    expect(page.locator("#policy")).to_have_value(default)
    expect(page.locator("#method-policy")).to_be_checked()
    page.click("#plan-button")
    expect(page.locator("#plan-status")).to_contain_text(f"policy ({default})")
    page.check("#method-exact")
    expect(page.locator("#policy")).to_be_disabled()
    page.click("#plan-button")
    expect(page.locator("#plan-status")).to_contain_text("· exact")
