"""The loop in the browser, on a simulated arm that is not the model: two calibration sessions
(unloaded and loaded) followed as runs, a fit refused by the field it names and then made, the
model's card, the model chosen and carried by the next plan; a run with the loop closed on the
measured tip, refused by its field when out of bounds, showing its corrections per waypoint."""

from __future__ import annotations

import re

import pytest

from br2lab.service.schemas import PAPER_WAYPOINTS
from tests.web.webui import Server, expect, fast_rig

pytestmark = pytest.mark.browser

ARM = """[arm]
random = 5
bend_play_kpa = 0.0
rot1_play_kpa = 0.0
rot2_play_kpa = 0.0
stiffening_bend_per_kpa = 0.0
stiffening_rot_per_kpa = 0.0
tip_mass_g = 0.0
rot1_gain = 1.0
"""
FIT = "bend_stiffness_nm2, kappa_max_per_m, tau_max_rad_per_m, tip_mass_g"


@pytest.fixture(scope="module")
def loop_server(tmp_path_factory, playwright_browser):
    folder = tmp_path_factory.mktemp("web-loop")
    s = Server(folder, rig=fast_rig(folder, "sim-arm5", digitizer_lines="noise_m = 0.0", arm=ARM))
    yield s
    s.stop()


def session(page, load: str, points: int) -> int:
    """Start a calibration session from the Calibrate view, follow it to its end; its id."""
    page.goto(page.url.split("#")[0] + "#calibrate")
    page.fill("#cal-load", load)
    page.fill("#cal-points", str(points))
    page.fill("#cal-settle", "0.02")
    page.click("#cal-start")
    expect(page).to_have_url(re.compile(r"#run/\d+$"))
    run_id = int(page.url.rsplit("/", 1)[1])
    expect(page.locator("#run-kind")).to_have_text("calibration session")
    expect(page.locator("#run-state")).to_have_text("done")
    expect(page.locator("#run-result")).to_contain_text(f"{float(load):.1f} g on the tip")
    return run_id


def test_calibrate_fit_choose_and_plan_on_the_fitted_model(ui, loop_server):
    ui.server = loop_server
    api = loop_server.api("GET", "/openapi.json")["components"]["schemas"]
    points = {k: int(v) for k, v in api["CalibrationRequest"]["properties"]["points"].items()
              if k in ("default", "minimum")}
    page = ui.open("/#calibrate")
    expect(page.locator("#cal-points")).to_have_value(str(points["default"]))
    expect(page.locator("#cal-points-hint")).to_contain_text(f"{points['minimum']}–")
    expect(page.locator("#cal-session-panel .explain")).to_contain_text("known load")
    unloaded = session(page, "0", points["minimum"])
    loaded = session(page, "20", points["minimum"])

    page.goto(loop_server.url + "/#calibrate")
    for run_id in (unloaded, loaded):
        expect(page.locator(f'#cal-runs tr[data-session="{run_id}"]')).to_contain_text("done")
    # one session and the whole default family: too few points, refused by the field
    page.check(f'#cal-runs input[data-run="{unloaded}"]')
    page.fill("#fit-name", "arm5")
    page.click("#fit-button")
    status = page.locator("#fit-status")
    expect(status).to_have_attribute("data-state", "refused")
    expect(status).to_contain_text("refused the fit, naming runs")
    expect(page.locator('#cal-fit-panel .field-error[data-field="runs"]')).to_contain_text(
        "measured tips")
    assert "arm5" not in {m["name"] for m in loop_server.api("GET", "/models")}

    # both sessions, fewer parameters, 2-fold held-out error: it works for seconds, then the card
    page.check(f'#cal-runs input[data-run="{loaded}"]')
    page.fill("#fit-params", FIT)
    page.fill("#fit-folds", "2")
    page.click("#fit-button")
    expect(status).to_have_attribute("data-state", "working")
    expect(status).to_contain_text("Fitting")
    expect(page).to_have_url(re.compile(r"#calibrate/arm5$"))
    (body,) = [b for b in ui.posted("/models") if sorted(b["runs"]) == [unloaded, loaded]]
    assert body["fit"] == [p.strip() for p in FIT.split(",")] and body["folds"] == 2
    card = loop_server.api("GET", "/models/arm5")
    fit = card["fit"]
    expect(page.locator("#card-title")).to_have_text("Model arm5")
    figures = page.locator("#card-fit")
    expect(figures).to_contain_text(f"{1000 * fit['rms_m']:.2f} mm")
    expect(figures).to_contain_text(f"{1000 * fit['kfold_rms_m']:.2f} mm")
    expect(figures).to_contain_text("2-fold")
    stiffness = page.locator("#card-params tr.fitted", has_text="bend_stiffness_nm2")
    expect(stiffness).to_contain_text("N m^2")
    expect(stiffness).to_contain_text("±")
    expect(page.locator("#card-params tr.fitted")).to_have_count(4)
    n = fit["n_points"]
    assert n == 2 * points["minimum"]
    expect(page.locator("#card-residuals rect.bar.after")).to_have_count(n)
    expect(page.locator("#card-residual-table tbody tr")).to_have_count(n)
    ui.at_widths("calibrate-card")

    # chosen for plans and runs: kept in the page, shown in the Plan view, sent with the plan
    page.click("#card-use")
    expect(page.locator("#chosen-model")).to_have_text("arm5")
    expect(page.locator('#models-table input[value="arm5"]')).to_be_checked()
    page.click("#tabs a[data-view=plan]")
    expect(page.locator("#plan-model")).to_have_text("arm5")
    expect(page.locator("#ws-caption")).to_contain_text("model arm5")
    page.click("#wp-add")
    for k, v in enumerate(("6.94", "-1.16", "-29.83")):
        page.fill(f'#wp-body tr[data-row="0"] input[data-k="{k}"]', v)
    page.check("#method-exact")
    with page.expect_response(lambda r: r.url.endswith("/plan")) as reply:
        page.click("#plan-button")
    assert ui.posted("/plan")[-1]["model"] == "arm5"
    assert reply.value.json()["model_hash"] == card["hash"]
    expect(page.locator("#plan-table")).to_contain_text(f"Model {card['hash']}")
    ui.screenshot("plan-fitted-model")


