// The History view: every run with its outcome and the reason for it (#history), one run's
// report (#history/<id>: Table II, its plot, a calibration's points, a load estimate), and
// several runs side by side (#compare/<id>,<id>,…) as the paper's Table II sets its loads beside
// one another, with the service's CSV and Markdown.
//
// Why the table wraps rather than cuts: a report is read to be published; at 1024 px every
// column must be on the screen, numbers right-aligned in tabular figures, and what cannot fit
// scrolls inside its panel, never under it.

import { get } from "./api.js";
import { renderWaypointErrors } from "./chart.js";
import { fill, h, table } from "./dom.js";
import {
  $, $$, LIVE, channels, cmList, emit, f1, f2, fmt, kpaHead, kpaOf, meanSd, on, plural, when,
} from "./state.js";

/** A report's channels (the run's arm's), or the arm's for a report from before it said. */
const channelsOf = (rep) => rep.channels || channels();

const POLL_MS = 3000;
const hist = { reportId: null, compare: null, live: false, selected: new Set() };

const outcome = (r) => h("span", { className: `badge state-${r.state}` }, r.state);
const loadText = (load, trueLoad) => [f1(load), trueLoad !== null && trueLoad !== undefined && Math.abs(trueLoad - load) > 1e-6
  ? [" ", h("span", { className: "true-load", title: "the simulated arm carried" }, `(arm ${f1(trueLoad)})`)] : null];
const KIND = { open_loop: "open loop", feedback: "closed loop", calibration: "calibration", load_estimate: "load estimate" };
const muted = (text, small = false) => h("p", { className: small ? "muted small" : "muted" }, text);
const cell = (content, className = "") => h("td", { className }, content);

export async function loadRuns() {
  const host = $("#runs-list");
  try {
    const runs = await get("/runs?limit=200");
    hist.live = runs.some((r) => LIVE.has(r.state));
    if (!runs.length) { fill(host, muted("No runs yet.")); return; }
    const current = hist.compare || [];
    const row = (r) => h("tr", { dataset: { run: r.id }, tabIndex: 0,
      className: r.id === hist.reportId || current.includes(r.id) ? "selected" : "" },
    h("td", {}, h("input", { type: "checkbox", className: "cmp", checked: hist.selected.has(r.id), dataset: { cmp: r.id },
      attrs: { "aria-label": `compare run ${r.id}` } })),
    cell(r.id, "num"), cell(when(r.started_at || r.created_at)), cell(r.label), cell(KIND[r.kind] || r.kind), cell(outcome(r)),
    h("td", { className: "reason-cell", title: r.reason || "" }, r.reason || h("span", { className: "muted" }, "–")),
    cell(loadText(r.load_g, (r.meta || {}).true_load_g), "num"),
    cell([r.method, r.policy ? ` (${r.policy})` : ""]));
    fill(host, h("div", { className: "scroll tall" }, table({ className: "data clickable", id: "runs-table" },
      [["cmp", { title: "choose runs to compare side by side" }], "run", "started", "label", "kind", "outcome", "reason",
        ["load (g)", { className: "num" }], "method"], runs.map(row))));
    renderCompareButton();
  } catch (err) {
    fill(host, h("p", { className: "field-error" }, err.message));
  }
}

function renderCompareButton() {
  const n = hist.selected.size;
  $("#compare-button").disabled = n < 2;
  $("#compare-button").textContent = n ? `Compare ${n} runs` : "Compare runs";
}

// -- one run's report --------------------------------------------------------------------------

const download = (href, name, text, id) => h("a", { href, download: name, id }, text);

