// The charts, as SVG: the plan's pressures against step (each held for one step; waypoint
// boundaries marked, vent steps shaded, the limits dashed; in a run the applied pressures are
// dots and the current step a band), a run's |measured - predicted| against step, Table II's
// predicted against measured error per waypoint, and a fit's residuals per point.
//
// Why SVG of our own: no library from the network, and every mark carries a <title> with its
// numbers (and classes the tests read). Steps and waypoints are numbered from 1, as people
// count them; the scales come from the data and the limits the caller passes (the service's).

import { fill, h, svg as svgElement } from "./dom.js";
import { channelColour, channelsOf, f1, kpaOf, pressuresOf } from "./state.js";

/** A line per channel the plan's steps name (its arm's, GET /arm), in order, each its colour. */
const series = (step) => channelsOf(step).map((name, _, names) => ({ name, colour: channelColour(name, names) }));

const el = svgElement;

/** A legend entry: its swatch (an <i> coloured `colour`, or of class `swatch`) and its name. */
const key = (name, colour, swatch = "", style = {}) => h("span", {}, h("i", { className: swatch, style: colour ? { background: colour, ...style } : style }), name);

/**
 * @param {HTMLElement} host
 * @param {{steps: object[], waypoints: object[]}} plan  a PressurePlan
 * @param {{limits?: object, applied?: Map<number, object>, current?: number|null}} opts
 */
