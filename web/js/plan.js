// The Plan view: the planning inputs (load, method, policy, tolerance, continuous, the model
// chosen in Calibrate), the plan and what it misses, and starting a run of it (open loop or
// with the loop closed on the measured tip), or a load estimate.
//
// Why a miss is loud: `reachable` says there is a lattice point near a target, not that this
// plan gets there; each waypoint's `on_target` (predicted error within the plan's tolerance)
// does. A miss is red with its size, the plan's `warnings` are shown in words, and a plan with
// misses runs only after a confirmation. The plan that is shown is the plan that runs: a run
// of stale inputs plans them first, so the confirmation is always about what will run.

import { get, post } from "./api.js";
import { renderPressureChart } from "./chart.js";
import { authed, clearErrors, confirmDialog, showApiError, showFieldError } from "./forms.js";
import { pollRig } from "./rig.js";
import { fill, h, table } from "./dom.js";
import {
  $, $$, armOf, backbone, cmOf, emit, f1, f2, field, fieldDefault, fmt, channelsOf, kpaHead, kpaOf, modelName, on, parseNumber, plural, state,
} from "./state.js";
import { View3D, pathLayer, waypointLayer } from "./view3d.js";
import { addWaypointM, initWaypoints, renderWaypointTable, setWaypoints, typedCm, waypointsM } from "./waypoints.js";

/** The paper's Table II waypoints, cm (the model's tips at its 0 g pressures). Data, not limits. */
const PAPER_CM = [[6.94, -1.16, -29.83], [18.84, 0, -19.9], [17.73, -6.6, -19.45], [14.68, -6.21, -23.85]];

const plan = { shown: null, key: null, ws: null, wsKey: null, selected: null, view: null, estimate: null };
const scope = () => $("#waypoints-panel");
const method = () => ($("input[name=method]:checked") || {}).value || "exact";

export const planView = () => plan.view;

// -- inputs -----------------------------------------------------------------------------------

function currentKey() {
  return JSON.stringify([typedCm(), parseNumber($("#load").value), method(),
    method() === "policy" ? $("#policy").value : "", parseNumber($("#tolerance").value),
    $("#continuous").checked, state.model]);
}

const planIsFresh = () => Boolean(plan.shown) && plan.key === currentKey();

/** The POST /plan body from the form, or null (errors shown by their fields). */
function planRequest() {
  const wps = waypointsM(scope());
  const load = parseNumber($("#load").value);
  const tolCm = parseNumber($("#tolerance").value);
  let ok = wps !== null;
  if (!Number.isFinite(load)) { showFieldError("load_g", "must be a number of grams", scope()); ok = false; }
  if (!Number.isFinite(tolCm)) { showFieldError("tolerance_m", "must be a number of cm", scope()); ok = false; }
  if (!ok) return null;
  const body = { waypoints: wps, load_g: load, method: method(), tolerance_m: tolCm / 100 };
  if ($("#continuous").checked) body.continuous = true;
  if (body.method === "policy" && $("#policy").value) body.policy = $("#policy").value;
  if (state.model) body.model = state.model;
  return body;
}

/** After any edit: the plan goes stale, the view shows the waypoints as typed. */
function inputsChanged() {
  const fresh = planIsFresh();
  $("#view-plan").classList.toggle("stale", Boolean(plan.shown) && !fresh);
  if (plan.shown && !fresh) $("#plan-status").textContent = "The plan is out of date: plan again.";
  renderPlanCells();
  render3d();
  renderSimArm();
}

// -- planning ---------------------------------------------------------------------------------

