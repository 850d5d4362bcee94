// The digitizer reading form of the Run view: shown while a run with a manual digitizer waits
// for the operator to touch the tip and type where it is.
//
// Why it asks before some readings: a reading typed in the wrong unit, or with the stylus
// off the tip, becomes a measurement the report and a fit believe. The form's unit starts as
// the rig file's (GET /health's digitizer_unit), and a reading more than FAR_READING_M from
// what the run expects there (the plan's prediction, a correction's target, or the model's
// tip at a calibration pose) is confirmed before it is sent.

import { authed, clearErrors, confirmDialog, showApiError } from "./forms.js";
import { $, AXES, cmOf, dist, f2, parseNumber, state } from "./state.js";

const FAR_READING_M = 0.03;
const UNITS_M = { m: 1, cm: 0.01, mm: 0.001 };
let hooks = { expectedAt: () => null, sent: () => {} };

/** Show the form while the run waits for a reading, with what it should be near. */
export function renderReading(run, live) {
  const panel = $("#manual-panel");
  const wasHidden = panel.hidden;
  panel.hidden = !(run.awaiting && live);
  if (!(run.awaiting && live)) return;
  const a = run.awaiting;
  const exp = hooks.expectedAt(run, a.step);
  $("#manual-prompt").textContent = `The run waits at step ${a.step + 1}${(run.plan.waypoints || []).length ? ` (waypoint ${a.waypoint + 1})` : ""} `
    + `for a digitizer reading: touch the tip and type it in. ${exp ? `${exp.what === "target" ? "Target" : "Predicted"}: ${cmOf(exp.tip)} cm.` : ""}`;
  if (wasHidden) $("#manual-x").focus();
}

async function submit() {
  const run = state.run;
  if (!run) return;
  const box = $("#manual-panel");
  clearErrors(box);
  const tip = ["#manual-x", "#manual-y", "#manual-z"].map((s) => parseNumber($(s).value));
  const bad = tip.map((v, k) => (Number.isFinite(v) ? null : AXES[k])).filter(Boolean);
  if (bad.length) {
    $("#err-tip").textContent = `${bad.join(", ")}: not a number`;
    for (const a of bad) $(`#manual-${a}`).setAttribute("aria-invalid", "true");
    return;
  }
  const unit = $("#manual-unit").value;
  const body = { tip, unit };
  if (run.awaiting) body.step = run.awaiting.step;
  const exp = run.awaiting ? hooks.expectedAt(run, run.awaiting.step) : null;
  if (exp) {
    const off = dist(tip.map((v) => v * UNITS_M[unit]), exp.tip);
    if (off > FAR_READING_M && !(await confirmDialog("Send a reading far from the prediction?",
      [`The reading (${tip.join(", ")} ${unit}) is ${f2(100 * off)} cm from the ${exp.what === "target" ? "target" : "predicted tip"} `
        + `(${cmOf(exp.tip)} cm).`, "Is the unit right, and the stylus on the tip?"], "Send it"))) {
      $("#err-tip").textContent = "Not sent: check the reading.";
      return;
    }
  }
  try {
    await authed("POST", `/runs/${run.id}/samples`, body);
    for (const s of ["#manual-x", "#manual-y", "#manual-z"]) $(s).value = "";
    run.awaiting = null;
    hooks.sent();
  } catch (err) {
    showApiError(err, $("#err-tip"), box);
  }
}

export function initReading(given) {
  hooks = { ...hooks, ...given };
  $("#manual-submit").addEventListener("click", submit);
  for (const s of ["#manual-x", "#manual-y", "#manual-z"]) {
    $(s).addEventListener("keydown", (e) => { if (e.key === "Enter") submit(); });
  }
  $("#manual-unit").addEventListener("change", () => { $("#manual-unit").dataset.chosen = "1"; });
}

/** Once GET /health has answered: the reading form's unit is the rig's digitizer unit. */
export function readingReady() {
  const unit = state.health.digitizer_unit;
  if (unit && !$("#manual-unit").dataset.chosen) $("#manual-unit").value = unit;
}

