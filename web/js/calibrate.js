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
import { fill, h, table } from "./dom.js";
import {
  $, $$, LIVE, emit, f1, field, fieldDefault, fmt, loadModels, on, parseNumber, setModel, state, when,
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
    fill(host, h("p", { className: "field-error" }, err.message));
    return;
  }
  cal.live = runs.some((r) => LIVE.has(r.state));
  const checked = new Set($$("#cal-runs input[data-run]:checked").map((c) => Number(c.dataset.run)));
  const row = (r) => h("tr", { dataset: { session: r.id } },
    h("td", {}, h("input", { type: "checkbox", name: "runs", checked: checked.has(r.id), disabled: LIVE.has(r.state),
      dataset: { run: r.id }, attrs: { "aria-label": `fit to run ${r.id}` } })),
    h("td", { className: "num" }, h("a", { href: `#run/${Number(r.id)}` }, r.id)), h("td", { className: "num" }, f1(r.load_g)),
    h("td", { className: "num" }, (r.controller || {}).points ?? ""),
    h("td", {}, h("span", { className: `badge state-${r.state}`, title: r.reason || "" }, r.state)), h("td", {}, r.label),
    h("td", {}, when(r.started_at || r.created_at)));
  fill(host, runs.length ? table({ className: "data", id: "cal-runs-table" },
    ["fit", "run", "load (g)", "points", "outcome", "label", "started"], runs.map(row))
    : h("p", { className: "muted" }, "No calibration sessions yet: start one above."));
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
  if ($("#fit-acknowledge").checked) body.acknowledge = true;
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
  fill($("#fit-base"), h("option", { value: "" }, "the model in use"), state.models.map((m) => h("option", { value: m.name }, m.name)));
  const row = (m) => {
    const f = m.fit || {};
    const p = m.provenance || {};
    return h("tr", { dataset: { model: m.name }, tabIndex: 0,
      className: `${m.name === chosen ? "selected" : ""}${cal.card && cal.card.name === m.name ? " shown" : ""}` },
    h("td", {}, h("input", { type: "radio", name: "model-choice", value: m.name, checked: m.name === chosen,
      attrs: { "aria-label": `plan and run with ${m.name}` } }), " ",
    m.in_use ? h("span", { className: "chip ok small", title: "the service's model in use" }, "in use") : null),
    h("td", {}, h("a", { href: `#calibrate/${encodeURIComponent(m.name)}` }, m.name),
      (f.warnings || []).length ? [" ", h("span", { className: "chip warn small", title: f.warnings.join("; ") }, "weak fit")] : null),
    h("td", {}, p.kind || ""),
    h("td", { className: "mono" }, m.hash),
    h("td", { className: "num" }, mm(f.rms_m)), h("td", { className: "num" }, mm(f.kfold_rms_m)), h("td", { className: "num" }, f.n_points ?? ""),
    h("td", {}, (p.runs || []).join(", ")));
  };
  fill(host, state.models.length ? table({ className: "data clickable", id: "models-table" },
    ["plans use", "name", "kind", "hash", ["rms (mm)", { className: "num" }], ["held out (mm)", { className: "num" }],
      ["points", { className: "num" }], "runs"], state.models.map(row))
    : h("p", { className: "muted" }, "No models."));
  const inUse = state.health ? state.health.model : "";
  fill($("#model-choice-note"), "Plans, runs and load estimates use ", h("b", { id: "chosen-model" }, chosen),
    chosen !== inUse ? [` (chosen here; the service's own is ${inUse}). A policy is bound to the model it was trained on: `
      + "on this model plan with the exact method, or retrain one (", h("code", {}, `br2lab train --model ${chosen}`), ")."]
      : " (the service's model in use).");
}