export async function showReport(id, quiet = false) {
  hist.reportId = id;
  hist.compare = null;
  hist.plot = null;
  for (const tr of $$("#runs-table tr[data-run]")) tr.classList.toggle("selected", Number(tr.dataset.run) === id);
  const host = $("#report-panel");
  if (!quiet) fill(host, muted("Loading the report…"));
  let rep;
  try {
    rep = await get(`/runs/${id}/report`);
  } catch (err) {
    fill(host, h("p", { className: "field-error" }, `Run ${id}: ${err.message}`));
    return;
  }
  if (hist.reportId !== id) return;
  const run = Number(rep.run_id);
  const reuse = rep.waypoints.length ? h("button", { className: "small", id: "report-reuse" }, "Waypoints to Plan") : null;
  const carried = rep.true_load_g !== null && rep.true_load_g !== undefined && Math.abs(rep.true_load_g - rep.load_g) > 1e-6;
  fill(host,
    h("div", { className: "toolbar" }, h("h2", { id: "report-title" }, `Run ${run}${rep.label ? ` — ${rep.label}` : ""}`),
      outcome(rep), h("span", { className: "spacer" }), h("a", { className: "button small", href: `#run/${run}` }, "Live view"), reuse),
    h("p", { id: "report-meta" }, `${KIND[rep.kind] || rep.kind} · load ${f1(rep.load_g)} g planned`,
      carried ? [" · ", h("b", { className: "true-load" }, `the simulated arm carried ${f1(rep.true_load_g)} g`)] : null,
      `${rep.method ? ` · ${rep.method}` : ""}${rep.policy ? ` (${rep.policy})` : ""} · model ${rep.model_hash}`
      + `${rep.rig ? ` · rig ${rep.rig}` : ""} · settle ${fmt(rep.settle_s, 2)} s`
      + `${rep.kind === "feedback" ? ` · loop closed to ${f2(1000 * rep.controller.tolerance_m)} mm, at most ${rep.controller.max_corrections} corrections` : ""}`),
    rep.reason ? h("p", { className: "reason" }, `Reason: ${rep.reason}`) : null,
    rep.waypoints.length ? tableII(rep) : pointsReport(rep),
    h("p", { className: "downloads" }, "Download: ",
      download(`/runs/${run}/report?format=csv`, `run-${run}-report.csv`, "report CSV", "dl-report-csv"), " · ",
      download(`/runs/${run}/report?format=md`, `run-${run}-report.md`, "report Markdown", "dl-report-md"), " · ",
      download(`/runs/${run}/export?format=csv`, `run-${run}.csv`, "all steps CSV", "dl-export-csv"), " · ",
      download(`/runs/${run}/export?format=json`, `run-${run}.json`, "everything JSON"), " · ",
      download(`/runs/${run}/export?format=hdf5`, `run-${run}.h5`, "HDF5")));
  if (rep.waypoints.length) {
    hist.plot = rep.waypoints.map((r) => ({ number: r.number, reachable: r.reachable,
      predicted: r.predicted_error_cm, measured: r.measured_error_cm,
      open_loop: rep.kind === "feedback" ? r.open_loop_error_cm : null }));
    renderWaypointErrors($("#report-plot"), hist.plot);
    reuse.addEventListener("click", () => emit("use-plan-input",
      { waypoints_cm: rep.waypoints.map((r) => r.target_cm), load_g: rep.load_g }));
  }
  const useLoad = $("#report-use-load");
  if (useLoad) useLoad.addEventListener("click", () => emit("use-plan-input", { load_g: rep.load_estimate_g }));
}