async function doPlan() {
  clearErrors(scope());
  $("#plan-status").textContent = "";
  const body = planRequest();
  if (!body) {
    $("#plan-status").textContent = "Fix the fields marked in red.";
    return null;
  }
  const key = currentKey();
  $("#plan-button").disabled = true;
  $("#plan-status").textContent = "Planning…";
  try {
    const p = await post("/plan", body);
    plan.shown = p;
    plan.key = key;
    plan.selected = p.waypoints.length - 1;
    const misses = p.waypoints.filter((w) => !w.on_target);
    const out = misses.filter((w) => !w.reachable).length;
    $("#plan-status").textContent = `${plural(p.steps.length, "step")} for ${plural(p.waypoints.length, "waypoint")}; `
      + (misses.length ? `${misses.length} ${misses.length === 1 ? "misses" : "miss"} the tolerance of ${f2(100 * p.tolerance_m)} cm`
        + (out ? ` (${out} unreachable)` : "") + " (marked ✗)" : `all within ${f2(100 * p.tolerance_m)} cm`)
      + ` · ${p.method}${p.policy ? ` (${p.policy})` : ""}`;
    const flat = body.waypoints.flat();
    if (flat.every((v) => Math.abs(v) < 0.01) && flat.some((v) => v !== 0)) {
      $("#plan-status").textContent += ". Every coordinate is under 1 cm: were they typed in metres? The table takes cm.";
    }
    renderPlanOutputs();
    return p;
  } catch (err) {
    inputsChanged();
    $("#plan-status").textContent = err.status === 422 ? "The service refused the plan: see the fields marked. " : "";
    showApiError(err, $("#plan-status"), scope());
    return null;
  } finally {
    $("#plan-button").disabled = false;
  }
}

function renderPlanOutputs() {
  const p = plan.shown;
  $("#view-plan").classList.remove("stale");
  renderPressureChart($("#plan-chart"), p, { limits: state.limits });
  $("#chart-caption").textContent = `(${plural(p.steps.length, "step")}, load ${f1(p.load_g)} g, ${p.method})`;
  fill($("#plan-table"), planTable(p));
  fill($("#plan-warnings"), (p.warnings || []).map((w) => h("li", {}, w)));
  $("#plan-warnings").hidden = !(p.warnings || []).length;
  renderPlanCells();
  render3d();
}

function renderPlanCells() {
  const fresh = planIsFresh();
  for (const cell of $$("[data-plan-cell]")) {
    const i = Number(cell.dataset.planCell);
    const w = fresh && plan.shown.waypoints[i];
    cell.className = "wp-plan";
    cell.title = "";
    if (!w) { cell.textContent = ""; continue; }
    const err = f2(100 * w.predicted_error_m);
    if (w.on_target) {
      cell.textContent = `✓ ${err}`;
      cell.title = `on target: predicted error ${err} cm (tolerance ${f2(100 * plan.shown.tolerance_m)} cm), ${w.n_steps} steps, ${w.half} half`;
      cell.classList.add("ok");
    } else {
      cell.textContent = `✗ misses ${err}`;
      cell.title = w.reachable ? `misses: the plan's predicted error is ${err} cm, beyond the tolerance`
        : `out of reach: the nearest reachable point (${cmOf(w.nearest_reachable_m)}) is ${f2(100 * w.nearest_distance_m)} cm away`;
      cell.classList.add("bad");
    }
  }
}

