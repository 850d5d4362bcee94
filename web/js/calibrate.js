// The Calibrate view (#calibrate, #calibrate/<model>): calibration sessions, fitting a model to
// them, the fitted model's card, and choosing the model that plans and runs use.
//
// Why two sessions: the arm's sag under gravity depends on both the bundle's stiffness and any
// mass at the tip, and one unloaded session cannot tell a stiffer arm with a stylus from a
// softer one without; a second session with a known load hung on the tip, fitted together
// with the first, can. A session is an ordinary run (followed in the Run view, readings typed
// there with a manual digitizer); a fit takes seconds in the service's worker, and a refusal
// (too few or degenerate points, a name taken) is shown by the field it names. The chosen
// model is kept in this tab (state.model) and sent as `model` with plans, runs and estimates.

import { get } from "./api.js";
import { renderResiduals } from "./chart.js";
import { authed, clearErrors, numberField, showApiError, showFieldError } from "./forms.js";
import { pollRig } from "./rig.js";
import {
  $, $$, LIVE, emit, esc, f1, field, fieldDefault, fmt, loadModels, on, parseNumber, setModel, state, when,
} from "./state.js";

const cal = { card: null, fitting: false, live: false };
const scopeOf = (id) => $(id);
const mm = (m) => (m === null || m === undefined ? "–" : fmt(1000 * m, 2));

// -- sessions ----------------------------------------------------------------------------------

async function startSession() {
  const scope = scopeOf("#cal-session-panel");
  clearErrors(scope);
  $("#cal-status").textContent = "";
  const load = numberField($("#cal-load"), "load_g", "grams on the tip; 0 unloaded", scope);
  const points = numberField($("#cal-points"), "points", "measured setpoints", scope);
  const settleText = $("#cal-settle").value.trim();
  const settle = settleText === "" ? null : parseNumber(settleText);
  if (settle !== null && !Number.isFinite(settle)) showFieldError("settle_s", "must be a number of seconds (or empty)", scope);
  if (!Number.isFinite(load) || !Number.isFinite(points) || (settle !== null && !Number.isFinite(settle))) return;
  const body = { load_g: load, points, label: $("#cal-label").value || `calibration, ${f1(load)} g` };
  if (settle !== null) body.settle_s = settle;
  try {
    const created = await authed("POST", "/calibrations", body);
    $("#cal-status").textContent = `Session ${created.id} started.`;
    emit("runs");
    location.hash = `#run/${created.id}`;
  } catch (err) {
    showApiError(err, $("#err-cal"), scope);
  } finally {
    pollRig();
  }
}

async function loadSessions() {
  const host = $("#cal-runs");
  let runs;
  try {
    runs = (await get("/runs?limit=200")).filter((r) => r.kind === "calibration");
  } catch (err) {
    host.innerHTML = `<p class="field-error">${esc(err.message)}</p>`;
    return;
  }
  cal.live = runs.some((r) => LIVE.has(r.state));
  const checked = new Set($$("#cal-runs input[data-run]:checked").map((c) => Number(c.dataset.run)));
  host.innerHTML = runs.length ? `<table class="data" id="cal-runs-table"><thead><tr><th>fit</th><th>run</th><th>load (g)</th>
    <th>points</th><th>outcome</th><th>label</th><th>started</th></tr></thead><tbody>${runs.map((r) => `<tr data-session="${r.id}">
    <td><input type="checkbox" name="runs" data-run="${r.id}" aria-label="fit to run ${r.id}"${checked.has(r.id) ? " checked" : ""}${LIVE.has(r.state) ? " disabled" : ""}></td>
    <td class="num"><a href="#run/${r.id}">${r.id}</a></td><td class="num">${f1(r.load_g)}</td><td class="num">${esc((r.controller || {}).points ?? "")}</td>
    <td><span class="badge state-${esc(r.state)}" title="${esc(r.reason)}">${esc(r.state)}</span></td><td>${esc(r.label)}</td>
    <td>${esc(when(r.started_at || r.created_at))}</td></tr>`).join("")}</tbody></table>`
    : '<p class="muted">No calibration sessions yet: start one above.</p>';
}

// -- fitting ----------------------------------------------------------------------------------

