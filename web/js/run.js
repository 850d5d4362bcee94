// The Run view (#run/<id>): one run followed live from its event stream, whatever its kind
// (open loop, feedback, calibration session, load estimate): progress as "step 3 of 24" with
// elapsed and remaining time, the gauges, the digitizer reading form when the run waits for
// one (reading.js), the corrections of a feedback run per waypoint, the samples against the prediction,
// the arm's backbone at the current (or last) setpoint, and a load estimate's result.
//
// Why every kind in one view: they are all runs of the same executor, with the same events,
// pause, abort and e-stop; only what is shown beside them differs. A run's steps are its own
// count of setpoints sent; a setpoint event says which plan step it carries out (none for a
// correction), and that is how a sample finds its prediction.

import { get } from "./api.js";
import { renderErrorChart, renderPressureChart } from "./chart.js";
import { authed, clearErrors, showApiError } from "./forms.js";
import { initReading, renderReading } from "./reading.js";
import { pollRig, renderGauges } from "./rig.js";
import { fill, h, table } from "./dom.js";
import {
  $, LIVE, armOf, backbone, cmOf, dist, duration, emit, f1, f2, kpaOf, modelOfHash, on, plural, pressuresOf, showBanner, state,
} from "./state.js";
import { View3D, pathLayer, waypointLayer } from "./view3d.js";

const SAMPLE_ROWS = 300;
const RENDER_MS = 120;          // events can come fast (a replay, a short settle): render at most this often
let view = null;

function newRun(id) {
  return { id, info: null, plan: null, kind: "", state: "", reason: "", step: null, waypoint: null,
    setpoints: new Map(), samples: [], events: [], awaiting: null, ended: false, es: null,
    offset: Infinity, report: null, backbone: { want: null, have: null, busy: false } };
}

export async function openRun(id) {
  const current = state.run;
  if (current && current.id === id && (current.es || current.ended)) { render(); return; }
  closeRun();
  const run = newRun(id);
  state.run = run;
  $("#tab-run-link").href = `#run/${id}`;
  $("#run-empty").hidden = true;
  $("#run-live").hidden = false;
  $("#run-result").hidden = true;
  $("#run-title").textContent = `Run ${id}`;
  $("#run-state").textContent = "…";
  $("#run-state").className = "badge";
  $("#run-state").dataset.state = "";
  clearErrors($("#view-run"));
  try {
    run.info = await get(`/runs/${id}`);
  } catch (err) {
    $("#run-live").hidden = true;
    $("#run-empty").hidden = false;
    fill($("#run-empty"), h("p", { className: "field-error" }, `Run ${id}: ${err.message}`));
    return;
  }
  if (state.run !== run) return;
  run.plan = run.info.plan;
  run.kind = run.info.kind || "open_loop";
  run.wasLive = LIVE.has(run.info.state);
  run.state = run.info.state;
  run.reason = run.info.reason || "";
  const load = run.info.load_g;
  const model = modelOfHash(run.plan.model_hash || (run.info.meta || {}).model_hash);
  run.model = model;
  const ws = state.ws;
  const inUse = !model || (state.health && model === state.health.model);
  if (ws && ws.load_g === load && inUse) view.setWorkspace(ws);
  else {
    get(`/workspace?load_g=${load}${inUse ? "" : `&model=${encodeURIComponent(model)}`}`)
      .then((w) => { if (state.run === run) view.setWorkspace(w); }).catch(() => {});
  }
  view.setLayers({ waypoints: waypointLayer(run.plan), path: pathLayer(run.plan), samples: [], current: null, backbone: null });
  view.setArm(null);
  armOf(model).then((arm) => { if (state.run === run) { view.setArm(arm); renderLegend(); } }).catch(() => {});
  render();
  subscribe(run);
}

export function closeRun() {
  if (state.run && state.run.es) state.run.es.close();
  if (state.run) state.run.es = null;
}

