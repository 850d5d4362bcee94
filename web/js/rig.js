// The rig, on every view: the top bar's state chips, the E-STOP, clearing a fault, and the
// pressure gauges.
//
// Why here and not in a view: the e-stop and the rig's state must be the same whatever view
// is open, and the gauges must show what the bridge reports (GET /rig's applied and measured
// pressures), not the last setpoint a view happened to see: after a run ends or an e-stop
// vents, they fall to the vented pressures. GET /rig is polled once a second and announced
// on the bus ("rig") for the views.

import { get, request } from "./api.js";
import { authed, confirmDialog } from "./forms.js";
import { fill, h } from "./dom.js";
import { $, LIVE, channelColour, channels, emit, exclusiveText, f1, kpaOf, limitOf, showBanner, state } from "./state.js";

const RIG_POLL_MS = 1000;

function chip(el, text, kind, title = "") {
  el.textContent = text;
  el.className = `chip ${kind || ""}`;
  el.title = title;
}

function renderRig(rig, error) {
  state.rig = rig;
  const conn = $("#rig-conn");
  if (error) {
    chip(conn, "service unreachable", "bad", error.message);
    document.title = "unreachable · br2lab";
    for (const id of ["#rig-state", "#rig-armed", "#rig-vented", "#rig-exec"]) chip($(id), "?", "");
    $("#rig-kpa").textContent = "";
    emit("rig", null);
    return;
  }
  if (!rig.connected) {
    chip(conn, `rig ${rig.rig}: disconnected`, "bad", rig.error || "");
  } else {
    chip(conn, `rig ${rig.rig}${rig.digitizer ? ` · digitizer ${rig.digitizer.kind}` : ""}`, "ok");
  }
  const ex = rig.executor || {};
  const faulted = rig.state === "FAULT" || ex.state === "faulted";
  chip($("#rig-state"), faulted ? "FAULT" : (rig.state || "?"),
    faulted ? "bad blink" : { ARMED: "warn", SAFE: "ok" }[rig.state] || "",
    (rig.faults || []).map((f) => `${f.code}: ${f.message}`).join("\n"));
  $("#rig-state").dataset.state = faulted ? "FAULT" : (rig.state || "");
  if (rig.connected) {
    chip($("#rig-armed"), rig.armed ? "armed" : "disarmed", rig.armed ? "warn" : "");
    chip($("#rig-vented"), rig.vented ? "vented" : "pressurised", rig.vented ? "ok" : "warn");
  } else {
    chip($("#rig-armed"), "armed?", "");
    chip($("#rig-vented"), "vented?", "");
  }
  const live = ex.run_id && ex.state !== "idle";
  const stepText = ex.step !== null && ex.step !== undefined ? ` · step ${ex.step + 1}` : "";
  chip($("#rig-exec"), ex.state ? (live ? `${ex.state} · run ${ex.run_id}${stepText}` : ex.state) : "no executor",
    ex.state === "faulted" ? "bad" : LIVE.has(ex.state) ? "warn" : "");
  const a = rig.applied_kpa;
  $("#rig-kpa").textContent = a ? `${kpaOf(a).replaceAll(" / ", " · ")} kPa` : "";
  $("#clear-fault").hidden = !faulted;
  renderWaiting(live ? ex.awaiting_sample : null, ex.run_id);
  document.title = `${faulted ? "FAULT · " : LIVE.has(ex.state) ? `${ex.state} · ` : ""}br2lab`;
  if (rig.bridge && rig.bridge.limits_kpa) state.limits = rig.bridge.limits_kpa;
  emit("rig", rig);
}

/** On every view, and after the page is reopened: a run that waits for a typed reading (a
 *  manual digitizer) says so, with a link to its Run view, where the form is (issue 22: it
 *  was invisible, the page landing on Plan with "running · step 6"). */
function renderWaiting(awaiting, runId) {
  const banner = $("#reading-banner");
  banner.hidden = !awaiting;
  if (!awaiting) return;
  const here = location.hash === `#run/${runId}`;
  fill(banner, `Run ${runId} waits for a digitizer reading at step ${awaiting.step + 1}`,
    here ? ": type it in below." : [": ", h("a", { href: `#run/${runId}`, id: "reading-banner-link" }, "type it in its Run view"), "."]);
  banner.dataset.run = String(runId);
  banner.dataset.step = String(awaiting.step);
}

let polling = false;
export async function pollRig() {
  if (polling) return;
  polling = true;
  try {
    renderRig(await get("/rig"));
  } catch (err) {
    renderRig(null, err);
  } finally {
    polling = false;
  }
}