async function fit() {
  if (cal.fitting) return;
  const scope = scopeOf("#cal-fit-panel");
  clearErrors(scope);
  const runs = $$("#cal-runs input[data-run]:checked").map((c) => Number(c.dataset.run));
  const name = $("#fit-name").value.trim();
  let ok = true;
  if (!name) { showFieldError("name", "give the new model a name", scope); ok = false; }
  if (!runs.length) { showFieldError("runs", "tick the sessions to fit (one unloaded, one with a known load)", scope); ok = false; }
  const folds = numberField($("#fit-folds"), "folds", "0 for none, or 2 to 20", scope);
  if (!Number.isFinite(folds)) ok = false;
  if (!ok) return;
  const body = { name, runs, folds, pressures: $("#fit-pressures").value };
  const params = $("#fit-params").value.split(/[\s,;]+/).filter(Boolean);
  if (params.length) body.fit = params;
  if ($("#fit-base").value) body.base = $("#fit-base").value;
  cal.fitting = true;
  $("#fit-button").disabled = true;
  const status = $("#fit-status");
  const t0 = performance.now();
  status.classList.add("working");
  status.dataset.state = "working";
  const tick = () => { status.textContent = `Fitting ${runs.length === 1 ? "run" : "runs"} ${runs.join(", ")}… ${((performance.now() - t0) / 1000).toFixed(0)} s (a fit takes seconds)`; };
  tick();
  const timer = setInterval(tick, 500);
  try {
    const card = await authed("POST", "/models", body);
    status.textContent = `Fitted ${card.name} in ${((performance.now() - t0) / 1000).toFixed(1)} s.`;
    status.dataset.state = "done";
    await loadModels();
    location.hash = `#calibrate/${encodeURIComponent(card.name)}`;
  } catch (err) {
    const named = Object.keys(err.fields || {}).filter(Boolean);
    status.textContent = err.status === 422 ? `The service refused the fit${named.length ? `, naming ${named.join(", ")}` : ""} (nothing was kept):`
      : `Not fitted (HTTP ${err.status || "–"}):`;
    status.dataset.state = "refused";
    showApiError(err, $("#err-fit"), scope);
  } finally {
    clearInterval(timer);
    status.classList.remove("working");
    cal.fitting = false;
    $("#fit-button").disabled = false;
  }
}

// -- models -----------------------------------------------------------------------------------

function renderModels() {
  const chosen = state.model || (state.health ? state.health.model : "");
  const host = $("#models-list");
  $("#fit-base").innerHTML = '<option value="">the model in use</option>'
    + state.models.map((m) => `<option value="${esc(m.name)}">${esc(m.name)}</option>`).join("");
  host.innerHTML = state.models.length ? `<table class="data clickable" id="models-table"><thead><tr><th>plans use</th><th>name</th><th>kind</th>
    <th>hash</th><th class="num">rms (mm)</th><th class="num">held out (mm)</th><th class="num">points</th><th>runs</th></tr></thead>
    <tbody>${state.models.map((m) => {
      const f = m.fit || {};
      const p = m.provenance || {};
      return `<tr data-model="${esc(m.name)}" class="${m.name === chosen ? "selected" : ""}${cal.card && cal.card.name === m.name ? " shown" : ""}" tabindex="0">
      <td><input type="radio" name="model-choice" value="${esc(m.name)}" aria-label="plan and run with ${esc(m.name)}"${m.name === chosen ? " checked" : ""}>
        ${m.in_use ? '<span class="chip ok small" title="the service\'s model in use">in use</span>' : ""}</td>
      <td><a href="#calibrate/${encodeURIComponent(m.name)}">${esc(m.name)}</a></td><td>${esc(p.kind || "")}</td><td class="mono">${esc(m.hash)}</td>
      <td class="num">${mm(f.rms_m)}</td><td class="num">${mm(f.kfold_rms_m)}</td><td class="num">${esc(f.n_points ?? "")}</td>
      <td>${esc((p.runs || []).join(", "))}</td></tr>`;
    }).join("")}</tbody></table>` : '<p class="muted">No models.</p>';
  const inUse = state.health ? state.health.model : "";
  $("#model-choice-note").innerHTML = `Plans, runs and load estimates use <b id="chosen-model">${esc(chosen)}</b>`
    + (chosen !== inUse ? ` (chosen here; the service's own is ${esc(inUse)}). A policy is bound to the model it was trained on:
      on this model plan with the exact method, or retrain one (<code>br2lab train --model ${esc(chosen)}</code>).` : " (the service's model in use).");
}

