// br2lab's web UI: waypoints -> plan on the workspace -> run with live progress -> report, and
// the loop back: calibration sessions -> a fitted model -> plans and runs on it.
//
// This module only starts the others and routes between the views: #plan, #run/<id>,
// #history[/<id>], #compare/<id>,<id>,…, #calibrate[/<model>]. Each view is a module of its
// own (plan.js, run.js with reading.js, history.js, calibrate.js, queue.js); the top bar with the e-stop is rig.js, the
// shared state and helpers state.js, forms and field errors forms.js (web/README.md).

import { get, takeTokenFromAddress, token } from "./api.js";
import { calibrateReady, initCalibrate, showCalibrate } from "./calibrate.js";
import { askToken, renderTokenStatus } from "./forms.js";
import { initHistory, showHistory } from "./history.js";
import { initPlan, planReady, planView, showPlan } from "./plan.js";
import { initQueue, showQueue } from "./queue.js";
import { initRig } from "./rig.js";
import { readingReady } from "./reading.js";
import { initRun, openRun, runView } from "./run.js";
import { $, $$, LIVE, emit, loadModels, loadService, setModel, showBanner, state } from "./state.js";
import { parseCsv } from "./waypoints.js";

const VIEWS = { plan: "plan", run: "run", history: "history", compare: "history", calibrate: "calibrate", queue: "queue" };

function route() {
  const [name = "plan", arg] = location.hash.replace(/^#\/?/, "").split("/");
  const route_ = VIEWS[name] ? name : "plan";
  const view = VIEWS[route_];
  for (const v of $$(".view")) v.hidden = v.dataset.view !== view;
  for (const a of $$("#tabs a")) a.classList.toggle("active", a.dataset.view === view);
  document.body.dataset.view = view;
  if (view === "run") {
    const id = arg ? Number(arg) : (state.run ? state.run.id : null);
    if (id) openRun(id);
    else latestRun().then((r) => { if (r) location.replace(`#run/${r}`); });
  } else if (view === "history") {
    showHistory(arg, route_ === "compare");
  } else if (view === "calibrate") {
    showCalibrate(arg);
  } else if (view === "queue") {
    showQueue();
  } else {
    showPlan();
  }
}

async function latestRun() {
  const ex = state.rig && state.rig.executor;
  if (ex && ex.run_id && LIVE.has(ex.state)) return ex.run_id;
  try {
    const runs = await get("/runs?limit=1");
    return runs.length ? runs[0].id : null;
  } catch {
    return null;
  }
}

async function main() {
  takeTokenFromAddress();
  initRig();                           // the e-stop first: it works before anything else loads
  renderTokenStatus();
  $("#token-button").addEventListener("click", () => askToken());
  document.addEventListener("keydown", (e) => {
    if (e.key !== "Escape") return;
    const open = $$("dialog[open]");
    if (open.length) { e.preventDefault(); open[open.length - 1].close("cancel"); }
  });
  initPlan();
  initRun();
  initHistory();
  initCalibrate();
  initQueue();
  let resizing = null;       // the SVG charts are drawn to their width: again after a resize
  window.addEventListener("resize", () => { clearTimeout(resizing); resizing = setTimeout(() => emit("resize"), 150); });
  window.br2lab = { state, planView, runView, parseCsv };
  if (!token.get()) askToken("Paste the token that the server printed, to start runs and clear faults (the E-STOP needs none).");
  for (;;) {                // the views need the service's limits; the e-stop does not wait
    try {
      const h = await loadService();
      $("#svc-version").textContent = `${h.version} · model ${h.model} ${h.model_hash}`;
      break;
    } catch (err) {
      showBanner(`The service does not answer (${err.message}); trying again. The E-STOP still sends.`, "bad");
      await new Promise((resolve) => { setTimeout(resolve, 2000); });
    }
  }
  if (!$("#banner").hidden && $("#banner").textContent.startsWith("The service does not answer")) $("#banner").hidden = true;
  await loadModels();
  if (state.model && !state.models.some((m) => m.name === state.model)) setModel(null);
  planReady();
  readingReady();
  calibrateReady();
  window.addEventListener("hashchange", route);
  route();
  document.body.dataset.ready = "1";
}

main();
