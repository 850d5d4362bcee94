// What every view shares: the one state object, the service's limits and defaults, DOM and
// formatting helpers, and a small event bus so the views can tell each other things without
// importing each other (plan.js <-> run.js <-> history.js would be a cycle).
//
// Why the limits and defaults come from the service: the rig file may lower a pressure limit,
// and a request's defaults (tolerance, feedback, calibration points) live in the service's own
// request models. GET /health says the limits, the load range, the rig's settle time and the
// digitizer's unit; /openapi.json (the same request models) says the defaults and bounds of
// each request field; GET /arm says the arm: its segments, its channels in order (each with
// its kind, segment and limit), its exclusive groups. Nothing here is a number about the arm
// or the rig, and no channel's name: every view draws the channels GET /arm lists.

import { get } from "./api.js";

export const $ = (sel, root = document) => root.querySelector(sel);
export const $$ = (sel, root = document) => [...root.querySelectorAll(sel)];

/** Run states that hold the rig (GET /runs, the event stream). */
export const LIVE = new Set(["pending", "running", "paused", "suspended", "aborting"]);
export const AXES = ["x", "y", "z"];

export const state = {
  health: null,            // GET /health
  api: null,               // /openapi.json's component schemas
  rig: null,               // the last GET /rig
  limits: null,            // kPa per channel (the rig file's, from GET /health)
  arm: null,               // GET /arm: {name, segments, channels: [{name, kind, segment, limit_kpa}], exclusive}
  model: sessionStorage.getItem("br2lab.model") || null,   // chosen model name; null: the service's
  models: [],              // GET /models
  run: null,               // the run in the Run view (run.js)
  ws: null,                // the workspace the Plan view drew last (GET /workspace)
};

// -- the service's limits and defaults ------------------------------------------------------

/** GET /health, /arm and /openapi.json, at start (again until the service answers). */
export async function loadService() {
  const [health, arm, api] = await Promise.all([get("/health"), get("/arm"), get("/openapi.json").catch(() => null)]);
  state.health = health;
  state.arm = arm;
  state.limits = health.limits_kpa;
  state.api = api && api.components ? api.components.schemas : {};
  return health;
}

/** A request field's JSON schema (FastAPI's: a nullable field is anyOf [schema, null]). */
export function field(schema, name) {
  const props = ((state.api || {})[schema] || {}).properties || {};
  const f = props[name] || {};
  const inner = (f.anyOf || []).find((s) => s.type && s.type !== "null") || {};
  return { ...inner, ...f };
}

/** A request field's default as the service declares it (undefined if it declares none). */
export const fieldDefault = (schema, name) => field(schema, name).default;

export function setModel(name) {
  state.model = name || null;
  if (state.model) sessionStorage.setItem("br2lab.model", state.model);
  else sessionStorage.removeItem("br2lab.model");
  emit("model", state.model);
}

/** The model a plan, run or workspace uses: the chosen one, else the service's in use. */
export function modelName() {
  return state.model || (state.health ? state.health.model : "");
}

/** The name of the model with this hash (GET /models), or "" if unknown. */
export function modelOfHash(hash) {
  const m = state.models.find((x) => x.hash === hash);
  return m ? m.name : "";
}

// -- the event bus ---------------------------------------------------------------------------
// rig (GET /rig polled), model (the chosen model changed), models (GET /models reloaded),
// use-plan-input ({waypoints_cm?, load_g?}: put these in the Plan view), runs (a run started).

const listeners = new Map();
export function on(name, fn) {
  if (!listeners.has(name)) listeners.set(name, []);
  listeners.get(name).push(fn);
}
export function emit(name, data) {
  for (const fn of listeners.get(name) || []) fn(data);
}

// -- formatting (one way each: cm and kPa as the UI shows them) ------------------------------

const missing = (v) => v === null || v === undefined || Number.isNaN(v);
/** A number to `d` decimals, "–" when there is none. */
export const fmt = (v, d = 2) => (missing(v) ? "–" : Number(v).toFixed(d));
export const f1 = (v) => fmt(v, 1);
export const f2 = (v) => fmt(v, 2);
/** metres -> "x, y, z" in cm. */
export const cmOf = (p) => (p ? p.map((v) => (100 * v).toFixed(2)).join(", ") : "–");
/** already-cm values -> "x, y, z". */
export const cmList = (p) => (p ? p.map((v) => Number(v).toFixed(2)).join(", ") : "–");
// -- the arm's channels (GET /arm): one way to name, colour and read them ----------------------

/** The arm's channel names, in its order ([] until GET /arm has answered): the rig's. */
export const channels = () => (state.arm ? state.arm.channels.map((c) => c.name) : []);
/** The channels a plan's step or waypoint names (its pressures_kpa's, in its arm's order: a
 *  plan on another arm's model names that arm's), else the arm's. */
export const channelsOf = (o) => (o && o.pressures_kpa ? Object.keys(o.pressures_kpa) : channels());

const arms = new Map();
/** GET /arm of a model (what its plans name and its drawing is): the service's arm for the
 *  model in use, else GET /arm?model=, cached by name. */
