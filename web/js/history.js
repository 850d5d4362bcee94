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
import {
  $, $$, LIVE, cmList, emit, esc, f1, f2, fmt, meanSd, on, plural, state, when,
} from "./state.js";

const POLL_MS = 3000;
const hist = { reportId: null, compare: null, live: false, selected: new Set() };

const outcome = (r) => `<span class="badge state-${esc(r.state)}">${esc(r.state)}</span>`;
const loadText = (load, trueLoad) => `${f1(load)}${trueLoad !== null && trueLoad !== undefined && Math.abs(trueLoad - load) > 1e-6
  ? ` <span class="true-load" title="the simulated arm carried">(arm ${f1(trueLoad)})</span>` : ""}`;
const KIND = { open_loop: "open loop", feedback: "closed loop", calibration: "calibration", load_estimate: "load estimate" };

export async function loadRuns() {
  const host = $("#runs-list");
  try {
    const runs = await get("/runs?limit=200");
    hist.live = runs.some((r) => LIVE.has(r.state));
    if (!runs.length) { host.innerHTML = '<p class="muted">No runs yet.</p>'; return; }
    const current = hist.compare || [];
    host.innerHTML = `<div class="scroll tall"><table class="data clickable" id="runs-table"><thead><tr>
      <th title="choose runs to compare side by side">cmp</th><th>run</th><th>started</th><th>label</th><th>kind</th><th>outcome</th><th>reason</th>
      <th class="num">load (g)</th><th>method</th></tr></thead><tbody>${runs.map((r) => `<tr data-run="${r.id}" tabindex="0"
      class="${r.id === hist.reportId || current.includes(r.id) ? "selected" : ""}">
      <td><input type="checkbox" class="cmp" data-cmp="${r.id}" aria-label="compare run ${r.id}"${hist.selected.has(r.id) ? " checked" : ""}></td>
      <td class="num">${r.id}</td><td>${esc(when(r.started_at || r.created_at))}</td><td>${esc(r.label)}</td>
      <td>${esc(KIND[r.kind] || r.kind)}</td><td>${outcome(r)}</td><td class="reason-cell" title="${esc(r.reason)}">${esc(r.reason) || '<span class="muted">–</span>'}</td>
      <td class="num">${loadText(r.load_g, (r.meta || {}).true_load_g)}</td>
      <td>${esc(r.method)}${r.policy ? ` (${esc(r.policy)})` : ""}</td></tr>`).join("")}</tbody></table></div>`;
    renderCompareButton();
  } catch (err) {
    host.innerHTML = `<p class="field-error">${esc(err.message)}</p>`;
  }
}

function renderCompareButton() {
  const n = hist.selected.size;
  $("#compare-button").disabled = n < 2;
  $("#compare-button").textContent = n ? `Compare ${n} runs` : "Compare runs";
}

// -- one run's report --------------------------------------------------------------------------

export async function showReport(id, quiet = false) {
  hist.reportId = id;
  hist.compare = null;
  hist.plot = null;
  for (const tr of $$("#runs-table tr[data-run]")) tr.classList.toggle("selected", Number(tr.dataset.run) === id);
  const host = $("#report-panel");
  if (!quiet) host.innerHTML = '<p class="muted">Loading the report…</p>';
  let rep;
  try {
    rep = await get(`/runs/${id}/report`);
  } catch (err) {
    host.innerHTML = `<p class="field-error">Run ${esc(id)}: ${esc(err.message)}</p>`;
    return;
  }
  if (hist.reportId !== id) return;
  const body = rep.waypoints.length ? tableII(rep) : pointsReport(rep);
  host.innerHTML = `<div class="toolbar"><h2 id="report-title">Run ${rep.run_id}${rep.label ? ` — ${esc(rep.label)}` : ""}</h2>
      ${outcome(rep)}<span class="spacer"></span>
      <a class="button small" href="#run/${rep.run_id}">Live view</a>
      ${rep.waypoints.length ? '<button class="small" id="report-reuse">Waypoints to Plan</button>' : ""}</div>
    <p id="report-meta">${esc(KIND[rep.kind] || rep.kind)} · load ${f1(rep.load_g)} g planned`
    + (rep.true_load_g !== null && rep.true_load_g !== undefined && Math.abs(rep.true_load_g - rep.load_g) > 1e-6
      ? ` · <b class="true-load">the simulated arm carried ${f1(rep.true_load_g)} g</b>` : "")
    + `${rep.method ? ` · ${esc(rep.method)}` : ""}${rep.policy ? ` (${esc(rep.policy)})` : ""} · model ${esc(rep.model_hash)}`
    + `${rep.rig ? ` · rig ${esc(rep.rig)}` : ""} · settle ${fmt(rep.settle_s, 2)} s`
    + `${rep.kind === "feedback" ? ` · loop closed to ${f2(1000 * rep.controller.tolerance_m)} mm, at most ${rep.controller.max_corrections} corrections` : ""}</p>
    ${rep.reason ? `<p class="reason">Reason: ${esc(rep.reason)}</p>` : ""}
    ${body}
    <p class="downloads">Download:
      <a href="/runs/${rep.run_id}/report?format=csv" download="run-${rep.run_id}-report.csv" id="dl-report-csv">report CSV</a> ·
      <a href="/runs/${rep.run_id}/report?format=md" download="run-${rep.run_id}-report.md" id="dl-report-md">report Markdown</a> ·
      <a href="/runs/${rep.run_id}/export?format=csv" download="run-${rep.run_id}.csv" id="dl-export-csv">all steps CSV</a> ·
      <a href="/runs/${rep.run_id}/export?format=json" download="run-${rep.run_id}.json">everything JSON</a> ·
      <a href="/runs/${rep.run_id}/export?format=hdf5" download="run-${rep.run_id}.h5">HDF5</a></p>`;
  if (rep.waypoints.length) {
    hist.plot = rep.waypoints.map((r) => ({ number: r.number, reachable: r.reachable,
      predicted: r.predicted_error_cm, measured: r.measured_error_cm,
      open_loop: rep.kind === "feedback" ? r.open_loop_error_cm : null }));
    renderWaypointErrors($("#report-plot"), hist.plot);
    $("#report-reuse").addEventListener("click", () => emit("use-plan-input",
      { waypoints_cm: rep.waypoints.map((r) => r.target_cm), load_g: rep.load_g }));
  }
  const useLoad = $("#report-use-load");
  if (useLoad) useLoad.addEventListener("click", () => emit("use-plan-input", { load_g: rep.load_estimate_g }));
}