function subscribe(run) {
  const es = new EventSource(`/runs/${run.id}/events`);
  run.es = es;
  const on_ = (kind, fn) => es.addEventListener(kind, (e) => {
    if (state.run !== run) return;
    let data = {};
    try { data = JSON.parse(e.data || "{}"); } catch { /* keep {} */ }
    // The stream also carries the rig-wide events (e-stops, clears) of all time: keep only
    // those from while this run was on.
    if (data.run_id === null && kind !== "end") {
      const info = run.info || {};
      if (data.t_wall < (info.created_at || 0) - 0.5) return;
      if (info.ended_at && data.t_wall > info.ended_at + 0.5) return;
    }
    if (data.t_wall) run.offset = Math.min(run.offset, Date.now() / 1000 - data.t_wall);
    fn(data, e);
    if (kind !== "end") run.events.push({ id: e.lastEventId, kind, data });
    scheduleRender();
  });
  on_("state", (d) => { run.state = d.state; if (d.reason !== undefined) run.reason = d.reason || ""; });
  on_("setpoint", (d) => {
    run.step = d.step;
    run.waypoint = d.waypoint;
    const kpa = pressuresOf(d);
    const applied = (d.applied && d.applied.applied_kpa) || kpa;
    // a feedback run's corrections carry out no plan step; every other kind's step is its plan's
    run.setpoints.set(d.step, { kind: d.kind, planStep: d.plan_step ?? (run.kind === "feedback" ? null : d.step),
      waypoint: d.waypoint, kpa, applied, t: d.t_wall });
  });
  on_("sample", (d) => {
    run.samples.push({ step: d.step, waypoint: d.waypoint, tip: d.tip_m, source: d.source, n: d.n_averaged });
    if (run.awaiting && run.awaiting.step === d.step) run.awaiting = null;
  });
  on_("awaiting_sample", (d) => { run.awaiting = { step: d.step, waypoint: d.waypoint }; });
  on_("fault", (d) => { if (d.fault === "estop" && run.wasLive) showBanner(`E-STOP: ${d.reason || ""} (vented: ${d.vented ? "yes" : "no"})`, "bad"); });
  on_("info", () => {});
  on_("end", async () => {
    es.close();
    run.es = null;
    run.ended = true;
    run.awaiting = null;
    try {
      run.info = await get(`/runs/${run.id}`);
      run.state = run.info.state;
      run.reason = run.info.reason || "";
    } catch { /* keep what the stream said */ }
    if (run.kind === "load_estimate" && run.state === "done") loadEstimate(run);
    render();
    pollRig();
  });
  es.onerror = () => {
    if (state.run !== run || run.ended) return;
    $("#err-control").textContent = es.readyState === EventSource.CLOSED
      ? "The event stream closed; reload the run to see the rest." : "";
  };
}

let queued = false;
let renderedAt = 0;
function scheduleRender() {
  if (queued) return;
  queued = true;
  const wait = Math.max(0, RENDER_MS - (performance.now() - renderedAt));
  setTimeout(() => requestAnimationFrame(() => {
    queued = false;
    renderedAt = performance.now();
    render();
  }), wait);
}

// -- what a step and a sample are -------------------------------------------------------------

const planStepOf = (run, step) => { const sp = run.setpoints.get(step); return sp ? sp.planStep : (run.kind === "feedback" ? null : step); };
const lastPlanSteps = (plan) => new Set((plan.waypoints || []).map((w) => w.first_step + w.n_steps - 1));

/** Where a sample should be: its plan step's predicted tip, or (a correction) its waypoint's target. */
function expected(run, s) {
  const ps = planStepOf(run, s.step);
  const step = ps !== null && ps !== undefined ? run.plan.steps[ps] : null;
  if (step && step.predicted_tip_m) return { tip: step.predicted_tip_m, what: "predicted" };
  const sp = run.setpoints.get(s.step);
  const w = (run.plan.waypoints || [])[s.waypoint];
  if (sp && sp.kind === "correction" && w) return { tip: w.target_m, what: "target" };
  return null;
}

