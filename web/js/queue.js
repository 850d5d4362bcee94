// The Queue view (#queue): a session of runs, calibrations, load estimates and prompts for the
// operator, started one after the other by the service (POST /queue, /queue/start, ...), so a
// lab's Table II at five loads is one queued session with a prompt between the loads.
//
// Why it polls on every view: a prompt stops the session until someone answers it, so the
// Queue tab says "waiting" wherever the operator is looking.

import { ApiError, get } from "./api.js";
import { fill, h, table } from "./dom.js";
import { authed, clearErrors, showApiError, showFieldError } from "./forms.js";
import { $, $$, on, parseNumber, when } from "./state.js";

const POLL_MS = 1500;
const q = { status: null, busy: false };
const KIND = { run: "run", calibration: "calibration", load_estimate: "load estimate", prompt: "prompt" };
const badge = (s) => h("span", { className: `badge state-${s}` }, s);
const muted = (text) => h("p", { className: "muted" }, text);

function what(item) {
  const r = item.request || {};
  if (item.kind === "prompt") return r.text;
  if (item.kind === "run") {
    const n = r.plan ? (r.plan.waypoints || []).length : (r.waypoints || []).length;
    const load = r.plan ? r.plan.load_g : r.load_g;
    return `${n} waypoint${n === 1 ? "" : "s"} at ${load} g`;
  }
  const points = r.points ? `${r.points} points` : "the service's points";
  return item.kind === "calibration" ? `${points} at ${r.load_g} g` : points;
}

const runLink = (item) => (item.run_id ? h("a", { href: `#run/${item.run_id}` }, `run ${item.run_id}`) : "–");
const metaText = (item) => Object.entries(item.meta || {}).map(([k, v]) => `${k}=${v}`).join(", ");

export async function loadQueue() {
  try {
    q.status = await get("/queue");
    render();
  } catch (err) {
    fill($("#queue-error"), err.message);
  }
}

function render() {
  const s = q.status;
  const waiting = s.state === "waiting";
  const tab = $("#tab-queue-link");
  tab.classList.toggle("waiting", waiting);
  tab.textContent = waiting ? "Queue (waiting)" : "Queue";
  fill($("#queue-state"), badge(s.state), s.reason ? ` ${s.reason}` : "");
  fill($("#queue-error"));
  $("#queue-start").disabled = q.busy || s.state !== "stopped" || !s.pending.length;
  $("#queue-stop").disabled = q.busy || s.state === "stopped";
  $("#queue-abort").disabled = q.busy || !(s.current && s.current.run_id);
  $("#queue-prompt").hidden = !(s.current && s.current.state === "waiting");
  if (!$("#queue-prompt").hidden) fill($("#queue-prompt-text"), s.current.request.text);
  fill($("#queue-current"), s.current
    ? table({ className: "data", id: "queue-current-table" }, ["item", "kind", "label", "what", "state", "run"],
      [h("tr", {}, h("td", { className: "num" }, s.current.id), h("td", {}, KIND[s.current.kind]),
        h("td", {}, s.current.label), h("td", {}, what(s.current)), h("td", {}, badge(s.current.state)),
        h("td", {}, runLink(s.current)))])
    : muted("Nothing under way."));
  const last = s.pending.length - 1;
  const move = (item, to, text, title) => h("button", {
    className: "small", disabled: to < 0 || to > last, title, dataset: { action: "move", item: item.id, to } }, text);
  fill($("#queue-pending"), s.pending.length
    ? table({ className: "data", id: "queue-pending-table" }, ["item", "kind", "label", "what", "meta", ""],
      s.pending.map((item, i) => h("tr", { dataset: { item: item.id } },
        h("td", { className: "num" }, item.id), h("td", {}, KIND[item.kind]), h("td", {}, item.label),
        h("td", {}, what(item)), h("td", { className: "small" }, metaText(item)),
        h("td", {}, move(item, i - 1, "↑", "earlier"), " ", move(item, i + 1, "↓", "later"), " ",
          h("button", { className: "small", title: "remove it", dataset: { action: "remove", item: item.id } }, "Remove")))))
    : muted("Nothing pending."));
  fill($("#queue-history"), s.history.length
    ? table({ className: "data", id: "queue-history-table" }, ["item", "kind", "label", "what", "outcome", "run", "ended", "reason"],
      s.history.map((item) => h("tr", { dataset: { item: item.id } },
        h("td", { className: "num" }, item.id), h("td", {}, KIND[item.kind]), h("td", {}, item.label),
        h("td", {}, what(item)), h("td", {}, badge(item.state)), h("td", {}, runLink(item)),
        h("td", {}, when(item.ended_at)), h("td", { className: "reason-cell", title: item.reason }, item.reason || "–"))))
    : muted("Nothing has ended yet."));
}

async function act(method, path, body) {
  q.busy = true;
  try {
    await authed(method, path, body);
  } catch (err) {
    fill($("#queue-error"), err instanceof ApiError ? err.message : String(err));
  } finally {
    q.busy = false;
    await loadQueue();
  }
}

function showKindFields() {
  const kind = $("#queue-kind").value;
  for (const el of $$("[data-kinds]", $("#queue-add"))) el.hidden = !el.dataset.kinds.split(" ").includes(kind);
}

async function addItem() {
  const box = $("#queue-add");
  clearErrors(box);
  $("#queue-add-status").textContent = "";
  const kind = $("#queue-kind").value;
  const body = { kind, label: $("#queue-label").value };
  if (kind === "prompt") {
    body.text = $("#queue-text").value.trim();
  } else {
    const request = { label: body.label };
    const points = $("#queue-points").value.trim();
    if (points) request.points = Number(points);
    if (kind === "calibration") {
      request.load_g = parseNumber($("#queue-load").value);
      if (!Number.isFinite(request.load_g)) {
        showFieldError("calibration.request.load_g", "must be a number of grams", box);
        return;
      }
    }
    body.request = request;
  }
  try {
    const item = await authed("POST", "/queue", body);
    $("#queue-add-status").textContent = `Added as item ${item.id}.`;
    if (kind === "prompt") $("#queue-text").value = "";
  } catch (err) {
    showApiError(err, $("#queue-add-error"), box);
  }
  await loadQueue();
}

export function initQueue() {
  $("#queue-kind").addEventListener("change", showKindFields);
  showKindFields();
  $("#queue-add-button").addEventListener("click", addItem);
  $("#queue-start").addEventListener("click", () => act("POST", "/queue/start", { ignore_failures: $("#queue-ignore").checked }));
  $("#queue-stop").addEventListener("click", () => act("POST", "/queue/stop", { abort: false }));
  $("#queue-abort").addEventListener("click", () => act("POST", "/queue/stop", { abort: true }));
  $("#queue-continue").addEventListener("click", () => act("POST", "/queue/continue"));
  $("#view-queue").addEventListener("click", (e) => {
    const button = e.target.closest("button[data-action]");
    if (!button) return;
    const id = button.dataset.item;
    if (button.dataset.action === "remove") act("DELETE", `/queue/items/${id}`);
    else act("POST", `/queue/items/${id}/move`, { position: Number(button.dataset.to) });
  });
  on("queue-changed", loadQueue);
  loadQueue();
  setInterval(loadQueue, POLL_MS);
}

export const showQueue = () => loadQueue();
