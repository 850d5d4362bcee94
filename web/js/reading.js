// The digitizer reading form of the Run view: shown while a run with a manual digitizer waits
// for the operator to touch the tip and type where it is.
//
// Why it asks before some readings: a reading typed in the wrong unit, or with the stylus
// off the tip, becomes a measurement the report and a fit believe. The form's unit starts as
// the rig file's (GET /health's digitizer_unit); the service refuses a reading far from the
// tip its model predicts at the step's pressures, or at the base (a 422 of type
// implausible_reading saying how far), and the form shows why and asks before sending it again
// confirmed. The reading names the step it is of: a reading sent twice is refused, not
// averaged into the next step's.

import { ApiError } from "./api.js";
import { authed, clearErrors, confirmDialog, showApiError } from "./forms.js";
import { $, AXES, cmOf, parseNumber, state } from "./state.js";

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
  if (!run.awaiting) return;
  const body = { tip, unit, step: run.awaiting.step };
  try {
    try {
      await authed("POST", `/runs/${run.id}/samples`, body);
    } catch (err) {
      const refusal = err instanceof ApiError && err.status === 422 && Array.isArray(err.detail)
        && err.detail.find((d) => d.type === "implausible_reading");
      if (!refusal) throw err;
      if (!(await confirmDialog("Send a reading far from the prediction?",
        [`The reading (${tip.join(", ")} ${unit}) ${refusal.msg}`, "Is the unit right, and the stylus on the tip?"], "Send it"))) {
        $("#err-tip").textContent = "Not sent: check the reading.";
        return;
      }
      await authed("POST", `/runs/${run.id}/samples`, { ...body, confirm: true });
    }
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