/** A feedback run's waypoints: the open-loop error, the error after each correction. */
function corrections(run) {
  const ends = new Map((run.plan.waypoints || []).map((w) => [w.first_step + w.n_steps - 1, w.index]));
  const rows = (run.plan.waypoints || []).map((w) => ({ w, openLoop: null, after: [] }));
  for (const s of run.samples) {
    const sp = run.setpoints.get(s.step);
    if (!sp) continue;
    const row = rows[s.waypoint];
    if (!row) continue;
    const err = 100 * dist(s.tip, row.w.target_m);
    if (sp.kind === "correction") row.after.push(err);
    else if (sp.planStep !== null && ends.get(sp.planStep) === s.waypoint) row.openLoop = err;
  }
  return rows;
}

// -- rendering -----------------------------------------------------------------------------------

function render() {
  const run = state.run;
  if (!run || !run.plan) return;
  const plan = run.plan;
  const n = plan.steps.length;
  const live = LIVE.has(run.state) && !run.ended;
  const KINDS = { open_loop: "open loop", feedback: "closed loop", calibration: "calibration session", load_estimate: "load estimate" };
  $("#run-title").textContent = `Run ${run.id}${run.info && run.info.label ? ` — ${run.info.label}` : ""}`;
  $("#run-kind").textContent = KINDS[run.kind] || run.kind;
  const badge = $("#run-state");
  badge.textContent = run.state || "…";
  badge.className = `badge state-${run.state}`;
  badge.dataset.state = run.state;
  $("#run-reason").textContent = reasonText(run);
  $("#run-pause").disabled = !(live && run.state === "running");
  // a paused run goes on; an interrupted open-loop one resumes from its last completed waypoint
  $("#run-resume").disabled = !((live && run.state === "paused")
    || (run.state === "interrupted" && run.kind === "open_loop"));
  $("#run-abort").disabled = !live || run.state === "aborting";
  $("#run-report-link").href = `#history/${run.id}`;
  $("#run-report-link").classList.toggle("primary", !live);
  renderLoadNote(run);
  renderProgress(run, n, live);
  const last = run.step !== null ? run.setpoints.get(run.step) : null;
  renderGauges($("#run-gauges"), live && last ? last.kpa : null);
  renderReading(run, live);
  renderCorrections(run);
  renderSamples(run);
  renderBackbone(run, last);
  const applied = new Map();
  for (const [, sp] of run.setpoints) if (sp.planStep !== null && sp.planStep !== undefined) applied.set(sp.planStep, sp.applied);
  const currentPlan = run.step !== null ? planStepOf(run, run.step) : null;
  renderPressureChart($("#run-chart"), plan, { limits: state.limits, applied, current: live ? currentPlan : null });
  const events = run.events.slice(-80).reverse().map((e) => h("li", {}, h("b", {}, e.kind), ` ${eventText(e, run)}`));
  fill($("#run-events"), events.length ? events : h("li", { className: "muted" }, "waiting for events…"));
  renderResult(run);
}

function renderLoadNote(run) {
  const meta = (run.info && run.info.meta) || {};
  const trueLoad = meta.true_load_g;
  const planned = run.info ? run.info.load_g : null;
  const differs = trueLoad !== null && trueLoad !== undefined && Math.abs(trueLoad - planned) > 1e-6;
  fill($("#run-load"), `load ${run.kind === "load_estimate" ? "unknown (estimated by this run)" : `${f1(planned)} g planned`}`,
    differs ? [" · ", h("b", { className: "true-load" }, `the simulated arm carried ${f1(trueLoad)} g`)] : null,
    run.model ? ` · model ${run.model}` : "");
  const warnings = meta.warnings || [];       // said when the run was made (a short settle)
  fill($("#run-warnings"), warnings.map((w) => h("li", {}, w)));
  $("#run-warnings").hidden = warnings.length === 0;
}