function planTable(p) {
  const cell = (content, className = "") => h("td", { className }, content);
  const rows = p.waypoints.map((w) => h("tr", { className: `${w.on_target ? "" : "miss"}${w.index === plan.selected ? " selected" : ""}`,
    dataset: { wp: w.index }, tabIndex: 0 },
  cell(w.index + 1, "num"), cell(cmOf(w.target_m), "mono"), cell(w.half),
  cell(kpaOf(w), "mono"),
  cell([`${w.n_steps} `, h("span", { className: "muted" }, `(${w.first_step + 1}–${w.first_step + w.n_steps})`)], "num"),
  cell(w.optimal_steps ?? "–", "num"), cell(w.exact_steps ?? "–", "num"), cell(cmOf(w.predicted_tip_m), "mono"),
  cell(f2(100 * w.predicted_error_m), "num predicted"),
  cell(w.on_target ? "yes" : h("b", {}, `misses by ${f2(100 * w.predicted_error_m)} cm`), w.on_target ? "ok" : "bad"),
  cell(w.reachable ? "yes" : [h("b", {}, "no"), `: nearest ${cmOf(w.nearest_reachable_m)}, ${f2(100 * w.nearest_distance_m)} cm away`])));
  return [h("div", { className: "table-wrap" }, table({ className: "data report clickable", id: "plan-waypoints" }, ["#", "target (cm)", "half",
    kpaHead(channelsOf(p.waypoints[0])), ["steps", { title: "the steps this plan takes to the waypoint (venting included), and which" }],
    ["optimum (Table I)", { title: "Table I's optimum: the fewest actions from where the leg starts to any lattice point within 1 cm of the target (venting excluded)" }],
    ["exact planner", { title: "the exact planner's actions to the nearest lattice point (it goes all the way, not to 1 cm)" }],
    "predicted tip (cm)", "predicted error (cm)", `within ${f2(100 * p.tolerance_m)} cm`, "reachable"], rows)),
  h("p", { className: "muted small" }, "Optimum: as Table I, the fewest actions to any lattice point within 1 cm of the target; exact planner: its actions to the nearest lattice point. "
    + `Click a row to draw the arm at that waypoint. Model ${p.model_hash} · lattice ${p.lattice_hash}${p.policy_hash ? ` · policy ${p.policy_hash.slice(0, 12)}` : ""}`)];
}

// -- the 3D view ------------------------------------------------------------------------------

function render3d() {
  const fresh = planIsFresh();
  const pending = fresh ? [] : typedCm().map((p) => p.map((v) => v / 100)).filter((p) => p.every(Number.isFinite));
  plan.view.setLayers({
    pending,
    waypoints: fresh ? waypointLayer(plan.shown) : [],
    path: fresh ? pathLayer(plan.shown) : [],
  });
  if (!fresh) { plan.view.setLayers({ backbone: null }); return; }
  const w = plan.shown.waypoints[plan.selected ?? plan.shown.waypoints.length - 1];
  if (!w) return;
  const key = plan.key;
  armOf(modelName()).then((arm) => { plan.view.setArm(arm); renderWorkspaceKeys(); }).catch(() => {});
  backbone(w, plan.shown.load_g, modelName())
    .then((b) => { if (plan.key === key && planIsFresh()) plan.view.setLayers({ backbone: { points: b.points_m, label: `the arm at waypoint ${w.index + 1}` } }); })
    .catch(() => {});
}

/** The legend and a show/hide toggle per lattice sheet (GET /workspace's, the BR²'s rot1 and
 *  rot2 halves), made again for each workspace: the arm says what there is to show. */
function renderWorkspaceKeys() {
  fill($("#plan-legend"), plan.view.legend("lattice", "marks"),
    h("span", { className: "muted" }, "axes 10 cm · drag: rotate · shift-drag: pan · wheel: zoom at the cursor · double-click: reset"));
  const sheets = (plan.ws && plan.ws.sheets) || [];
  fill($("#sheet-toggles"), sheets.map((name) => {
    const box = h("input", { type: "checkbox", id: `show-${name}`, checked: plan.view.show[name] !== false });
    box.addEventListener("change", (e) => plan.view.setHalfVisible(name, e.target.checked));
    return h("label", { className: "toggle" }, box, ` ${name} half`);
  }));
}