export async function showCard(name) {
  const host = $("#model-card");
  host.hidden = false;
  fill(host, h("p", { className: "muted" }, "Loading the model…"));
  let m;
  try {
    m = await get(`/models/${encodeURIComponent(name)}`);
  } catch (err) {
    fill(host, h("p", { className: "field-error" }, `Model ${name}: ${err.message}`));
    return;
  }
  cal.card = m;
  renderModels();
  const f = m.fit || {};
  const fitted = new Set(f.params || []);
  const p = m.provenance || {};
  const params = Object.entries(m.params).map(([k, v]) => h("tr", { className: fitted.has(k) ? "fitted" : "" },
    h("td", { className: "mono" }, k), h("td", { className: "num" }, fmtValue(v.value)),
    h("td", { className: "num" }, v.sd !== undefined && v.sd !== null ? `± ${fmtValue(v.sd)}` : ""), h("td", {}, v.unit)));
  const res = f.residuals || [];
  const resRows = res.map((r, i) => h("tr", {}, [i + 1, r.run, r.step + 1, mm(r.before_m), mm(r.after_m), mm(r.held_out_m)]
    .map((v) => h("td", { className: "num" }, v))));
  const chosen = (state.model || (state.health ? state.health.model : "")) === m.name;
  const figure = (value, words) => h("div", {}, h("b", {}, value), h("span", {}, words));
  const use = h("button", { id: "card-use", className: "primary small", disabled: chosen }, chosen ? "Plans and runs use it" : "Use it for plans and runs");
  fill(host,
    h("div", { className: "toolbar" }, h("h2", { id: "card-title" }, `Model ${m.name}`), h("span", { className: "muted mono" }, m.hash),
      h("span", { className: "spacer" }), use),
    h("p", {}, m.description),
    (f.warnings || []).length ? h("ul", { className: "warnings", id: "card-warnings" },
      f.warnings.map((w) => h("li", {}, `Weak fit (acknowledged): ${w}`))) : null,
    h("p", { className: "muted small" }, p.kind || "", p.base_model ? ` from ${p.base_model} (${p.base_hash || ""})` : "",
      p.runs ? ` · runs ${p.runs.join(", ")}` : "", p.created_utc ? ` · ${p.created_utc}` : ""),
    m.fit ? h("div", { className: "fit-figures", id: "card-fit" },
      figure(`${mm(f.rms_before_m)} → ${mm(f.rms_m)} mm`, `rms over the ${f.n_points} points, before → after the fit`),
      figure(f.kfold_rms_m === null || f.kfold_rms_m === undefined ? "–" : `${mm(f.kfold_rms_m)} mm`,
        `held out (${f.folds ? `${f.folds}-fold` : "no"} cross-validation)`),
      figure(`${mm(f.max_m)} mm`, "largest residual after"),
      figure(`${f.iterations ?? "–"} · ${fmt(f.seconds, 1)} s`, `solver evaluations · fit time (${f.pressures || ""} pressures)`)) : null,
    h("div", { className: "card-grid" },
      h("div", {}, h("h3", {}, "Parameters ", h("span", { className: "muted" }, "(fitted ones in bold, ± one sd)")),
        h("div", { className: "table-wrap" }, table({ className: "data", id: "card-params" },
          ["parameter", ["value", { className: "num" }], ["sd", { className: "num" }], "unit"], params))),
      h("div", {}, res.length ? [h("h3", {}, "Residuals per point (mm)"), h("div", { id: "card-residuals", className: "chart" }),
        h("details", {}, h("summary", {}, `as a table (${res.length} points)`), h("div", { className: "table-wrap scroll" },
          table({ className: "data", id: "card-residual-table" }, ["#", "run", "step", "before", "after", "held out"]
            .map((c) => [c, { className: "num" }]), resRows)))]
        : h("p", { className: "muted" }, "A model of its own (not fitted): no residuals."))));
  if (res.length) renderResiduals($("#card-residuals"), res);
  use.addEventListener("click", () => choose(m.name));
}

const fmtValue = (v) => (typeof v !== "number" ? String(v) : Math.abs(v) >= 100 || v === 0 ? String(+v.toFixed(3)) : String(+v.toPrecision(4)));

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
  fill($("#fit-pressures"), (pressures.enum || ["commanded"]).map((v) => h("option", { selected: v === pressures.default }, v)));
}

export function showCalibrate(arg) {
  loadSessions();
  loadModels();
  if (arg) showCard(decodeURIComponent(arg));
}