function renderProgress(run, n, live) {
  const applied = run.setpoints.size;
  const planApplied = [...run.setpoints.values()].filter((sp) => sp.planStep !== null && sp.planStep !== undefined).length;
  const nCorr = [...run.setpoints.values()].filter((sp) => sp.kind === "correction").length;
  const nApproach = applied - planApplied - nCorr;      // a correction's approach from below
  const total = Math.max(n + nCorr + nApproach, applied);
  const wps = (run.plan.waypoints || []).length;
  $("#run-progress-bar").style.width = `${n ? (100 * Math.min(planApplied, n)) / n : 0}%`;
  const sp = run.step !== null ? run.setpoints.get(run.step) : null;
  let text;
  if (run.step === null) {
    text = `${plural(n, "step")} planned${wps ? ` for ${plural(wps, "waypoint")}` : ""}; nothing applied yet`;
  } else {
    text = `step ${run.step + 1} of ${total}`
      + (run.kind === "feedback" ? ` (${n} planned + ${plural(nCorr, "correction")}${nApproach ? ` and ${nApproach} approach` : ""})` : "")
      + (wps ? `, waypoint ${run.waypoint + 1} of ${wps}` : "")
      + (sp && sp.kind !== "move" ? ` (${sp.kind})` : "")
      + ` · ${applied} of ${total} setpoints applied · ${plural(run.samples.length, "sample")}`;
  }
  const p = $("#run-progress");
  p.textContent = text;
  p.dataset.applied = String(applied);
  p.dataset.total = String(n);
  p.dataset.step = run.step === null ? "" : String(run.step + 1);

  // time: from the run's own clock (started_at, ended_at, the setpoints' times)
  const info = run.info || {};
  const t = $("#run-time");
  if (!info.started_at) { t.textContent = ""; return; }
  const now = Date.now() / 1000 - (Number.isFinite(run.offset) ? run.offset : 0);
  const end = run.ended || !live ? (info.ended_at || now) : now;
  const elapsed = Math.max(0, end - info.started_at);
  t.dataset.elapsed = elapsed.toFixed(1);
  if (!live) {
    t.textContent = `took ${duration(elapsed)}`;
    t.dataset.remaining = "0";
    return;
  }
  const times = [...run.setpoints.values()].map((s) => s.t).filter(Number.isFinite).sort((a, b) => a - b);
  const perStep = times.length >= 2 ? (times[times.length - 1] - times[0]) / (times.length - 1) : (info.settle_s || 0);
  const left = Math.max(0, n - planApplied);
  const remaining = left * perStep + (sp ? Math.max(0, perStep - (now - sp.t)) : 0) * (left ? 1 : 0);
  t.dataset.remaining = remaining.toFixed(1);
  t.textContent = `elapsed ${duration(elapsed)} · remaining ≈ ${duration(remaining)} (${plural(left, "step")} left at ${duration(perStep)} each`
    + `${run.kind === "feedback" ? ", plus any corrections" : ""}${state.rig && state.rig.digitizer && state.rig.digitizer.kind === "manual" ? ", plus the readings you type" : ""})`;
}

/** What the reading at `step` should be near: the prediction, the target, or the model's tip
 *  at the setpoint (a calibration point: GET /backbone's last point); null while it is asked. */
function expectedAt(run, step) {
  const e = expected(run, { step, waypoint: run.awaiting ? run.awaiting.waypoint : 0 });
  if (e) return e;
  const sp = run.setpoints.get(step);
  if (!sp) return null;
  if (!sp.model) {
    sp.model = "asked";
    backbone(sp.kpa, run.info.load_g, run.model).then((b) => { sp.model = b.points_m[b.points_m.length - 1]; scheduleRender(); })
      .catch(() => { sp.model = null; });
  }
  return Array.isArray(sp.model) ? { tip: sp.model, what: "predicted" } : null;
}