async function loadWorkspace() {
  const load = parseNumber($("#load").value);
  const max = state.health ? state.health.load_max_g : 0;
  if (!Number.isFinite(load) || load < 0 || load > max) return;
  const model = state.model && state.model !== state.health.model ? state.model : "";
  const key = `${load}|${model}`;
  if (key === plan.wsKey) return;
  plan.wsKey = key;
  $("#ws-caption").textContent = `(loading ${load} g…)`;
  try {
    const arm = await armOf(model);
    if (plan.wsKey !== key) return;
    if (arm && !arm.lattice) {               // nothing to tabulate: the marks frame the view
      plan.ws = null;
      state.ws = null;
      plan.view.setWorkspace(null);
      renderWorkspaceKeys();
      $("#ws-caption").textContent = `arm ${arm.name}: no lattice (continuous planning)${model ? ` · model ${model}` : ""}`;
      $("#view-plan").dataset.workspaceLoad = String(load);
      return;
    }
    const ws = await get(`/workspace?load_g=${encodeURIComponent(load)}${model ? `&model=${encodeURIComponent(model)}` : ""}`);
    if (plan.wsKey !== key) return;
    plan.ws = ws;
    state.ws = ws;
    plan.view.setWorkspace(ws);
    renderWorkspaceKeys();
    $("#ws-caption").textContent = `load ${ws.load_g} g · ${ws.shape.join(" × ")} lattice per half${model ? ` · model ${model}` : ""}`;
    $("#view-plan").dataset.workspaceLoad = String(ws.load_g);
    emit("workspace", ws);
  } catch (err) {
    plan.wsKey = null;
    $("#ws-caption").textContent = "(not loaded)";
    $("#err-load_g").textContent = "";
    showApiError(err, $("#err-load_g"), scope());
  }
}


// -- policies, the model, the simulated arm ------------------------------------------------------

async function loadPolicies() {
  const select = $("#policy");
  const note = $("#policy-note");
  let cards = [];
  try {
    cards = await get("/policies");
    if (!Array.isArray(cards)) cards = [];
  } catch (err) {
    note.textContent = `policies unavailable: ${err.message}`;
  }
  select.replaceChildren();
  for (const card of cards) {
    const o = document.createElement("option");
    o.value = card.name;
    o.textContent = card.name + (card.default ? " (default)" : "");
    // a family policy (issue 23) has no one load or model: it names its arms and loads instead
    const family = card.family && card.family.arm && Array.isArray(card.family.load_g)
      ? `${card.family.arm.name} arms, ${card.family.load_g[0]}–${card.family.load_g[1]} g` : undefined;
    o.title = [["preset", card.preset], ["seed", card.seed], ["trained at", card.trained_load_g != null ? `${card.trained_load_g} g` : undefined],
      ["valid for", family], ["model", family ? undefined : card.model_hash], ["lattice", card.lattice_hash]].filter(([, v]) => v !== undefined && v !== null)
      .map(([k, v]) => `${k}: ${v}`).join(" · ");
    o.selected = Boolean(card.default);
    select.appendChild(o);
  }
  if (!cards.length) {
    const o = document.createElement("option");
    o.value = "";
    o.textContent = "(service default)";
    select.appendChild(o);
    if (!note.textContent) note.textContent = "No policies shipped yet: plan with the exact method.";
  } else {
    note.textContent = `${cards.length} ${cards.length === 1 ? "policy" : "policies"} from the service`;
  }
  const m = cards.length ? "policy" : "exact";
  if (!$("input[name=method]:checked")) $(`#method-${m}`).checked = true;
  select.disabled = method() !== "policy";
  inputsChanged();
  renderMethods();
}

/** The methods the chosen model's arm (GET /arm) plans with: one without a lattice (the
 *  two-segment arm's six channels) only the continuous planner, the policy and exact ones
 *  off. */
function renderMethods() {
  const model = modelName();
  armOf(model).then((arm) => {
    if (modelName() !== model || !arm) return;
    const lattice = Boolean(arm.lattice);
    const before = method();
    for (const id of ["#method-policy", "#method-exact", "#continuous"]) $(id).disabled = !lattice;
    if (!lattice) $("#method-continuous").checked = true;
    else if (before === "continuous" && $("#view-plan").dataset.methodFromArm === "1") $("#method-exact").checked = true;
    $("#view-plan").dataset.methodFromArm = lattice ? "" : "1";
    $("#view-plan").dataset.arm = arm.name;
    $("#policy").disabled = method() !== "policy";
    if (method() !== before) inputsChanged();       // only a change of method: a plan's errors stay
  }).catch(() => {});
}

