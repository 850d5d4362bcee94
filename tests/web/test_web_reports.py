"""Reports a lab can publish: History gives every outcome its reason; the Table II report fits
its panel at 1024 and 1440 px (no column cut), has a predicted-against-measured plot and no sd
for a single waypoint; several runs side by side, as the paper's Table II, download as the
service's CSV and Markdown."""

from __future__ import annotations

import re
import time
import urllib.request
from pathlib import Path

import pytest

from br2lab.service.schemas import PAPER_WAYPOINTS
from tests.web.webui import CEILING_S, expect, fits_inside

pytestmark = pytest.mark.browser


def started(server, settle_s: float) -> int:
    """A run of the paper's waypoints that is still going (for an abort or an e-stop)."""
    run_id = server.run(PAPER_WAYPOINTS, settle_s=settle_s, wait=False)
    deadline = time.monotonic() + CEILING_S
    while server.api("GET", f"/runs/{run_id}")["n_setpoints"] < 2:
        assert time.monotonic() < deadline
        time.sleep(0.05)
    return run_id


def test_history_gives_each_outcome_its_reason(ui):
    s = ui.server
    done = s.run(PAPER_WAYPOINTS[:1], label="one waypoint")
    aborted = started(s, 0.3)
    s.api("POST", f"/runs/{aborted}/abort", auth=True)
    s.wait_run(aborted)
    estopped = started(s, 0.3)
    s.api("POST", "/estop", {"reason": "hand in the rig"})
    s.wait_run(estopped)
    s.make_idle()                                  # clears the latch

    page = ui.open("/#history")
    table = page.locator("#runs-table")
    expect(table.locator(f'tr[data-run="{estopped}"]')).to_be_visible()
    heads = table.locator("thead th").all_inner_texts()
    assert "outcome" in heads and "reason" in heads
    reason_col = heads.index("reason")

    def row(run_id):
        return table.locator(f'tr[data-run="{run_id}"]')

    for run_id, outcome, reason in ((done, "done", "–"),
                                    (aborted, "aborted", "aborted: by the operator"),
                                    (estopped, "estopped", "e-stop: hand in the rig")):
        expect(row(run_id).locator(".badge")).to_have_text(outcome)
        expect(row(run_id).locator("td").nth(reason_col)).to_have_text(reason)
    ui.at_widths("history-reasons")

    # one waypoint: its mean has no sd to show (n = 1), the report says so by leaving it out
    page.click(f'#runs-table tr[data-run="{done}"] td:nth-child(3)')
    expect(page).to_have_url(re.compile(rf"#history/{done}$"))
    summary = page.locator("#report-summary")
    expect(summary).to_contain_text("measured error")
    assert "±" not in summary.locator("b").all_inner_texts()[1]
    # the stopped runs keep their reason in their report
    page.goto(ui.server.url + f"/#history/{estopped}")
    expect(page.locator("#report-panel .reason")).to_contain_text("hand in the rig")


def test_table_ii_fits_its_panel_at_1024_and_1440_with_its_plot(ui):
    # a feedback run: the widest Table II (open-loop error and corrections as well)
    run_id = ui.server.run(PAPER_WAYPOINTS, feedback={"tolerance_m": 0.0001,
                                                     "max_corrections": 1})
    report = ui.server.api("GET", f"/runs/{run_id}/report")
    page = ui.open(f"/#history/{run_id}")
    table = page.locator("#report-table")
    expect(table.locator("tbody tr")).to_have_count(4)
    heads = table.locator("thead th").all_inner_texts()
    assert "open-loop error (cm)" in heads and "reachable" in heads and len(heads) == 13

    def fits(page, width):
        out = fits_inside(page, "#report-table", "#report-wrap")
        assert out["scrollWidth"] <= out["clientWidth"] + 1 and not out["scrolls"], (width, out)
        assert out["cut"] == [], (width, out)
        # the numbers are right-aligned, each column's the same way
        for col in (5, 7, 8):
            aligns = table.locator(f"tbody td:nth-child({col + 1})").evaluate_all(
                "tds => tds.map(td => getComputedStyle(td).textAlign)")
            assert set(aligns) == {"right"}, (width, col, aligns)
        # the plot: per waypoint, predicted, open-loop and measured error, as reported
        bars = page.locator("#report-plot rect.bar.measured")
        assert bars.count() == 4
        assert [float(v) for v in bars.evaluate_all("bs => bs.map(b => b.dataset.value)")] == \
            pytest.approx([r["measured_error_cm"] for r in report["waypoints"]], abs=1e-3)
        assert page.locator("#report-plot rect.bar.predicted").count() == 4
        assert page.locator("#report-plot rect.bar.open_loop").count() == 4
        plot = page.locator("#report-plot svg").bounding_box()
        panel = page.locator("#report-panel").bounding_box()
        assert plot["x"] + plot["width"] <= panel["x"] + panel["width"] + 1

    ui.at_widths("report", fits)


def test_runs_side_by_side_with_their_downloads(ui):
    s = ui.server
    runs = [s.run(PAPER_WAYPOINTS[:2], label=f"{g} g", load_g=g) for g in (0.0, 6.0)]
    page = ui.open("/#history")
    compare = page.locator("#compare-button")
    expect(compare).to_be_disabled()
    for run_id in runs:
        page.check(f'#runs-table input[data-cmp="{run_id}"]')
    expect(compare).to_have_text("Compare 2 runs")
    compare.click()
    expect(page).to_have_url(re.compile(rf"#compare/{runs[0]},{runs[1]}$"))
    q = ",".join(map(str, runs))
    table = ui.server.api("GET", f"/reports?runs={q}")
    shown = page.locator("#compare-table")
    for run_id, g in zip(runs, ("0.0", "6.0")):
        group = shown.locator(f'th.group[data-run="{run_id}"]')
        expect(group).to_contain_text(f"run {run_id}")
        expect(group).to_contain_text(f"{g} g")
    rows = shown.locator("tbody tr")
    expect(rows).to_have_count(3)                               # two waypoints and the means
    for i, w in enumerate(table["waypoints"]):
        cells = rows.nth(i).locator("td")
        expect(cells.first).to_have_text(str(w["number"]))
        for k, cell in enumerate(w["runs"]):
            expect(cells.nth(3 + 3 * k)).to_have_text(f"{cell['measured_error_cm']:.2f}")
    expect(rows.nth(2)).to_contain_text("mean ± sd")

    def fits(page, width):
        out = fits_inside(page, "#compare-table", "#compare-wrap")
        assert out["scrollWidth"] <= out["clientWidth"] + 1 and out["cut"] == [], (width, out)

    ui.at_widths("compare", fits)

    # the downloads are the service's own CSV and Markdown of the same runs
    with page.expect_download() as download:
        page.click("#dl-compare-csv")
    csv_text = Path(download.value.path()).read_text()
    with urllib.request.urlopen(f"{s.url}/reports?runs={q}&format=csv") as r:
        assert csv_text == r.read().decode()
    assert csv_text.startswith("waypoint,run_id,load_g") and len(csv_text.splitlines()) == 5
    expect(page.locator("#dl-compare-md")).to_have_attribute("href", f"/reports?runs={q}&format=md")