function tableII(rep) {
  const s = rep.summary;
  const fb = rep.kind === "feedback";
  const rows = rep.waypoints.map((r) => `<tr class="${r.reachable ? "" : "unreachable"}${r.on_target ? "" : " miss"}"><td class="num">${r.number}</td>
    <td class="mono">${cmList(r.target_cm)}</td><td>${esc(r.half)}</td>
    <td class="mono">${f2(r.bend_kpa)} / ${f2(r.rot1_kpa)} / ${f2(r.rot2_kpa)}</td><td class="num">${r.steps}</td>
    <td class="num${r.on_target ? "" : " bad"}" title="${r.on_target ? "" : "beyond the plan's tolerance: a miss"}">${f2(r.predicted_error_cm)}</td>
    <td class="mono">${cmList(r.measured_tip_cm)}</td>
    <td class="num">${f2(r.measured_error_cm)}</td><td class="num">${f2(r.measured_vs_predicted_cm)}</td>`
    + (fb ? `<td class="num">${f2(r.open_loop_error_cm)}</td><td class="num" title="${esc((r.errors_cm || []).map((e) => e.toFixed(2)).join(" → "))} cm">${r.corrections}</td>` : "")
    + `<td class="num">${r.n_samples}</td>
    <td>${r.reachable ? "yes" : `no (${f2(r.nearest_distance_cm)} cm away)`}</td></tr>`).join("");
  return `<h3>Table II: measured against predicted</h3>
    <div class="table-wrap" id="report-wrap"><table class="data report" id="report-table"><thead><tr><th class="num">#</th><th>target (cm)</th><th>half</th>
      <th>bend / rot1 / rot2 (kPa)</th><th class="num">steps</th><th class="num">predicted error (cm)</th><th>measured tip (cm)</th>
      <th class="num">measured error (cm)</th><th class="num">measured − predicted (cm)</th>`
    + (fb ? '<th class="num">open-loop error (cm)</th><th class="num" title="corrections">corr.</th>' : "")
    + `<th class="num" title="samples averaged">n</th><th>reachable</th></tr></thead>
      <tbody>${rows}</tbody></table></div>
    <p id="report-summary">Reachable waypoints: ${s.n_reachable} of ${s.n_waypoints} (${s.n_measured} measured).
      Predicted error <b>${meanSd(s.predicted_error_mean_cm, s.predicted_error_std_cm)} cm</b>;
      measured error <b>${meanSd(s.measured_error_mean_cm, s.measured_error_std_cm)} cm</b>
      ${fb ? `(open loop ${meanSd(s.open_loop_error_mean_cm, s.open_loop_error_std_cm)} cm, ${plural(s.corrections, "correction")}) ` : ""}
      (mean ± sample standard deviation over the reachable waypoints; the sd only where there are two or more).</p>
    <h3>Predicted against measured error, per waypoint</h3><div id="report-plot" class="chart"></div>`;
}