function tableII(rep) {
  const s = rep.summary;
  const fb = rep.kind === "feedback";
  const rows = rep.waypoints.map((r) => h("tr", { className: `${r.reachable ? "" : "unreachable"}${r.on_target ? "" : " miss"}` },
    cell(r.number, "num"), cell(cmList(r.target_cm), "mono"), cell(r.half),
    cell(kpaOf(r, 2, channelsOf(rep)), "mono"), cell(r.steps, "num"),
    h("td", { className: `num${r.on_target ? "" : " bad"}`, title: r.on_target ? "" : "beyond the plan's tolerance: a miss" }, f2(r.predicted_error_cm)),
    cell(cmList(r.measured_tip_cm), "mono"), cell(f2(r.measured_error_cm), "num"), cell(f2(r.measured_vs_predicted_cm), "num"),
    fb ? [cell(f2(r.open_loop_error_cm), "num"),
      h("td", { className: "num", title: `${(r.errors_cm || []).map((e) => Number(e).toFixed(2)).join(" → ")} cm` }, r.corrections)] : null,
    cell(r.n_samples, "num"), cell(r.reachable ? "yes" : `no (${f2(r.nearest_distance_cm)} cm away)`)));
  const n = (text, title) => [text, { className: "num", title }];
  return [h("h3", {}, "Table II: measured against predicted"),
    h("div", { className: "table-wrap", id: "report-wrap" }, table({ className: "data report", id: "report-table" },
      [n("#"), "target (cm)", "half", kpaHead(channelsOf(rep)), n("steps"), n("predicted error (cm)"), "measured tip (cm)",
        n("measured error (cm)"), n("measured − predicted (cm)"), ...(fb ? [n("open-loop error (cm)"), n("corr.", "corrections")] : []),
        n("n", "samples averaged"), "reachable"], rows)),
    h("p", { id: "report-summary" }, `Reachable waypoints: ${s.n_reachable} of ${s.n_waypoints} (${s.n_measured} measured). Predicted error `,
      h("b", {}, `${meanSd(s.predicted_error_mean_cm, s.predicted_error_std_cm)} cm`), "; measured error ",
      h("b", {}, `${meanSd(s.measured_error_mean_cm, s.measured_error_std_cm)} cm`),
      fb ? ` (open loop ${meanSd(s.open_loop_error_mean_cm, s.open_loop_error_std_cm)} cm, ${plural(s.corrections, "correction")})` : "",
      " (mean ± sample standard deviation over the reachable waypoints; the sd only where there are two or more)."),
    h("h3", {}, "Predicted against measured error, per waypoint"), h("div", { id: "report-plot", className: "chart" })];
}

/** A calibration session's or a load estimate's report: its measured points, what came of them. */
function pointsReport(rep) {
  const fits = (rep.fits || []).map((f) => h("li", {}, "model ", h("a", { href: `#calibrate/${encodeURIComponent(f.model)}` }, f.model),
    `: rms ${fmt(1000 * f.rms_before_m, 2)} mm before, ${fmt(1000 * f.rms_m, 2)} mm after, held out `
    + `${f.kfold_rms_m === null ? "–" : `${fmt(1000 * f.kfold_rms_m, 2)} mm`} (${f.n_points} points)`));
  const estimate = Number.isFinite(rep.load_estimate_g)
    ? h("p", {}, "Load estimate ", h("b", {}, `${meanSd(rep.load_estimate_g, rep.load_estimate_sd_g)} g`), ` on model ${rep.model}. `,
      h("button", { className: "small", id: "report-use-load", type: "button" }, "Use as the plan's load")) : null;
  const rows = rep.points.map((p, i) => h("tr", {}, cell(i + 1, "num"), cell(p.step + 1, "num"),
    cell(kpaOf(p, 2, channelsOf(rep)), "mono"), cell(cmList(p.measured_tip_cm), "mono")));
  return [estimate, fits.length ? [h("h3", {}, "Models fitted to it"), h("ul", {}, fits)] : null,
    h("h3", {}, "Measured points"), h("div", { className: "table-wrap scroll" }, table({ className: "data", id: "report-table" },
      [["#", { className: "num" }], ["step", { className: "num" }], kpaHead(channelsOf(rep)), "measured tip (cm)"], rows))];
}

// -- several runs side by side ----------------------------------------------------------------