function renderModelNote() {
  const name = modelName();
  const card = state.models.find((m) => m.name === name);
  const fitted = card && card.provenance && card.provenance.kind === "fitted";
  fill($("#model-note"), h("b", { id: "plan-model" }, name),
    state.model && state.health && state.model !== state.health.model ? " (chosen in Calibrate)" : " (the service's model in use)",
    fitted ? ` · fitted to runs ${(card.provenance.runs || []).join(", ")}` : "",
    " · ", h("a", { href: "#calibrate" }, "choose…"));
}

/** Beside the load: what the simulated arm really carries when the rig file pins it. */
function renderSimArm() {
  const sim = state.rig && state.rig.sim_arm;
  const box = $("#sim-arm-note");
  const load = parseNumber($("#load").value);
  const notes = [];
  let pinned = false;
  if (sim && sim.load_pinned) {
    const differs = !Number.isFinite(load) || Math.abs(sim.true_load_g - load) > 1e-6;
    notes.push(differs ? h("span", { className: "true-load" }, "The simulated arm carries ", h("b", {}, `${f1(sim.true_load_g)} g`),
      ` whatever is planned (the rig file pins it); planned: ${Number.isFinite(load) ? `${f1(load)} g` : "–"}.`)
      : `The simulated arm carries the planned ${f1(sim.true_load_g)} g (pinned by the rig file).`);
    pinned = differs;
  }
  if (sim && !sim.is_model_in_use) notes.push("The simulated arm is an arm of its own (the rig file's [arm]), not the model in use.");
  fill(box, notes.map((n, i) => (i ? [" ", n] : n)));
  box.hidden = !notes.length;
  box.classList.toggle("warn", pinned);
}

// -- runs and load estimates ---------------------------------------------------------------------

function settleValue() {
  const text = $("#settle").value.trim();
  if (text === "") return null;
  const v = parseNumber(text);
  if (!Number.isFinite(v)) {
    showFieldError("settle_s", "must be a number of seconds (or empty for the rig's default)", scope());
    return undefined;
  }
  return v;
}

function feedbackBody() {
  if (!$("#feedback-on").checked) return null;
  const tol = parseNumber($("#fb-tolerance").value);
  const corrections = parseNumber($("#fb-corrections").value);
  let ok = true;
  if (!Number.isFinite(tol)) { showFieldError("feedback.tolerance_m", "must be a number of mm", scope()); ok = false; }
  if (!Number.isInteger(corrections)) { showFieldError("feedback.max_corrections", "must be a whole number", scope()); ok = false; }
  return ok ? { tolerance_m: tol / 1000, max_corrections: corrections, method: $("#fb-method").value } : undefined;
}