export function renderPressureChart(host, plan, opts = {}) {
  host.replaceChildren();
  const steps = plan.steps || [];
  if (!steps.length) {
    fill(host, h("p", { className: "muted" }, "The plan has no steps."));
    return;
  }
  const limits = opts.limits || {};
  const W = Math.max(480, host.clientWidth || 800), H = 230;
  const m = { l: 46, r: 12, t: 10, b: 34 };
  const n = steps.length;
  const CHANNELS = series(steps[0]);
  const kpa = steps.map((s) => pressuresOf(s));
  const top = Math.max(...Object.values(limits), ...kpa.flatMap((p) => Object.values(p)), 1);
  const yMax = 50 * Math.ceil(top / 50);
  const X = (s) => m.l + (s / n) * (W - m.l - m.r);
  const Y = (v) => H - m.b - (v / yMax) * (H - m.t - m.b);
  const svg = el("svg", { viewBox: `0 0 ${W} ${H}`, width: "100%", height: H, role: "img",
    "aria-label": `pressures of ${n} steps`, class: "pressure-chart" }, host);

  // vent steps and the current step
  for (const s of steps) {
    if (s.kind === "vent") {
      el("rect", { x: X(s.step), y: m.t, width: X(1) - X(0), height: H - m.t - m.b,
        fill: "#e5e7eb", class: "vent" }, svg);
    }
  }
  if (opts.current !== null && opts.current !== undefined) {
    el("rect", { x: X(opts.current), y: m.t, width: Math.max(2, X(1) - X(0)),
      height: H - m.t - m.b, fill: "rgba(219, 39, 119, 0.18)", class: "current" }, svg);
  }

  // axes, grid, limits
  for (let v = 0; v <= yMax; v += 50) {
    el("line", { x1: m.l, x2: W - m.r, y1: Y(v), y2: Y(v), stroke: "#e5e7eb" }, svg);
    el("text", { x: m.l - 6, y: Y(v) + 4, "text-anchor": "end", class: "tick" }, svg).textContent = v;
  }
  el("text", { x: 12, y: m.t + (H - m.t - m.b) / 2, transform: `rotate(-90 12 ${m.t + (H - m.t - m.b) / 2})`,
    "text-anchor": "middle", class: "tick" }, svg).textContent = "kPa";
  for (const c of CHANNELS) {
    const lim = limits[c.name];
    if (lim === undefined) continue;
    el("line", { x1: m.l, x2: W - m.r, y1: Y(lim), y2: Y(lim), stroke: c.colour,
      "stroke-dasharray": "4 4", "stroke-opacity": 0.5 }, svg);
  }
  for (const w of plan.waypoints || []) {
    const x = X(w.first_step);
    el("line", { x1: x, x2: x, y1: m.t, y2: H - m.b, stroke: "#6b7280", "stroke-dasharray": "2 3" }, svg);
    el("text", { x: X(w.first_step + w.n_steps / 2), y: H - m.b + 14, "text-anchor": "middle",
      class: w.reachable && w.on_target !== false ? "tick wp" : "tick wp bad" }, svg).textContent = `wp ${w.index + 1}`;
  }
  el("text", { x: W - m.r, y: H - 4, "text-anchor": "end", class: "tick" }, svg).textContent = `step (1–${n})`;

  // the planned pressures, held one step each
  for (const c of CHANNELS) {
    const pts = [];
    steps.forEach((s, i) => pts.push(`${X(s.step)},${Y(kpa[i][c.name])}`, `${X(s.step + 1)},${Y(kpa[i][c.name])}`));
    el("polyline", { points: pts.join(" "), fill: "none", stroke: c.colour, "stroke-width": 2,
      class: `series ${c.name}`, "data-channel": c.name, "data-steps": n }, svg);
  }

  // the applied pressures (a run)
  if (opts.applied && opts.applied.size) {
    for (const [step, kpa] of opts.applied) {
      for (const c of CHANNELS) {
        const v = kpa[c.name];
        if (v === undefined) continue;
        el("circle", { cx: (X(step) + X(step + 1)) / 2, cy: Y(v), r: 2.6, fill: c.colour,
          class: `applied ${c.name}`, "data-channel": c.name }, svg);
      }
    }
  }

  // hover targets
  for (const s of steps) {
    const r = el("rect", { x: X(s.step), y: m.t, width: X(1) - X(0), height: H - m.t - m.b,
      fill: "transparent", class: "hover" }, svg);
    const a = opts.applied && opts.applied.get(s.step);
    el("title", {}, r).textContent = `step ${s.step + 1}, waypoint ${s.waypoint + 1} (${s.kind}): `
      + CHANNELS.map((c) => `${c.name} ${f1(pressuresOf(s)[c.name])}`).join(", ") + " kPa"
      + (a ? `; applied ${kpaOf(a, 1, CHANNELS.map((c) => c.name)).replaceAll(" / ", ", ")}` : "");
  }

  // legend
  const legend = document.createElement("div");
  legend.className = "chart-legend";
  legend.append(...CHANNELS.map((c) => key(c.name, c.colour)), key("vent steps", null, "vent"), key("limits", null, "dash"));
  host.appendChild(legend);
}

/**
 * What the experimenter watches during a run: each measured tip's distance (cm) from where it
 * should be (the predicted tip of its step; a correction's, the target) against the run's step.
 * @param {number} n  the run's steps so far (or planned)
 * @param {{step: number, error_cm: number, last?: boolean, correction?: boolean}[]} points
 */