export async function showCard(name) {
  const host = $("#model-card");
  host.hidden = false;
  host.innerHTML = '<p class="muted">Loading the model…</p>';
  let m;
  try {
    m = await get(`/models/${encodeURIComponent(name)}`);
  } catch (err) {
    host.innerHTML = `<p class="field-error">Model ${esc(name)}: ${esc(err.message)}</p>`;
    return;
  }
  cal.card = m;
  renderModels();
  const f = m.fit || {};
  const fitted = new Set(f.params || []);
  const p = m.provenance || {};
  const params = Object.entries(m.params).map(([k, v]) => `<tr class="${fitted.has(k) ? "fitted" : ""}"><td class="mono">${esc(k)}</td>
    <td class="num">${fmtValue(v.value)}</td><td class="num">${v.sd !== undefined ? `± ${fmtValue(v.sd)}` : ""}</td><td>${esc(v.unit)}</td></tr>`).join("");
  const res = f.residuals || [];
  const resRows = res.map((r, i) => `<tr><td class="num">${i + 1}</td><td class="num">${r.run}</td><td class="num">${r.step + 1}</td>
    <td class="num">${mm(r.before_m)}</td><td class="num">${mm(r.after_m)}</td><td class="num">${mm(r.held_out_m)}</td></tr>`).join("");
  const chosen = (state.model || (state.health ? state.health.model : "")) === m.name;
  host.innerHTML = `<div class="toolbar"><h2 id="card-title">Model ${esc(m.name)}</h2><span class="muted mono">${esc(m.hash)}</span>
      <span class="spacer"></span>
      <button id="card-use" class="primary small"${chosen ? " disabled" : ""}>${chosen ? "Plans and runs use it" : "Use it for plans and runs"}</button></div>
    <p>${esc(m.description)}</p>
    <p class="muted small">${esc(p.kind || "")}${p.base_model ? ` from ${esc(p.base_model)} (${esc(p.base_hash || "")})` : ""}
      ${p.runs ? ` · runs ${esc(p.runs.join(", "))}` : ""}${p.created_utc ? ` · ${esc(p.created_utc)}` : ""}</p>
    ${m.fit ? `<div class="fit-figures" id="card-fit">
      <div><b>${mm(f.rms_before_m)} → ${mm(f.rms_m)} mm</b><span>rms over the ${esc(f.n_points)} points, before → after the fit</span></div>
      <div><b>${f.kfold_rms_m === null || f.kfold_rms_m === undefined ? "–" : `${mm(f.kfold_rms_m)} mm`}</b><span>held out (${f.folds ? `${f.folds}-fold` : "no"} cross-validation)</span></div>
      <div><b>${mm(f.max_m)} mm</b><span>largest residual after</span></div>
      <div><b>${esc(f.iterations ?? "–")} · ${fmt(f.seconds, 1)} s</b><span>solver evaluations · fit time (${esc(f.pressures || "")} pressures)</span></div></div>` : ""}
    <div class="card-grid">
      <div><h3>Parameters <span class="muted">(fitted ones in bold, ± one sd)</span></h3>
        <div class="table-wrap"><table class="data" id="card-params"><thead><tr><th>parameter</th><th class="num">value</th><th class="num">sd</th><th>unit</th></tr></thead>
        <tbody>${params}</tbody></table></div></div>
      <div>${res.length ? `<h3>Residuals per point (mm)</h3><div id="card-residuals" class="chart"></div>
        <details><summary>as a table (${res.length} points)</summary><div class="table-wrap scroll"><table class="data" id="card-residual-table"><thead><tr><th class="num">#</th>
        <th class="num">run</th><th class="num">step</th><th class="num">before</th><th class="num">after</th><th class="num">held out</th></tr></thead>
        <tbody>${resRows}</tbody></table></div></details>` : '<p class="muted">A model of its own (not fitted): no residuals.</p>'}</div>
    </div>`;
  if (res.length) renderResiduals($("#card-residuals"), res);
  $("#card-use").addEventListener("click", () => choose(m.name));
}

const fmtValue = (v) => (typeof v !== "number" ? esc(v) : Math.abs(v) >= 100 || v === 0 ? String(+v.toFixed(3)) : String(+v.toPrecision(4)));

function choose(name) {
  setModel(state.health && name === state.health.model ? null : name);
  renderModels();
  if (cal.card) showCard(cal.card.name);
}

// -- wiring ------------------------------------------------------------------------------------

export function initCalibrate() {
  $("#cal-start").addEventListener("click", startSession);
  $("#fit-button").addEventListener("click", fit);
  $("#models-list").addEventListener("change", (e) => {
    const r = e.target.closest("input[name=model-choice]");
    if (r) choose(r.value);
  });
  $("#cal-runs").addEventListener("change", (e) => {
    if (e.target.closest("input[data-run]")) e.target.removeAttribute("aria-invalid");
  });
  on("models", renderModels);
  on("resize", () => { if (cal.card && cal.card.fit && $("#card-residuals")) renderResiduals($("#card-residuals"), cal.card.fit.residuals || []); });
  on("runs", () => { if (document.body.dataset.view === "calibrate") loadSessions(); });
  on("rig", () => { if (cal.live && document.body.dataset.view === "calibrate") loadSessions(); });   // a session ending
}

export function calibrateReady() {
  const pts = field("CalibrationRequest", "points");
  if (pts.default !== undefined) $("#cal-points").value = String(pts.default);
  if (pts.minimum !== undefined) $("#cal-points-hint").textContent = `${pts.minimum}–${pts.maximum} (default ${pts.default}); each pose from below and above`;
  $("#cal-load").placeholder = `0–${state.health.load_max_g}`;
  $("#cal-settle").placeholder = `rig default ${state.health.settle_s} s`;
  const folds = fieldDefault("ModelRequest", "folds");
  if (folds !== undefined) $("#fit-folds").value = String(folds);
  const pressures = field("ModelRequest", "pressures");
  $("#fit-pressures").innerHTML = (pressures.enum || ["commanded"]).map((v) => `<option${v === pressures.default ? " selected" : ""}>${esc(v)}</option>`).join("");
}

export function showCalibrate(arg) {
  loadSessions();
  loadModels();
  if (arg) showCard(decodeURIComponent(arg));
}