function renderCorrections(run) {
  const box = $("#run-corrections");
  box.hidden = run.kind !== "feedback";
  if (box.hidden) return;
  const c = run.info.controller || {};
  const rows = corrections(run);
  const most = Math.max(c.max_corrections || 0, ...rows.map((r) => r.after.length));
  const tolCm = 100 * (c.tolerance_m || 0);
  $("#corrections-caption").textContent = `(tolerance ${f2(10 * tolCm)} mm, at most ${c.max_corrections} a waypoint, ${c.method || ""})`;
  const rows_ = rows.map((r) => {
    const final = r.after.length ? r.after[r.after.length - 1] : r.openLoop;
    const ok = final !== null && final <= tolCm + 1e-9;
    return h("tr", { dataset: { wp: r.w.index } }, h("td", { className: "num" }, r.w.index + 1), h("td", { className: "num" }, f2(r.openLoop)),
      Array.from({ length: most }, (_, k) => h("td", { className: "num" }, k < r.after.length ? f2(r.after[k]) : "")),
      h("td", { className: "num corrections-used" }, r.after.length),
      h("td", { className: `num ${final === null ? "" : ok ? "ok" : "bad"}` }, f2(final)));
  });
  fill($("#corrections-table"), table({ className: "data", id: "corrections" },
    ["#", "open loop (cm)", ...Array.from({ length: most }, (_, k) => `after ${k + 1}`), "corrections", "final (cm)"], rows_));
}

function renderSamples(run) {
  const plan = run.plan;
  const last = lastPlanSteps(plan);
  const isLast = (s) => { const ps = planStepOf(run, s.step); return (ps !== null && last.has(ps)) || (run.setpoints.get(s.step) || {}).kind === "correction"; };
  const rows = run.samples.slice(-SAMPLE_ROWS).map((s) => {
    const e = expected(run, s);
    const sp = run.setpoints.get(s.step) || {};
    return h("tr", { className: isLast(s) ? "at-waypoint" : "" }, h("td", { className: "num" }, s.step + 1),
      h("td", { className: "num" }, (plan.waypoints || []).length ? s.waypoint + 1 : "–"), h("td", {}, sp.kind || ""),
      h("td", { className: "mono" }, cmOf(s.tip)),
      h("td", { className: "mono", title: e && e.what === "target" ? "a correction: the target" : null }, e ? cmOf(e.tip) : "–"),
      h("td", { className: "num" }, e ? f2(100 * dist(s.tip, e.tip)) : "–"), h("td", {}, `${s.source}${s.n ? ` ×${s.n}` : ""}`));
  }).reverse();
  fill($("#run-samples"), run.samples.length
    ? [h("div", { className: "scroll" }, table({ className: "data report", id: "samples-table" }, ["step", "wp", "kind", "measured (cm)",
      ["predicted (cm)", { title: "a correction's: the target" }], ["|Δ| (cm)", { className: "num" }], "source"], rows)),
    h("p", { className: "muted small" }, `${run.samples.length > SAMPLE_ROWS ? `The last ${SAMPLE_ROWS} of ${run.samples.length} samples. ` : ""}`
      + "Bold rows are the waypoints' last steps and corrections: those the report uses.")]
    : h("p", { className: "muted" }, "No samples yet."));
  const points = run.samples.map((s) => {
    const e = expected(run, s);
    return e && { step: s.step, error_cm: 100 * dist(s.tip, e.tip), last: isLast(s), correction: e.what === "target" };
  }).filter(Boolean);
  const nCorr = [...run.setpoints.values()].filter((sp) => sp.kind === "correction").length;
  if (run.samples.length && !points.length) {
    fill($("#run-error-chart"), h("p", { className: "muted small" }, "Nothing to compare the samples with: this run's plan predicts no tips."));
  } else {
    renderErrorChart($("#run-error-chart"), Math.max(plan.steps.length + nCorr, run.setpoints.size), points);
  }
  const live = LIVE.has(run.state) && !run.ended;
  view.setLayers({
    samples: run.samples.map((s) => { const e = expected(run, s); return { tip: s.tip, step: s.step, last: isLast(s), predicted: e ? e.tip : null }; }),
    current: run.step !== null && live ? (expected(run, { step: run.step, waypoint: run.waypoint }) || {}).tip || null : null,
  });
}