export function renderErrorChart(host, n, points) {
  host.replaceChildren();
  if (!n || !points.length) {
    fill(host, h("p", { className: "muted small" }, "No samples yet."));
    return;
  }
  const W = Math.max(300, host.clientWidth || 500), H = 130;
  const m = { l: 40, r: 10, t: 8, b: 22 };
  const top = Math.max(1, Math.ceil(Math.max(...points.map((p) => p.error_cm))));
  const X = (s) => m.l + ((s + 0.5) / n) * (W - m.l - m.r);
  const Y = (v) => H - m.b - (v / top) * (H - m.t - m.b);
  const svg = el("svg", { viewBox: `0 0 ${W} ${H}`, width: "100%", height: H, role: "img",
    "aria-label": "measured against predicted tip, cm, per step", class: "error-chart" }, host);
  for (const v of [0, top / 2, top]) {
    el("line", { x1: m.l, x2: W - m.r, y1: Y(v), y2: Y(v), stroke: "#e5e7eb" }, svg);
    el("text", { x: m.l - 6, y: Y(v) + 4, "text-anchor": "end", class: "tick" }, svg).textContent = v.toFixed(v < 10 ? 1 : 0);
  }
  el("text", { x: W - m.r, y: H - 6, "text-anchor": "end", class: "tick" }, svg).textContent = `step (1–${n})`;
  el("text", { x: m.l + 4, y: m.t + 10, class: "tick" }, svg).textContent = "|measured − predicted| (cm)";
  const sorted = [...points].sort((a, b) => a.step - b.step);
  el("polyline", { points: sorted.map((p) => `${X(p.step)},${Y(p.error_cm)}`).join(" "), fill: "none",
    stroke: "#059669", "stroke-width": 1.5 }, svg);
  for (const p of sorted) {
    const c = el("circle", { cx: X(p.step), cy: Y(p.error_cm), r: p.last ? 4 : 2.2, fill: p.correction ? "#db2777" : "#059669",
      class: `sample${p.last ? " at-waypoint" : ""}${p.correction ? " correction" : ""}` }, svg);
    el("title", {}, c).textContent = `step ${p.step + 1}: ${p.error_cm.toFixed(2)} cm from ${p.correction ? "the target (a correction)" : "the predicted tip"}`;
  }
}

const SERIES = {
  predicted: { colour: "#7c3aed", name: "predicted" },
  open_loop: { colour: "#f59e0b", name: "open loop (measured)" },
  measured: { colour: "#059669", name: "measured" },
};

/**
 * Table II as a plot: per waypoint, the predicted and the measured error (cm) side by side
 * (and, for a feedback run, the open-loop error before its corrections).
 * @param {{number: number, predicted: number|null, measured: number|null, open_loop?: number|null,
 *          reachable: boolean}[]} rows
 */
export function renderWaypointErrors(host, rows) {
  host.replaceChildren();
  const keys = Object.keys(SERIES).filter((k) => rows.some((r) => r[k] !== null && r[k] !== undefined));
  if (!rows.length || !keys.length) {
    fill(host, h("p", { className: "muted small" }, "Nothing measured to plot."));
    return;
  }
  const W = Math.max(320, host.clientWidth || 600), H = 190;
  const m = { l: 42, r: 10, t: 10, b: 30 };
  const values = rows.flatMap((r) => keys.map((k) => r[k])).filter((v) => Number.isFinite(v));
  const top = niceTop(Math.max(0.5, ...values));
  const band = (W - m.l - m.r) / rows.length;
  const bar = Math.min(26, (0.8 * band) / keys.length);
  const Y = (v) => H - m.b - (v / top) * (H - m.t - m.b);
  const svg = el("svg", { viewBox: `0 0 ${W} ${H}`, width: "100%", height: H, role: "img",
    "aria-label": "predicted and measured error per waypoint, cm", class: "waypoint-errors" }, host);
  for (const v of [0, top / 2, top]) {
    el("line", { x1: m.l, x2: W - m.r, y1: Y(v), y2: Y(v), stroke: "#e5e7eb" }, svg);
    el("text", { x: m.l - 6, y: Y(v) + 4, "text-anchor": "end", class: "tick" }, svg).textContent = v.toFixed(top < 2 ? 2 : 1);
  }
  el("text", { x: 12, y: m.t + (H - m.t - m.b) / 2, transform: `rotate(-90 12 ${m.t + (H - m.t - m.b) / 2})`,
    "text-anchor": "middle", class: "tick" }, svg).textContent = "error (cm)";
  rows.forEach((r, i) => {
    const x0 = m.l + i * band + (band - bar * keys.length) / 2;
    keys.forEach((k, j) => {
      const v = r[k];
      if (!Number.isFinite(v)) return;
      const rect = el("rect", { x: x0 + j * bar, y: Y(v), width: bar - 2, height: Math.max(0.5, Y(0) - Y(v)),
        fill: SERIES[k].colour, class: `bar ${k}`, "data-waypoint": r.number, "data-value": v.toFixed(3) }, svg);
      el("title", {}, rect).textContent = `waypoint ${r.number}: ${SERIES[k].name} error ${v.toFixed(2)} cm`;
    });
    el("text", { x: m.l + (i + 0.5) * band, y: H - m.b + 14, "text-anchor": "middle",
      class: r.reachable === false ? "tick wp bad" : "tick wp" }, svg).textContent = `wp ${r.number}`;
  });
  legend(host, keys.map((k) => SERIES[k]));
}

