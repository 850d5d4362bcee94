// What every view shares: the one state object, the service's limits and defaults, DOM and
// formatting helpers, and a small event bus so the views can tell each other things without
// importing each other (plan.js <-> run.js <-> history.js would be a cycle).
//
// Why the limits and defaults come from the service: the rig file may lower a pressure limit,
// and a request's defaults (tolerance, feedback, calibration points) live in the service's own
// request models. GET /health says the limits, the load range, the rig's settle time and the
// digitizer's unit; /openapi.json (the same request models) says the defaults and bounds of
// each request field. Nothing here is a number about the arm or the rig.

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
  limits: null,            // kPa per actuator (the rig file's, from GET /health)
  model: sessionStorage.getItem("br2lab.model") || null,   // chosen model name; null: the service's
  models: [],              // GET /models
  run: null,               // the run in the Run view (run.js)
  ws: null,                // the workspace the Plan view drew last (GET /workspace)
};

// -- the service's limits and defaults ------------------------------------------------------

/** GET /health and /openapi.json, at start (again until the service answers). */
export async function loadService() {
  const [health, api] = await Promise.all([get("/health"), get("/openapi.json").catch(() => null)]);
  state.health = health;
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
/** {bend, rot1, rot2} or an object with *_kpa keys -> "b / r1 / r2". */
export function kpaOf(o, d = 1) {
  const v = (k) => (o[k] !== undefined ? o[k] : o[`${k}_kpa`]);
  return `${fmt(v("bend"), d)} / ${fmt(v("rot1"), d)} / ${fmt(v("rot2"), d)}`;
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
/** The arm's centreline (GET /backbone, metres, base first) at a setpoint; cached by query. */
export async function backbone(kpa, loadG, model) {
  const down = (v) => String(Math.max(0, Math.floor(1000 * (Number(v) || 0)) / 1000));  // never past a limit
  const q = new URLSearchParams({ bend_kpa: down(kpa.bend), rot1_kpa: down(kpa.rot1), rot2_kpa: down(kpa.rot2),
    load_g: down(loadG) });
  if (model && state.health && model !== state.health.model) q.set("model", model);
  const key = q.toString();
  if (!backbones.has(key)) {
    if (backbones.size > 200) backbones.clear();
    backbones.set(key, get(`/backbone?${key}`).catch((err) => { backbones.delete(key); throw err; }));
  }
  return backbones.get(key);
}