def test_a_closed_loop_run_shows_its_corrections(ui, loop_server):
    ui.server = loop_server
    page = ui.open("/#plan")
    page.click("#wp-paste")
    page.fill("#paste-text", "\n".join(", ".join(f"{100 * v:.2f}" for v in p)
                                       for p in PAPER_WAYPOINTS[:2]))
    page.click("#paste-replace")
    page.check("#method-exact")
    page.fill("#settle", "0.02")
    page.check("#feedback-on")
    expect(page.locator("#feedback-fields")).to_be_visible()
    expect(page.locator("#fb-tolerance")).to_have_value("2")        # the service's 2 mm
    expect(page.locator("#fb-corrections")).to_have_value("3")
    expect(page.locator("#feedback-note")).to_contain_text("sim digitizer")

    # past the service's bound: refused, by the feedback field, and nothing starts
    page.fill("#fb-tolerance", "100")
    page.click("#run-button")
    expect(page.locator('.field-error[data-field="feedback.tolerance_m"]')).to_contain_text("0.05")
    expect(page.locator("#fb-tolerance")).to_have_attribute("aria-invalid", "true")
    assert page.url.endswith("#plan")

    page.fill("#fb-tolerance", "0.5")
    page.fill("#fb-corrections", "2")
    page.click("#run-button")
    expect(page).to_have_url(re.compile(r"#run/\d+$"))
    run_id = int(page.url.rsplit("/", 1)[1])
    assert ui.posted("/runs")[-1]["feedback"] == {"tolerance_m": 0.0005, "max_corrections": 2,
                                                  "method": "newton"}
    expect(page.locator("#run-kind")).to_have_text("closed loop")
    expect(page.locator("#run-state")).to_have_text("done")
    report = loop_server.api("GET", f"/runs/{run_id}/report")
    rows = page.locator("#corrections tbody tr")
    expect(rows).to_have_count(2)
    for i, w in enumerate(report["waypoints"]):
        expect(rows.nth(i).locator("td").first).to_have_text(str(i + 1))
        expect(rows.nth(i).locator("td.corrections-used")).to_have_text(str(w["corrections"]))
        shown = float(rows.nth(i).locator("td").nth(1).inner_text())   # cm, 2 places
        # the view rounds the report's metres, the report's cm key is rounded to 10 µm first:
        # a value at a half (1.165) shows either way
        assert abs(shown - w["open_loop_error_cm"]) <= 0.0051, (shown, w)
    assert sum(w["corrections"] for w in report["waypoints"]) >= 1, report["waypoints"]
    expect(page.locator("#corrections thead")).to_contain_text("after 1")
    expect(page.locator("#run-progress")).to_contain_text("correction")
    ui.at_widths("run-feedback")


def test_a_one_load_fit_is_kept_only_with_the_checkbox_and_shows_its_warning(ui, loop_server):
    """Issue 22: a one-session fit was accepted silently. The Calibrate view shows the refusal
    by its checkbox; ticked, the fit is kept and its card and the list say it is weak."""
    ui.server = loop_server
    page = ui.open("/#calibrate")
    unloaded = next(r["id"] for r in loop_server.api("GET", "/runs")
                    if r["kind"] == "calibration" and r["load_g"] == 0 and r["state"] == "done")
    page.check(f'#cal-runs input[data-run="{unloaded}"]')
    page.fill("#fit-name", "weak")
    page.fill("#fit-params", FIT)
    page.fill("#fit-folds", "0")
    page.click("#fit-button")
    status = page.locator("#fit-status")
    expect(status).to_have_attribute("data-state", "refused")
    expect(page.locator('#cal-fit-panel .field-error[data-field="acknowledge"]')).to_contain_text(
        "every session at 0 g")
    assert "weak" not in {m["name"] for m in loop_server.api("GET", "/models")}
    page.check("#fit-acknowledge")
    page.click("#fit-button")
    expect(page).to_have_url(re.compile(r"#calibrate/weak$"))
    assert ui.posted("/models")[-1]["acknowledge"] is True
    expect(page.locator("#card-warnings")).to_contain_text("Weak fit (acknowledged): every "
                                                           "session at 0 g")
    expect(page.locator('#models-table tr[data-model="weak"]')).to_contain_text("weak fit")
