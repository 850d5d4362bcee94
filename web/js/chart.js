// The pressure chart: the plan's setpoints against step (each held for one step), as SVG.
// Waypoint boundaries are marked, vent steps shaded, the limits dashed; in a run, the applied
// pressures are dots and the current step a band. Every step has a <title> for its numbers.

const NS = "http://www.w3.org/2000/svg";
export const CHANNELS = [
  { key: "bend_kpa", name: "bend", colour: "#9f1239" },
  { key: "rot1_kpa", name: "rot1", colour: "#2563eb" },
  { key: "rot2_kpa", name: "rot2", colour: "#ea820c" },
];

function el(tag, attrs = {}, parent = null) {
  const e = document.createElementNS(NS, tag);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, String(v));
  if (parent) parent.appendChild(e);
  return e;
}

/**
 * @param {HTMLElement} host
 * @param {{steps: object[], waypoints: object[]}} plan  a PressurePlan
 * @param {{limits?: object, applied?: Map<number, object>, current?: number|null}} opts
 */
export function renderPressureChart(host, plan, opts = {}) {
  host.replaceChildren();
  const steps = plan.steps || [];
  if (!steps.length) {
    host.innerHTML = '<p class="muted">The plan has no steps.</p>';
    return;
  }
  const limits = opts.limits || { bend: 172.36, rot1: 193.05, rot2: 193.05 };
  const W = Math.max(480, host.clientWidth || 800), H = 230;
  const m = { l: 46, r: 12, t: 10, b: 34 };
  const n = steps.length;
  const yMax = 200;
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
      class: w.reachable ? "tick wp" : "tick wp bad" }, svg).textContent = `wp ${w.index}`;
  }
  el("text", { x: W - m.r, y: H - 4, "text-anchor": "end", class: "tick" }, svg).textContent = `step (0–${n - 1})`;

  // the planned pressures, held one step each
  for (const c of CHANNELS) {
    const pts = [];
    for (const s of steps) pts.push(`${X(s.step)},${Y(s[c.key])}`, `${X(s.step + 1)},${Y(s[c.key])}`);
    el("polyline", { points: pts.join(" "), fill: "none", stroke: c.colour, "stroke-width": 2,
      class: `series ${c.name}`, "data-steps": n }, svg);
  }

  // the applied pressures (a run)
  if (opts.applied && opts.applied.size) {
    for (const [step, kpa] of opts.applied) {
      for (const c of CHANNELS) {
        const v = kpa[c.name];
        if (v === undefined) continue;
        el("circle", { cx: (X(step) + X(step + 1)) / 2, cy: Y(v), r: 2.6, fill: c.colour,
          class: `applied ${c.name}` }, svg);
      }
    }
  }

  // hover targets
  for (const s of steps) {
    const r = el("rect", { x: X(s.step), y: m.t, width: X(1) - X(0), height: H - m.t - m.b,
      fill: "transparent", class: "hover" }, svg);
    const a = opts.applied && opts.applied.get(s.step);
    el("title", {}, r).textContent = `step ${s.step}, waypoint ${s.waypoint} (${s.kind}): bend `
      + `${s.bend_kpa.toFixed(1)}, rot1 ${s.rot1_kpa.toFixed(1)}, rot2 ${s.rot2_kpa.toFixed(1)} kPa`
      + (a ? `; applied ${a.bend.toFixed(1)}, ${a.rot1.toFixed(1)}, ${a.rot2.toFixed(1)}` : "");
  }

  // legend
  const legend = document.createElement("div");
  legend.className = "chart-legend";
  legend.innerHTML = CHANNELS.map((c) => `<span><i style="background:${c.colour}"></i>${c.name}</span>`).join("")
    + '<span><i class="vent"></i>vent steps</span><span><i class="dash"></i>limits</span>';
  host.appendChild(legend);
}

/**
 * The distance between each measured tip and the tip predicted for its step, in cm, against
 * step: what the experimenter watches during a run. Samples: [{step, tip, predicted, last}].
 */
export function renderErrorChart(host, plan, samples) {
  host.replaceChildren();
  const n = (plan.steps || []).length;
  const points = samples.filter((s) => s.predicted);
  if (!n || !points.length) {
    host.innerHTML = '<p class="muted small">No samples yet.</p>';
    return;
  }
  const err = (s) => 100 * Math.hypot(s.tip[0] - s.predicted[0], s.tip[1] - s.predicted[1], s.tip[2] - s.predicted[2]);
  const W = Math.max(300, host.clientWidth || 500), H = 130;
  const m = { l: 40, r: 10, t: 8, b: 22 };
  const top = Math.max(1, Math.ceil(Math.max(...points.map(err))));
  const X = (s) => m.l + ((s + 0.5) / n) * (W - m.l - m.r);
  const Y = (v) => H - m.b - (v / top) * (H - m.t - m.b);
  const svg = el("svg", { viewBox: `0 0 ${W} ${H}`, width: "100%", height: H, role: "img",
    "aria-label": "measured against predicted tip, cm, per step", class: "error-chart" }, host);
  for (const v of [0, top / 2, top]) {
    el("line", { x1: m.l, x2: W - m.r, y1: Y(v), y2: Y(v), stroke: "#e5e7eb" }, svg);
    el("text", { x: m.l - 6, y: Y(v) + 4, "text-anchor": "end", class: "tick" }, svg).textContent = v.toFixed(v < 10 ? 1 : 0);
  }
  el("text", { x: W - m.r, y: H - 6, "text-anchor": "end", class: "tick" }, svg).textContent = "step";
  el("text", { x: m.l + 4, y: m.t + 10, class: "tick" }, svg).textContent = "|measured − predicted| (cm)";
  const sorted = [...points].sort((a, b) => a.step - b.step);
  el("polyline", { points: sorted.map((s) => `${X(s.step)},${Y(err(s))}`).join(" "), fill: "none",
    stroke: "#059669", "stroke-width": 1.5 }, svg);
  for (const s of sorted) {
    const c = el("circle", { cx: X(s.step), cy: Y(err(s)), r: s.last ? 4 : 2.2, fill: "#059669",
      class: s.last ? "sample at-waypoint" : "sample" }, svg);
    el("title", {}, c).textContent = `step ${s.step}: ${err(s).toFixed(2)} cm from the predicted tip`;
  }
}