/** A calibration session's or a load estimate's report: its measured points, what came of them. */
function pointsReport(rep) {
  const fits = (rep.fits || []).map((f) => `<li>model <a href="#calibrate/${esc(f.model)}">${esc(f.model)}</a>: rms ${fmt(1000 * f.rms_before_m, 2)} mm before,
    ${fmt(1000 * f.rms_m, 2)} mm after, held out ${f.kfold_rms_m === null ? "–" : `${fmt(1000 * f.kfold_rms_m, 2)} mm`} (${f.n_points} points)</li>`).join("");
  const estimate = Number.isFinite(rep.load_estimate_g)
    ? `<p>Load estimate <b>${meanSd(rep.load_estimate_g, rep.load_estimate_sd_g)} g</b> on model ${esc(rep.model)}.
      <button class="small" id="report-use-load" type="button">Use as the plan's load</button></p>` : "";
  const rows = rep.points.map((p, i) => `<tr><td class="num">${i + 1}</td><td class="num">${p.step + 1}</td>
    <td class="mono">${f2(p.bend_kpa)} / ${f2(p.rot1_kpa)} / ${f2(p.rot2_kpa)}</td><td class="mono">${cmList(p.measured_tip_cm)}</td></tr>`).join("");
  return `${estimate}${fits ? `<h3>Models fitted to it</h3><ul>${fits}</ul>` : ""}
    <h3>Measured points</h3><div class="table-wrap scroll"><table class="data" id="report-table"><thead><tr><th class="num">#</th><th class="num">step</th>
    <th>bend / rot1 / rot2 (kPa)</th><th>measured tip (cm)</th></tr></thead><tbody>${rows}</tbody></table></div>`;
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
  host.innerHTML = '<p class="muted">Loading the comparison…</p>';
  const q = ids.join(",");
  let table;
  try {
    table = await get(`/reports?runs=${q}`);
  } catch (err) {
    host.innerHTML = `<p class="field-error">Runs ${esc(q)}: ${esc(err.message)}</p>`;
    return;
  }
  if (hist.compare !== ids) return;
  const runs = table.runs;
  const head1 = runs.map((r) => `<th colspan="3" class="group" data-run="${r.run_id}">run ${r.run_id}${r.label ? ` — ${esc(r.label)}` : ""}<br>
    <span class="muted">${loadText(r.load_g, r.true_load_g)} g · ${esc(r.method || r.kind)}${r.policy ? ` (${esc(r.policy)})` : ""}</span></th>`).join("");
  const head2 = runs.map(() => '<th class="group-start">bend / rot (kPa)</th><th class="num">predicted (cm)</th><th class="num">measured (cm)</th>').join("");
  const rows = table.waypoints.map((w) => `<tr><td class="num">${w.number}</td>${w.runs.map((c) => (c === null
    ? '<td class="group-start"></td><td></td><td></td>'
    : `<td class="mono group-start">${f2(c.bend_kpa)} / ${f2(c.rot1_kpa || c.rot2_kpa)}</td>`
      + `<td class="num${c.on_target ? "" : " bad"}">${f2(c.predicted_error_cm)}</td>`
      + `<td class="num">${f2(c.measured_error_cm)}${c.reachable ? "" : " *"}</td>`)).join("")}</tr>`).join("");
  const summary = `<tr class="summary"><td>mean ± sd</td>${runs.map((r) => `<td class="group-start muted">${r.n_reachable} reachable</td>`
    + `<td class="num">${meanSd(r.predicted_error_mean_cm, r.predicted_error_std_cm)}</td>`
    + `<td class="num">${meanSd(r.measured_error_mean_cm, r.measured_error_std_cm)}</td>`).join("")}</tr>`;
  host.innerHTML = `<div class="toolbar"><h2 id="compare-title">Table II: runs ${esc(runs.map((r) => r.run_id).join(", "))} side by side</h2></div>
    <div class="table-wrap" id="compare-wrap"><table class="data report" id="compare-table"><thead><tr><th rowspan="2" class="num">#</th>${head1}</tr>
      <tr>${head2}</tr></thead><tbody>${rows}${summary}</tbody></table></div>
    <p class="muted small">Per waypoint, each run's planned pressures (bend and the rotating FREE in use) and its predicted and measured
      errors; * unreachable; red: beyond the plan's tolerance. Mean ± sample sd over the reachable waypoints (the sd only where there are two or more).</p>
    <p class="downloads">Download: <a id="dl-compare-csv" href="/reports?runs=${q}&format=csv" download="runs-${q.replace(/,/g, "-")}.csv">CSV</a> ·
      <a id="dl-compare-md" href="/reports?runs=${q}&format=md" download="runs-${q.replace(/,/g, "-")}.md">Markdown</a></p>`;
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
