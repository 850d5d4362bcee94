// The waypoint table of the Plan view: typed, reordered, deleted, pasted as CSV, picked on
// the workspace; read back in metres with every bad cell marked.
//
// Why apart from plan.js: the table is the Plan view's input; planning, its outputs and
// starting runs are another concern. Rows are numbered from 1 (as the paper and the reports
// number waypoints); the API's indices (loc "waypoints.2.1") are from 0, and each input is
// named by its API path so a 422 lands on it.

import { openDialog, showFieldError } from "./forms.js";
import { h } from "./dom.js";
import { $, AXES, parseNumber } from "./state.js";

export const waypoints = [];      // [{x, y, z}] as typed (strings, cm)
let hooks = { changed: () => {}, rendered: () => {}, enter: () => {} };

export function renderWaypointTable() {
  const body = $("#wp-body");
  body.replaceChildren();
  waypoints.forEach((w, i) => {
    const n = i + 1;
    const button = (act, title, label, text, disabled = false) => h("button", { disabled, title, dataset: { act }, attrs: { "aria-label": label } }, text);
    const tr = h("tr", { dataset: { row: i } }, h("td", { className: "idx" }, n),
      AXES.map((a, k) => h("td", {}, h("input", { type: "text", inputMode: "decimal", size: 6, name: `waypoints.${i}.${k}`, value: w[a],
        dataset: { k }, attrs: { "aria-label": `waypoint ${n} ${a} (cm)` } }))),
      h("td", { className: "wp-plan", dataset: { planCell: i } }),
      h("td", { className: "row-actions" }, button("up", "move up", `move waypoint ${n} up`, "↑", i === 0),
        button("down", "move down", `move waypoint ${n} down`, "↓", i === waypoints.length - 1),
        button("del", "delete", `delete waypoint ${n}`, "✕")));
    const err = h("tr", { className: "wp-err" }, h("td"), h("td", { colSpan: 5 },
      h("div", { className: "field-error", dataset: { field: `waypoints.${i}`, labels: "x,y,z" } })));
    body.append(tr, err);
  });
  if (!waypoints.length) {
    body.append(h("tr", {}, h("td", { colSpan: 6, className: "muted" }, "No waypoints: add one, paste CSV or pick on the workspace.")));
  }
  hooks.rendered();
}

/** Replace the table with these points (cm). */
export function setWaypoints(list) {
  waypoints.splice(0, waypoints.length, ...list.map((p) => ({ x: String(p[0]), y: String(p[1]), z: String(p[2]) })));
  renderWaypointTable();
  hooks.changed();
}

/** Append a point given in metres (a pick on the workspace). */
export function addWaypointM(tip) {
  waypoints.push({ x: (100 * tip[0]).toFixed(2), y: (100 * tip[1]).toFixed(2), z: (100 * tip[2]).toFixed(2) });
  renderWaypointTable();
  hooks.changed();
  return waypoints.length;
}

/** The typed values as numbers (cm), NaN where not a number: what the plan is keyed on. */
export const typedCm = () => waypoints.map((p) => AXES.map((a) => parseNumber(p[a])));

/** The waypoints in metres, or null after showing what is wrong next to each field. */
export function waypointsM(scope) {
  let ok = true;
  const out = waypoints.map((w, i) => AXES.map((a, k) => {
    const v = parseNumber(w[a]);
    if (!Number.isFinite(v)) {
      showFieldError(`waypoints.${i}.${k}`, w[a].trim() === "" ? "is empty" : `"${w[a]}" is not a number (cm)`, scope);
      ok = false;
    }
    return v / 100;
  }));
  if (!waypoints.length) {
    showFieldError("waypoints", "add at least one waypoint", scope);
    ok = false;
  }
  return ok ? out : null;
}

/** Waypoints from pasted text; {points, errors}. A first line that is not numbers is a header. */
export function parseCsv(text) {
  const points = [], errors = [];
  text.split(/\r?\n/).forEach((line, n) => {
    const s = line.trim();
    if (!s || s.startsWith("#")) return;
    const cells = s.split(/\s*[,;\t]\s*|\s+/).filter((c) => c !== "");
    const nums = cells.map((c) => parseNumber(c.replace(",", ".")));
    if (nums.some((v) => !Number.isFinite(v))) {
      if (points.length === 0 && errors.length === 0 && nums.every((v) => !Number.isFinite(v))) return; // header
      errors.push(`line ${n + 1}: "${s}" is not three numbers`);
      return;
    }
    if (nums.length !== 3) {
      errors.push(`line ${n + 1}: expected 3 numbers (x, y, z in cm), got ${nums.length}`);
      return;
    }
    points.push(nums);
  });
  if (!points.length && !errors.length) errors.push("no waypoints in the text");
  return { points, errors };
}

export function initWaypoints(given) {
  hooks = { ...hooks, ...given };
  const body = $("#wp-body");
  body.addEventListener("input", (e) => {
    const input = e.target.closest("input[data-k]");
    if (!input) return;
    const row = Number(input.closest("tr").dataset.row);
    waypoints[row][AXES[Number(input.dataset.k)]] = input.value;
    input.removeAttribute("aria-invalid");
    hooks.changed();
  });
  body.addEventListener("keydown", (e) => {
    const input = e.target.closest("input[data-k]");
    if (!input || e.key !== "Enter") return;
    const row = Number(input.closest("tr").dataset.row);
    if (row === waypoints.length - 1 && input.dataset.k === "2") {
      waypoints.push({ x: "", y: "", z: "" });
      renderWaypointTable();
      $(`#wp-body tr[data-row="${row + 1}"] input[data-k="0"]`).focus();
    } else {
      hooks.enter();
    }
  });
  body.addEventListener("click", (e) => {
    const b = e.target.closest("button[data-act]");
    if (!b) return;
    const row = Number(b.closest("tr").dataset.row);
    const w = waypoints;
    if (b.dataset.act === "del") w.splice(row, 1);
    if (b.dataset.act === "up" && row > 0) [w[row - 1], w[row]] = [w[row], w[row - 1]];
    if (b.dataset.act === "down" && row < w.length - 1) [w[row + 1], w[row]] = [w[row], w[row + 1]];
    renderWaypointTable();
    hooks.changed();
  });
  $("#wp-add").addEventListener("click", () => {
    waypoints.push({ x: "", y: "", z: "" });
    renderWaypointTable();
    hooks.changed();
    $(`#wp-body tr[data-row="${waypoints.length - 1}"] input[data-k="0"]`).focus();
  });
  $("#wp-clear").addEventListener("click", () => setWaypoints([]));
  $("#wp-paste").addEventListener("click", () => {
    $("#paste-error").textContent = "";
    openDialog($("#paste-dialog"), "#paste-text");
  });
  $("#paste-dialog form").addEventListener("submit", (e) => {
    const how = e.submitter ? e.submitter.value : "cancel";
    if (how === "cancel") return;
    const { points, errors } = parseCsv($("#paste-text").value);
    if (errors.length) {
      e.preventDefault();
      $("#paste-error").textContent = errors.join("; ");
      return;
    }
    const current = how === "append" ? waypoints.map((w) => [w.x, w.y, w.z]) : [];
    setWaypoints([...current, ...points]);
    $("#paste-text").value = "";
  });
}