/**
 * A fit's residuals per measured point (mm): before the fit (the base model) and after it, and
 * held out when the fit was cross-validated.
 * @param {{before_m: number, after_m: number, held_out_m?: number|null, run: number, step: number}[]} points
 */
export function renderResiduals(host, points) {
  host.replaceChildren();
  if (!points.length) {
    fill(host, h("p", { className: "muted small" }, "No residuals."));
    return;
  }
  const series = [["before_m", "#9ca3af", "before the fit"], ["after_m", "#0f766e", "after"],
    ["held_out_m", "#f59e0b", "held out"]].filter(([k]) => points.some((p) => Number.isFinite(p[k])));
  const W = Math.max(320, host.clientWidth || 600), H = 170;
  const m = { l: 42, r: 10, t: 10, b: 26 };
  const top = niceTop(Math.max(0.1, ...points.flatMap((p) => series.map(([k]) => 1000 * (p[k] ?? 0)))));
  const band = (W - m.l - m.r) / points.length;
  const bar = Math.max(1, (0.85 * band) / series.length);
  const Y = (v) => H - m.b - (Math.min(v, top) / top) * (H - m.t - m.b);
  const svg = el("svg", { viewBox: `0 0 ${W} ${H}`, width: "100%", height: H, role: "img",
    "aria-label": "residual per point, mm", class: "residuals" }, host);
  for (const v of [0, top / 2, top]) {
    el("line", { x1: m.l, x2: W - m.r, y1: Y(v), y2: Y(v), stroke: "#e5e7eb" }, svg);
    el("text", { x: m.l - 6, y: Y(v) + 4, "text-anchor": "end", class: "tick" }, svg).textContent = v.toFixed(top < 5 ? 1 : 0);
  }
  el("text", { x: 12, y: m.t + (H - m.t - m.b) / 2, transform: `rotate(-90 12 ${m.t + (H - m.t - m.b) / 2})`,
    "text-anchor": "middle", class: "tick" }, svg).textContent = "mm";
  el("text", { x: W - m.r, y: H - 6, "text-anchor": "end", class: "tick" }, svg).textContent = `point (1–${points.length})`;
  points.forEach((p, i) => {
    series.forEach(([k, colour, name], j) => {
      if (!Number.isFinite(p[k])) return;
      const v = 1000 * p[k];
      const rect = el("rect", { x: m.l + i * band + j * bar, y: Y(v), width: Math.max(1, bar - 1),
        height: Math.max(0.5, Y(0) - Y(v)), fill: colour, class: `bar ${k.replace("_m", "")}` }, svg);
      el("title", {}, rect).textContent = `point ${i + 1} (run ${p.run}, step ${p.step + 1}): ${name} ${v.toFixed(2)} mm`;
    });
  });
  legend(host, series.map(([, colour, name]) => ({ colour, name })));
}

function niceTop(v) {
  const e = 10 ** Math.floor(Math.log10(v));
  return [1, 2, 2.5, 5, 10].map((k) => k * e).find((t) => t >= v);
}

function legend(host, entries) {
  const div = document.createElement("div");
  div.className = "chart-legend";
  div.append(...entries.map((e) => key(e.name, e.colour, "", { height: "10px" })));
  host.appendChild(div);
}