export function armOf(model) {
  if (!model || (state.health && model === state.health.model)) return Promise.resolve(state.arm);
  if (!arms.has(model)) arms.set(model, get(`/arm?model=${encodeURIComponent(model)}`).catch((err) => { arms.delete(model); throw err; }));
  return arms.get(model);
}

const PALETTE = ["#9f1239", "#2563eb", "#ea820c", "#047857", "#7c3aed", "#0e7490", "#a16207", "#be185d"];
/** A channel's colour: by its place among `names` (the arm's; the BR²'s bend, rot1, rot2 keep theirs). */
export const channelColour = (name, names = channels()) => PALETTE[Math.max(0, names.indexOf(name)) % PALETTE.length];

/** A channel's limit, kPa: the rig's (GET /health, GET /rig's bridge), else the arm's. */
export function limitOf(name) {
  if (state.limits && state.limits[name] !== undefined) return state.limits[name];
  const c = state.arm && state.arm.channels.find((x) => x.name === name);
  return c ? c.limit_kpa : undefined;
}

/** The arm's exclusive groups in words ("rot1 and rot2 never together; ..."), "" if none. */
export const exclusiveText = () => ((state.arm && state.arm.exclusive) || [])
  .map((g) => `${g.join(" and ")} never together`).join("; ");

/** {channel: kPa} of a plan step, waypoint, setpoint or report row: its pressures_kpa, else
 *  its <channel>_kpa fields, else the object itself ({channel: kPa} already). */
export function pressuresOf(o, names = channels()) {
  if (!o) return {};
  if (o.pressures_kpa) return o.pressures_kpa;
  const out = {};
  for (const c of names) {
    const v = o[`${c}_kpa`] !== undefined ? o[`${c}_kpa`] : o[c];
    if (v !== undefined) out[c] = v;
  }
  return out;
}

/** Channel names as a column head: "a / b / c (kPa)"; `names`: the arm's, or a report's. */
export const kpaHead = (names = channels()) => `${names.join(" / ")} (kPa)`;
/** Pressures in the order of `names` (the row's own, else the arm's) -> "a / b / c" ("–" for
 *  a channel not given). */
export function kpaOf(o, d = 1, names = channelsOf(o)) {
  const p = pressuresOf(o, names);
  return names.map((c) => fmt(p[c], d)).join(" / ");
}
/** A mean with its sd, the sd only where there is one (n >= 2). */
export const meanSd = (mean, sd, d = 2) => (missing(sd) ? fmt(mean, d) : `${fmt(mean, d)} ± ${fmt(sd, d)}`);
export const when = (t) => (t ? new Date(t * 1000).toLocaleString() : "–");
/** Seconds -> "1 min 05 s" / "12.3 s". */
export function duration(s) {
  if (missing(s) || !Number.isFinite(s)) return "–";
  if (s < 60) return `${s.toFixed(s < 10 ? 1 : 0)} s`;
  const m = Math.floor(s / 60);
  return `${m} min ${String(Math.round(s - 60 * m)).padStart(2, "0")} s`;
}
export const plural = (k, word) => `${k} ${word}${k === 1 ? "" : "s"}`;
export const dist = (a, b) => Math.hypot(a[0] - b[0], a[1] - b[1], a[2] - b[2]);

/** A number typed by a person: "12.5", " -3 ", "1,5" (a decimal comma); NaN if not a number. */
export function parseNumber(text) {
  const s = String(text ?? "").trim().replace(/^\+/, "").replace(",", ".");
  if (!/^-?(\d+\.?\d*|\.\d+)(e[-+]?\d+)?$/i.test(s)) return NaN;
  return Number(s);
}

export function showBanner(text, kind = "info", ms = 0) {
  const b = $("#banner");
  b.textContent = text;
  b.className = kind;
  b.hidden = false;
  clearTimeout(showBanner.timer);
  if (ms) showBanner.timer = setTimeout(() => { b.hidden = true; }, ms);
}

/** Reload GET /models (the Calibrate view and the model note in the Plan view read it). */
export async function loadModels() {
  try {
    state.models = await get("/models");
  } catch {
    state.models = [];
  }
  emit("models", state.models);
  return state.models;
}

const backbones = new Map();
/** The arm's centreline (GET /backbone, metres, base first) at a setpoint ({channel: kPa} or
 *  a step), each channel as its <channel>_kpa query field; cached by query. */
export async function backbone(kpa, loadG, model) {
  const down = (v) => String(Math.max(0, Math.floor(1000 * (Number(v) || 0)) / 1000));  // never past a limit
  const p = pressuresOf(kpa, channelsOf(kpa));
  const q = new URLSearchParams(Object.keys(p).map((c) => [`${c}_kpa`, down(p[c])]));
  q.set("load_g", down(loadG));
  if (model && state.health && model !== state.health.model) q.set("model", model);
  const key = q.toString();
  if (!backbones.has(key)) {
    if (backbones.size > 200) backbones.clear();
    backbones.set(key, get(`/backbone?${key}`).catch((err) => { backbones.delete(key); throw err; }));
  }
  return backbones.get(key);
}