/** The arm at the current setpoint (live) or the last one, fetched one at a time. */
function renderBackbone(run, last) {
  const bb = run.backbone;
  if (!last) return;
  const key = JSON.stringify(last.kpa);
  bb.want = { key, kpa: last.kpa, step: run.step };
  if (bb.busy || bb.have === key) return;
  bb.busy = true;
  const want = bb.want;
  backbone(want.kpa, run.info.load_g, run.model).then((b) => {
    if (state.run !== run) return;
    bb.have = want.key;
    view.setLayers({ backbone: { points: b.points_m, label: `the arm at step ${want.step + 1} (${b.model})` } });
  }).catch(() => { bb.have = want.key; }).finally(() => {
    bb.busy = false;
    if (state.run === run && bb.want.key !== bb.have) renderBackbone(run, run.setpoints.get(run.step));
  });
}

async function loadEstimate(run) {
  try {
    run.report = await get(`/runs/${run.id}/report`);
  } catch (err) {
    run.report = { error: err.message };
  }
  if (state.run === run) renderResult(run);
  if (run.report && Number.isFinite(run.report.load_estimate_g)) {
    emit("load-estimate", { run_id: run.id, load_g: run.report.load_estimate_g, sd_g: run.report.load_estimate_sd_g });
  }
}

/** The designed points measured so far (a calibration's poses): a sample at an approach
 *  setpoint only fixes the side of the play, and is not one of them (issue 22: a 36-point
 *  session said "88 points measured"). */
function measuredPoints(run) {
  const steps = (run.plan && run.plan.steps) || [];
  const measured = new Set(steps.filter((s) => s.measure !== false && s.kind !== "approach" && s.kind !== "vent").map((s) => s.step));
  return new Set(run.samples.filter((s) => measured.has(s.step)).map((s) => s.step)).size;
}

function renderResult(run) {
  const box = $("#run-result");
  const title = (text) => h("b", {}, text);
  if (run.kind === "calibration") {
    box.hidden = false;
    fill(box, title("A calibration session"), ` (${f1(run.info.load_g)} g on the tip, ${plural(measuredPoints(run), "point")} measured). `,
      run.ended ? ["Fit a model from it in ", h("a", { href: "#calibrate" }, "Calibrate"), "."] : "Fit a model from it in Calibrate once it is done.");
    return;
  }
  if (run.kind !== "load_estimate") { box.hidden = true; return; }
  box.hidden = false;
  const r = run.report;
  if (!run.ended || !r) {
    fill(box, title("Load estimate"), ": measuring the sag at the probe poses…");
    return;
  }
  if (r.error || !Number.isFinite(r.load_estimate_g)) {
    fill(box, title("Load estimate"), `: ${r.error || "none (the run did not finish)"}`);
    return;
  }
  const sd = Number.isFinite(r.load_estimate_sd_g) ? ` ± ${f2(r.load_estimate_sd_g)}` : "";
  const use = h("button", { id: "use-estimate", className: "primary small" }, `Use ${f1(r.load_estimate_g)} g as the plan's load`);
  fill(box, title("Load estimate"), ": ", h("span", { id: "load-estimate", dataset: { g: r.load_estimate_g } }, `${f2(r.load_estimate_g)}${sd} g`),
    ` on model ${r.model || ""}${Number.isFinite(r.rms_m) ? ` (rms of what remains ${f2(1000 * r.rms_m)} mm)` : ""}. `, use);
  use.addEventListener("click", () => emit("use-plan-input", { load_g: r.load_estimate_g }));
}