async function estop() {
  // No token: the service vents for anyone, so this works in every tab, token or not.
  const button = $("#estop");
  button.classList.add("pressed");
  // Said at once, before the reply (issue 22: the banner came 1.99 s after the click, behind
  // the view's other requests): the operator sees the click was taken; the reply then says
  // whether the rig confirmed venting.
  showBanner("E-STOP sent: venting every channel…", "bad");
  try {
    const out = await request("POST", "/estop", { body: { reason: "e-stop from the web UI" } });
    showBanner(out.vented ? "E-STOP: every channel vented, fault latched. Clear the fault (top bar) once the arm is safe."
      : `E-STOP latched, but the rig did not confirm venting (${out.error || "not connected"}). `
        + "The bridge vents on its own about 1 s after it stops hearing from the host.", "bad");
  } catch (err) {
    showBanner(`E-STOP FAILED: ${err.message}. Stop the arm at the rig itself; the bridge vents on its own `
      + "about 1 s after it stops hearing from the host.", "bad");
  } finally {
    button.classList.remove("pressed");
    pollRig();
  }
}

async function clearFault() {
  // Release only the latch the dialog shows: one latched while it is open (the rig bar keeps
  // polling) was never seen by the operator, and the service refuses it with a 409.
  const latch = state.rig ? state.rig.latch : null;
  const faults = ((state.rig && state.rig.faults) || []).map((f) => `${f.code}: ${f.message}`).join("; ");
  const ok = await confirmDialog("Clear the fault?",
    `The rig stays vented and disarmed; a new run can then start. Clear it only once the arm is `
    + `safe and the cause is understood.${faults ? ` Faults: ${faults}.` : ""}`, "Clear fault");
  if (!ok) return;
  try {
    renderRig(await authed("POST", "/rig/clear", { latch: latch === undefined ? null : latch }));
    showBanner("Fault cleared. The rig is vented and disarmed.", "info", 5000);
  } catch (err) {
    showBanner(`Could not clear the fault: ${err.message}`, "bad");
    pollRig();
  }
}

/**
 * The gauges: per channel of the arm (GET /arm), what the bridge applies now (the bar, full at
 * the channel's limit) and what the regulator measures (the tick), from GET /rig; `setpoint`
 * ({channel: kPa}) is what a live run last asked for, shown beside them while it holds the rig.
 */
export function renderGauges(host, setpoint = null) {
  const rig = state.rig;
  const applied = rig && rig.connected ? rig.applied_kpa : null;
  const measured = rig && rig.connected ? rig.measured_kpa : null;
  const exclusive = exclusiveText();
  const gauges = channels().map((c) => {
    const v = applied && Number.isFinite(applied[c]) ? applied[c] : null;
    const m = measured && Number.isFinite(measured[c]) ? measured[c] : null;
    const lim = limitOf(c);
    const pct = (x) => (lim ? Math.min(100, Math.max(0, (100 * x) / lim)) : 0);
    return h("div", { className: "gauge", dataset: { channel: c, kpa: v === null ? "" : f1(v), limit: f1(lim) } },
      h("span", { className: "name", title: `limit ${f1(lim)} kPa` }, c),
      h("span", { className: "bar" }, h("i", { style: { background: channelColour(c), width: `${v === null ? 0 : pct(v)}%` } }),
        m === null ? null : h("b", { className: "measured", style: { left: `${pct(m)}%` }, title: `measured ${f1(m)} kPa` })),
      h("span", { className: "mono val" }, v === null ? "–" : `${f1(v)} kPa`,
        m === null ? null : [" ", h("span", { className: "muted" }, `(${f1(m)})`)],
        setpoint ? [" ", h("span", { className: "muted", title: "the run's last setpoint" }, `→ ${f1(setpoint[c])}`)] : null));
  });
  fill(host, gauges, h("p", { className: "muted small" }, `${rig && rig.connected ? (rig.vented ? "Vented: " : "") : "Rig not connected. "}`
    + `what the bridge applies now, in brackets and as a tick what the regulators measure${setpoint ? ", after the arrow the run's setpoint" : ""} `
    + `(limits ${channels().map((c) => f1(limitOf(c))).join(" / ")} kPa)${exclusive ? `. Exclusive: ${exclusive}.` : ""}`));
}

export function initRig() {
  $("#estop").addEventListener("click", estop);
  $("#clear-fault").addEventListener("click", clearFault);
  pollRig();
  setInterval(pollRig, RIG_POLL_MS);
}