/** Start the plan shown now, or (`queued`) add it to the session queue as a run item. */
async function startRun(queued = false) {
  clearErrors(scope());
  $("#run-status").textContent = "";
  const settle = settleValue();
  const feedback = feedbackBody();
  if (settle === undefined || feedback === undefined) return;
  if (!planIsFresh() && !(await doPlan())) {            // the plan that runs is the one shown
    $("#run-status").textContent = "Not started: the plan failed.";
    return;
  }
  const p = plan.shown;
  const said = (p.warnings || []).filter((w) => !w.startsWith("model "));   // not the model's
  const misses = said.length ? said : p.waypoints.filter((w) => !w.on_target)
    .map((w) => `waypoint ${w.index + 1} misses by ${f2(100 * w.predicted_error_m)} cm`);
  if (misses.length && !(await confirmDialog("Run a plan that misses?",
    [`The plan misses ${plural(misses.length, "waypoint")} (tolerance ${f2(100 * p.tolerance_m)} cm):`, ...misses,
      "The arm goes where the plan predicts, not to the target."], "Run anyway"))) {
    $("#run-status").textContent = "Not started.";
    return;
  }
  const body = { plan: p, label: $("#label").value };
  if (settle !== null) body.settle_s = settle;
  if (feedback) body.feedback = feedback;
  if (queued === true) {
    try {
      const item = await authed("POST", "/queue", { kind: "run", label: body.label, request: body });
      $("#run-status").textContent = `Queued as item ${item.id}.`;
      emit("queue-changed");
    } catch (err) {
      showApiError(err, $("#err-run"), scope());
    }
    return;
  }
  $("#run-button").disabled = true;
  $("#run-status").textContent = "Starting…";
  try {
    const created = await authed("POST", "/runs", body);
    $("#run-status").textContent = `Run ${created.id} started.`;
    location.hash = `#run/${created.id}`;
  } catch (err) {
    $("#run-status").textContent = "";
    showApiError(err, $("#err-run"), scope());
  } finally {
    $("#run-button").disabled = false;
    pollRig();
  }
}

async function startLoadEstimate() {
  const box = $("#estimate-box");
  clearErrors(box);
  const settle = settleValue();
  if (settle === undefined) return;
  const points = parseNumber($("#est-points").value);
  const body = { points, label: $("#label").value || "load estimate" };
  if (state.model) body.model = state.model;
  if (settle !== null) body.settle_s = settle;
  const simLoad = $("#est-sim-load").value.trim();
  if (state.rig && state.rig.sim_arm && simLoad !== "") body.load_g = parseNumber(simLoad);
  try {
    const created = await authed("POST", "/load-estimates", body);
    location.hash = `#run/${created.id}`;
  } catch (err) {
    showApiError(err, $("#err-estimate"), box);
  } finally {
    pollRig();
  }
}

/** A finished load estimate (run.js): offer it beside the load field. */
function showEstimate(est) {
  plan.estimate = est;
  const use = h("button", { className: "small", id: "estimate-use", type: "button" }, "Use it");
  fill($("#estimate-result"), "Estimated ", h("b", {}, `${f2(est.load_g)}${est.sd_g !== null && est.sd_g !== undefined ? ` ± ${f2(est.sd_g)}` : ""} g`),
    ` (run ${est.run_id}) `, use);
  $("#estimate-result").hidden = false;
  use.addEventListener("click", () => setLoad(est.load_g));
}

function setLoad(g) {
  $("#load").value = fmt(g, 1);
  $("#load").dispatchEvent(new Event("input"));
}

// -- wiring -----------------------------------------------------------------------------------