/** What a run's setpoints go to: waypoints of a plan, or the designed poses of a calibration
 *  session or a load estimate (issue 22: they read "waypoint 2…7"). */
export const goalWord = (kind) => (kind === "calibration" || kind === "load_estimate" ? "pose" : "wp");

// Operator pause, suspension and e-stop are three states, each told in its own words.
function reasonText(run) {
  if (!run.reason) return run.state === "paused" ? "paused by the operator" : "";
  if (run.state === "paused") return `paused by the operator: ${run.reason}`;
  if (run.state === "suspended") return `suspended, resumes by itself once clear: ${run.reason}`;
  return run.reason;
}

function eventText(e, run) {
  const d = e.data;
  switch (e.kind) {
    case "suspended": return `suspended at step ${d.step + 1} (wp ${d.waypoint + 1}): ${d.reason}`;
    case "resumed": return `resumed after ${f1(d.suspended_s)} s: wp ${d.waypoint + 1} again from below`;
    case "state": return `${d.state}${d.reason ? `: ${d.reason}` : ""}`;
    case "setpoint": return `step ${d.step + 1} (${goalWord(run.kind)} ${d.waypoint + 1}${d.kind && d.kind !== "move" ? `, ${d.kind}` : ""}): ${kpaOf(d)} kPa`;
    case "sample": return `step ${d.step + 1}: tip ${cmOf(d.tip_m)} cm (${d.source})`;
    case "awaiting_sample": return `waiting for a reading at step ${d.step + 1}`;
    case "fault": return `${d.fault}: ${d.reason || d.error || ""}`;
    default: return JSON.stringify(d);
  }
}

// -- control ------------------------------------------------------------------------------------

async function runControl(action) {
  const run = state.run;
  if (!run) return;
  $("#err-control").textContent = "";
  try {
    // The state comes from the event stream, in order; the response's may already be older.
    const body = action === "pause" ? { reason: $("#run-pause-reason").value.trim() } : undefined;
    await authed("POST", `/runs/${run.id}/${action}`, body);
    if (run.ended) {                      // an interrupted run resumed: follow it again
      state.run = null;
      await openRun(run.id);
      return;
    }
    render();
  } catch (err) {
    showApiError(err, $("#err-control"));
  }
  pollRig();
}

// -- wiring ------------------------------------------------------------------------------------


/** The 3-D view's legend: the lattice's sheets and the drawn arm's segments. */
function renderLegend() {
  fill($("#run-legend"), view.legend("lattice", "marks", "samples"));
}

export function initRun() {
  view = new View3D($("#run-canvas"), $("#run-tip"));
  renderLegend();
  on("workspace", renderLegend);    // the lattice's sheets are the workspace's (GET /workspace)
  for (const b of document.querySelectorAll("#view-run [data-preset]")) b.addEventListener("click", () => view.preset(b.dataset.preset));
  $("#run-pause").addEventListener("click", () => runControl("pause"));
  $("#run-resume").addEventListener("click", () => runControl("resume"));
  $("#run-abort").addEventListener("click", () => runControl("abort"));
  initReading({ expectedAt, sent: render });
  on("rig", (rig) => {
    const run = state.run;
    if (!run || document.body.dataset.view !== "run") return;
    const ex = (rig && rig.executor) || {};
    // a run that waits for a typed reading (also after a reload)
    if (ex.run_id === run.id && ex.awaiting_sample && !run.ended
      && (!run.awaiting || run.awaiting.step !== ex.awaiting_sample.step)) run.awaiting = ex.awaiting_sample;
    scheduleRender();      // the gauges and the clock, once a second
  });
  on("resize", () => { if (state.run && document.body.dataset.view === "run") scheduleRender(); });
}

export const runView = () => view;