export async function showComparison(ids) {
  hist.compare = ids;
  hist.reportId = null;
  hist.plot = null;
  hist.selected = new Set(ids);
  for (const tr of $$("#runs-table tr[data-run]")) tr.classList.toggle("selected", ids.includes(Number(tr.dataset.run)));
  for (const c of $$("#runs-table input[data-cmp]")) c.checked = hist.selected.has(Number(c.dataset.cmp));
  renderCompareButton();
  const host = $("#report-panel");
  fill(host, muted("Loading the comparison…"));
  const q = ids.join(",");
  let table_;
  try {
    table_ = await get(`/reports?runs=${q}`);
  } catch (err) {
    fill(host, h("p", { className: "field-error" }, `Runs ${q}: ${err.message}`));
    return;
  }
  if (hist.compare !== ids) return;
  const runs = table_.runs;
  const names = channelsOf(table_);
  const head1 = runs.map((r) => h("th", { colSpan: 3, className: "group", dataset: { run: r.run_id } },
    `run ${r.run_id}${r.label ? ` — ${r.label}` : ""}`, h("br"),
    h("span", { className: "muted" }, loadText(r.load_g, r.true_load_g), ` g · ${r.method || r.kind}${r.policy ? ` (${r.policy})` : ""}`)));
  const head2 = runs.flatMap(() => [h("th", { className: "group-start" }, kpaHead(names)),
    h("th", { className: "num" }, "predicted (cm)"), h("th", { className: "num" }, "measured (cm)")]);
  const rows = table_.waypoints.map((w) => h("tr", {}, cell(w.number, "num"), w.runs.map((c) => (c === null
    ? [cell("", "group-start"), cell(""), cell("")]
    : [cell(kpaOf(c, 2, names), "mono group-start"),
      cell(f2(c.predicted_error_cm), `num${c.on_target ? "" : " bad"}`),
      cell(`${f2(c.measured_error_cm)}${c.reachable ? "" : " *"}`, "num")]))));
  const summary = h("tr", { className: "summary" }, cell("mean ± sd"), runs.map((r) => [cell(`${r.n_reachable} reachable`, "group-start muted"),
    cell(meanSd(r.predicted_error_mean_cm, r.predicted_error_std_cm), "num"),
    cell(meanSd(r.measured_error_mean_cm, r.measured_error_std_cm), "num")]));
  const files = `runs-${q.replace(/,/g, "-")}`;
  fill(host,
    h("div", { className: "toolbar" }, h("h2", { id: "compare-title" }, `Table II: runs ${runs.map((r) => r.run_id).join(", ")} side by side`)),
    h("div", { className: "table-wrap", id: "compare-wrap" }, h("table", { className: "data report", id: "compare-table" },
      h("thead", {}, h("tr", {}, h("th", { rowSpan: 2, className: "num" }, "#"), head1), h("tr", {}, head2)),
      h("tbody", {}, rows, summary))),
    muted("Per waypoint, each run's planned pressures (every channel of the arm) and its predicted and measured "
      + "errors; * unreachable; red: beyond the plan's tolerance. Mean ± sample sd over the reachable waypoints (the sd only where there are two or more).", true),
    h("p", { className: "downloads" }, "Download: ", download(`/reports?runs=${q}&format=csv`, `${files}.csv`, "CSV", "dl-compare-csv"), " · ",
      download(`/reports?runs=${q}&format=md`, `${files}.md`, "Markdown", "dl-compare-md")));
}

// -- wiring ------------------------------------------------------------------------------------

export function initHistory() {
  $("#history-refresh").addEventListener("click", loadRuns);
  $("#runs-list").addEventListener("click", (e) => {
    const box = e.target.closest("input[data-cmp]");
    if (box) {
      const id = Number(box.dataset.cmp);
      if (box.checked) hist.selected.add(id); else hist.selected.delete(id);
      renderCompareButton();
      return;
    }
    const tr = e.target.closest("tr[data-run]");
    if (tr) location.hash = `#history/${tr.dataset.run}`;
  });
  $("#runs-list").addEventListener("keydown", (e) => {
    const tr = e.target.closest("tr[data-run]");
    if (tr && e.key === "Enter" && !e.target.closest("input")) location.hash = `#history/${tr.dataset.run}`;
  });
  $("#compare-button").addEventListener("click", () => {
    const ids = [...hist.selected].sort((a, b) => a - b);
    if (ids.length >= 2) location.hash = `#compare/${ids.join(",")}`;
  });
  setInterval(() => {   // a live run in History: keep its row and report current
    if (document.body.dataset.view !== "history" || !hist.live || document.hidden) return;
    loadRuns();
    if (hist.reportId) showReport(hist.reportId, true);
  }, POLL_MS);
  on("runs", loadRuns);
  on("resize", () => { if (hist.plot) renderWaypointErrors($("#report-plot"), hist.plot); });
}

export function showHistory(arg, compare = false) {
  loadRuns();
  if (compare) {
    const ids = String(arg || "").split(",").map(Number).filter((v) => Number.isInteger(v) && v > 0);
    if (ids.length) showComparison(ids);
  } else if (arg) {
    showReport(Number(arg));
  }
}