export function initPlan() {
  plan.view = new View3D($("#plan-canvas"), $("#plan-tip"), {
    canPick: () => $("#pick-toggle").checked,
    onPick: (tip) => {
      const n = addWaypointM(tip);
      $("#plan-status").textContent = `Added waypoint ${n} from the workspace.`;
    },
  });
  initWaypoints({ changed: inputsChanged, rendered: renderPlanCells, enter: doPlan });
  renderWorkspaceKeys();
  for (const b of $$("#view-plan [data-preset]")) b.addEventListener("click", () => plan.view.preset(b.dataset.preset));
  $("#pick-toggle").addEventListener("change", (e) => $("#view-plan .view3d-panel").classList.toggle("picking", e.target.checked));
  $("#wp-example").addEventListener("click", () => setWaypoints(PAPER_CM));

  let wsTimer = null;
  $("#load").addEventListener("input", () => {
    $("#err-load_g").textContent = "";
    $("#load").removeAttribute("aria-invalid");
    inputsChanged();
    clearTimeout(wsTimer);
    wsTimer = setTimeout(loadWorkspace, 400);
  });
  for (const r of $$("input[name=method]")) {
    r.addEventListener("change", () => { $("#policy").disabled = method() !== "policy"; inputsChanged(); });
  }
  for (const id of ["#policy", "#continuous"]) $(id).addEventListener("change", inputsChanged);
  $("#tolerance").addEventListener("input", inputsChanged);
  $("#plan-button").addEventListener("click", doPlan);
  $("#run-button").addEventListener("click", () => startRun());
  $("#queue-button").addEventListener("click", () => startRun(true));
  $("#estimate-button").addEventListener("click", startLoadEstimate);
  $("#feedback-on").addEventListener("change", (e) => { $("#feedback-fields").hidden = !e.target.checked; });
  $("#plan-table").addEventListener("click", (e) => {
    const tr = e.target.closest("tr[data-wp]");
    if (!tr || !planIsFresh()) return;
    plan.selected = Number(tr.dataset.wp);
    for (const row of $$("#plan-waypoints tr[data-wp]")) row.classList.toggle("selected", row === tr);
    render3d();
  });

  on("rig", (rig) => {
    if (!rig) return;
    if (rig.settle_s !== undefined) $("#settle").placeholder = `rig default ${rig.settle_s} s`;
    const digitizer = rig.digitizer ? rig.digitizer.kind : "none";
    $("#feedback-note").textContent = digitizer === "none" ? "This rig has no digitizer: the loop cannot be closed."
      : `measured by the ${digitizer} digitizer${digitizer === "manual" ? " (you type each reading)" : ""}`;
    $("#est-sim").hidden = !rig.sim_arm;
    renderSimArm();
  });
  on("model", () => { plan.wsKey = null; loadWorkspace(); inputsChanged(); renderModelNote(); renderMethods(); });
  on("models", renderModelNote);
  on("load-estimate", showEstimate);
  on("resize", () => { if (plan.shown) renderPressureChart($("#plan-chart"), plan.shown, { limits: state.limits }); });
  on("use-plan-input", ({ waypoints_cm: wps, load_g: load }) => {
    if (wps) setWaypoints(wps);
    if (load !== undefined && load !== null) setLoad(load);
    location.hash = "#plan";
  });
  renderWaypointTable();
}

/** Once the service has said its limits and defaults (GET /health, /openapi.json). */
export function planReady() {
  const health = state.health;
  $("#load-hint").textContent = `0–${health.load_max_g} g on the tip`;
  $("#settle").placeholder = `rig default ${health.settle_s} s`;
  const tol = fieldDefault("PlanRequest", "tolerance_m");
  if (tol !== undefined && $("#tolerance").value === "") $("#tolerance").value = String(100 * tol);
  const tf = field("PlanRequest", "tolerance_m");
  if (tf.minimum !== undefined) $("#tolerance-hint").textContent = `${100 * tf.minimum}–${100 * tf.maximum} cm`;
  const ft = fieldDefault("FeedbackRequest", "tolerance_m");
  if (ft !== undefined) $("#fb-tolerance").value = String(1000 * ft);
  const fc = fieldDefault("FeedbackRequest", "max_corrections");
  if (fc !== undefined) $("#fb-corrections").value = String(fc);
  const methods = field("FeedbackRequest", "method").enum || [];
  if (methods.length) {
    fill($("#fb-method"), methods.map((m) => h("option", { value: m }, m)));
    const d = fieldDefault("FeedbackRequest", "method");
    if (d) $("#fb-method").value = d;
  }
  const ep = field("LoadEstimateRequest", "points");
  if (ep.default !== undefined) $("#est-points").value = String(ep.default);
  if (ep.minimum !== undefined) $("#est-points-hint").textContent = `${ep.minimum}–${ep.maximum}`;
  renderModelNote();
  loadPolicies();
  loadWorkspace();
}

export function showPlan() {
  plan.view.redraw();
}
