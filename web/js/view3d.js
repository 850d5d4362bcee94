// A small, dependency-free 3D view on a 2D canvas: the workspace lattice of each sheet (the BR²'s
// rot1 and rot2 halves: GET /workspace names them), the waypoints, the planned path, predicted
// and measured tips, and the arm's backbone, each of its segments (GET /arm: their names and
// lengths) in a colour of its own. No WebGL (a lab PC or a headless browser may have none); a
// few thousand segments a frame is cheap. An arm without a two-axis lattice has no lattice
// drawn: the frame is then its marks.
//
// Camera: orbit about the centre of the data (azimuth, elevation), a mild perspective, z up.
// The frame is the data's bounds (the lattice, else the marks), so the workspace fills the
// canvas; the base and the arm above the lattice may lie beyond it. Drag rotates, shift- or
// right-drag pans, the wheel zooms about the cursor (the point under it stays put),
// double-click resets; arrow keys rotate and +/- zoom when the canvas has focus. Everything is
// given in metres and shown in centimetres, waypoints and steps numbered from 1.

import { h } from "./dom.js";
import { cmOf, dist, kpaOf, state } from "./state.js";

/** A lattice sheet's colour (r, g, b) by its place in GET /workspace's ``sheets``. */
const SHEET_COLOUR = ["37, 99, 235", "234, 130, 12", "4, 120, 87", "124, 58, 237"];
const sheetColour = (k) => SHEET_COLOUR[k % SHEET_COLOUR.length];
/** The arm's segments along the backbone, base first (the first keeps the BR²'s colour). */
const SEGMENT_COLOUR = ["#0f766e", "#b45309", "#1d4ed8", "#be185d"];
const DEG = Math.PI / 180;
const ZOOM = { min: 0.3, max: 12 };
export const PRESETS = {
  iso: { az: -55 * DEG, el: 22 * DEG },
  top: { az: -90 * DEG, el: 90 * DEG },
  front: { az: -90 * DEG, el: 0 },
  side: { az: 0, el: 0 },
};

const fmtCm = (p) => `(${cmOf(p)}) cm`;

/** The legend of the marks, for the views that draw them: each entry a swatch's style and
 *  its words (`legend("lattice", "marks")` gives the spans). */
const LEGEND = {
  marks: [[{ border: "2px solid #111", "border-radius": "50%", width: "10px" }, "waypoint"],
    [{ background: "#7c3aed", height: "3px" }, "planned path (predicted tips)"],
    [{ "border-top": "2px dashed #666", height: "0" }, "vent"],
    [{ background: "#7c3aed", "border-radius": "50%", width: "8px", height: "8px" }, "predicted tip"],
    [{ background: SEGMENT_COLOUR[0], height: "5px" }, "the arm (model)"],
    [null, "red: a miss · ✕ unreachable, ◆ its nearest reachable point", { color: "#dc2626" }]],
  samples: [[{ background: "#059669", "border-radius": "50%", width: "8px", height: "8px" }, "measured tip"],
    [{ border: "2px solid #db2777", "border-radius": "50%", width: "10px" }, "current step"]],
};

/** The lattice's sheets (of the workspace the views draw, `state.ws`) and, on an arm of more
 *  than one, its segments: legend entries made from what the service says. */
function armLegend(arm) {
  const sheets = (state.ws && state.ws.sheets) || [];
  const segments = (arm && arm.segments) || [];
  return [...sheets.map((name, k) => [{ background: `rgba(${sheetColour(k)}, .5)` }, `${name} half`]),
    ...(segments.length > 1 ? segments.map((seg, k) => [{ background: SEGMENT_COLOUR[k % SEGMENT_COLOUR.length], height: "5px" },
      `segment ${seg.name} (${(100 * seg.length_m).toFixed(1)} cm)`]) : [])];
}

function legendOf(arm, groups) {
  return groups.flatMap((g) => (g === "lattice" ? armLegend(arm) : LEGEND[g]))
    .map(([swatch, words, style]) => h("span", { style }, swatch && h("i", { style: swatch }), words));
}

/** The legend's spans, the lattice's of the service's arm (a view's own: `view.legend`). */
export const legend = (...groups) => legendOf(state.arm, groups);

/** A PressurePlan's waypoints and steps as layers (setLayers). */
export function waypointLayer(p) {
  return p.waypoints.map((w) => ({
    index: w.index, target: w.target_m, reachable: w.reachable, nearest: w.nearest_reachable_m,
    distance: w.nearest_distance_m, predicted: w.predicted_tip_m, half: w.half, onTarget: w.on_target !== false,
  }));
}

export function pathLayer(p) {
  return p.steps.filter((s) => s.predicted_tip_m).map((s) => ({ tip: s.predicted_tip_m, kind: s.kind, step: s.step,
    waypoint: s.waypoint, kpa: `${kpaOf(s)} kPa` }));
}


export class View3D {
  /**
   * @param {HTMLCanvasElement} canvas
   * @param {HTMLElement} tooltip  an absolutely positioned element over the canvas
   * @param {{onPick?: (p: number[], info: object) => void, canPick?: () => boolean}} opts
   */
  constructor(canvas, tooltip, opts = {}) {
    this.canvas = canvas;
    this.ctx = canvas.getContext("2d");
    this.tooltip = tooltip;
    this.onPick = opts.onPick || null;
    this.canPick = opts.canPick || (() => false);
    this.ws = null;
    this.show = {};           // a lattice sheet's name -> false when hidden
    this.arm = null;          // GET /arm of the drawn model (its segments); null: the service's
    this.layers = { pending: [], waypoints: [], path: [], samples: [], current: null, backbone: null };
    this.cam = { ...PRESETS.iso, zoom: 1, panX: 0, panY: 0 };
    this.nodes = null;        // projected lattice nodes: Float32Array [x, y, ...] per half
    this.hits = [];           // other hoverable things: {x, y, r, text}
    this.size = { w: 0, h: 0, dpr: 1 };
    this.fit = { scale: 1000, dx: 0, dy: 0 };
    this._pending = false;
    this._bindEvents();
    new ResizeObserver(() => this._resize()).observe(canvas.parentElement);
  }

  // -- data --------------------------------------------------------------------------------

  /** GET /workspace; drawn when its lattice has two axes (the grid of each sheet). */
  setWorkspace(ws) {
    this.ws = ws && ws.sheets && ws.axes && ws.axes.length === 2 && ws.sheets.length ? ws : null;
    this.canvas.dataset.sheets = this.ws ? this.ws.sheets.join(",") : "";
    this._fitFrame();
    this._fit();
    this.redraw();
  }

  /** layers: {pending: [[x,y,z]], waypoints: [{index, target, reachable, onTarget, nearest,
   *  predicted, distance, half}], path: [{tip, kind, step, waypoint}], samples: [{tip,
   *  predicted, step}], current: [x,y,z] | null, backbone: {points: [[x,y,z]], label} | null}
   *  (any subset; the rest is kept). */
  setLayers(layers) {
    Object.assign(this.layers, layers);
    const l = this.layers;
    this.canvas.dataset.waypoints = String(l.waypoints.length);
    this.canvas.dataset.pending = String(l.pending.length);
    this.canvas.dataset.pathSteps = String(l.path.length);
    this.canvas.dataset.unreachable = String(l.waypoints.filter((w) => !w.reachable).length);
    this.canvas.dataset.misses = String(l.waypoints.filter((w) => w.onTarget === false).length);
    this.canvas.dataset.samples = String(l.samples.length);
    this.canvas.dataset.backbone = String(l.backbone ? l.backbone.points.length : 0);
    if (!this.ws && !this._framed && (l.waypoints.length || l.samples.length)) { this._fitFrame(); this._fit(); this._framed = true; }
    this.redraw();
  }

  /** The legend's spans for what this view draws (its arm's segments). */
  legend(...groups) {
    return legendOf(this.arm || state.arm, groups);
  }

  /** The arm the backbone is of (GET /arm, or ?model=): its segments are drawn. */
  setArm(arm) {
    if (arm === this.arm) return;
    this.arm = arm;
    this.redraw();
  }

  setHalfVisible(half, visible) {
    this.show[half] = visible;
    this.redraw();
  }

  preset(name) {
    Object.assign(this.cam, PRESETS[name] || PRESETS.iso, { zoom: 1, panX: 0, panY: 0 });
    this._fit();
    this.redraw();
  }

  // -- projection --------------------------------------------------------------------------

  /** The points the frame must hold: the lattice (subsampled), else the marks and the base. */
  _framePoints() {
    const pts = [];
    if (this.ws) {
      for (const half of this.ws.sheets) {
        const g = this.ws[half];
        for (let i = 0; i < g.length; i += 2) for (let j = 0; j < g[i].length; j += 2) pts.push(g[i][j]);
        for (const row of g) pts.push(row[row.length - 1]);
        pts.push(...g[g.length - 1]);
      }
    } else {
      const l = this.layers;
      pts.push(...l.waypoints.map((w) => w.target), ...l.pending, ...l.samples.map((s) => s.tip), ...l.path.map((s) => s.tip));
      if (pts.length) pts.push([0, 0, 0]);      // the base: the arm drawn whole, base to tip
    }
    return pts.length ? pts : [[0, 0, 0], [0, 0, -0.3]];
  }

  _fitFrame() {
    // The orbit's centre and the perspective's scale: the data's bounding box.
    const pts = this._framePoints();
    const lo = [0, 1, 2].map((k) => Math.min(...pts.map((p) => p[k])));
    const hi = [0, 1, 2].map((k) => Math.max(...pts.map((p) => p[k])));
    this.centre = lo.map((v, i) => (v + hi[i]) / 2);
    this.extent = Math.max(...hi.map((v, i) => v - lo[i]), 0.05);
  }

  _basis() {
    const { az, el } = this.cam;
    const ca = Math.cos(az), sa = Math.sin(az), ce = Math.cos(el), se = Math.sin(el);
    return {
      u: [-sa, ca, 0],                       // screen right
      v: [-se * ca, -se * sa, ce],           // screen up
      w: [ce * ca, ce * sa, se],             // towards the viewer
    };
  }

  _projector(fit = this.fit) {
    if (!this.centre) this._fitFrame();
    const { u, v, w } = this._basis();
    const c = this.centre;
    const { w: W, h: H } = this.size;
    const zoom = this.cam.zoom;
    const scale = fit.scale * zoom;
    const D = 3.2 * this.extent;               // eye distance: a mild perspective
    const cx = W / 2 + this.cam.panX + fit.dx * zoom, cy = H / 2 + this.cam.panY + fit.dy * zoom;
    return (p) => {
      const x = p[0] - c[0], y = p[1] - c[1], z = p[2] - c[2];
      const depth = x * w[0] + y * w[1] + z * w[2];
      const f = D / (D - depth);
      return [cx + scale * f * (x * u[0] + y * u[1] + z * u[2]),
              cy - scale * f * (x * v[0] + y * v[1] + z * v[2]), depth];
    };
  }

  /** Scale and centre so that the data fill the canvas in this orientation (done on a preset,
   *  a new workspace or a resize; not while dragging, which would jump). */
  _fit() {
    const { w: W, h: H } = this.size;
    if (!W || !H) return;
    const P = this._projector({ scale: 1, dx: -W / 2, dy: -H / 2 });
    const pts = this._framePoints();
    let x0 = Infinity, x1 = -Infinity, y0 = Infinity, y1 = -Infinity;
    for (const p of pts) {
      const [x, y] = P(p);
      x0 = Math.min(x0, x); x1 = Math.max(x1, x); y0 = Math.min(y0, y); y1 = Math.max(y1, y);
    }
    const scale = 0.9 * Math.min(W / Math.max(x1 - x0, 1e-3), H / Math.max(y1 - y0, 1e-3));
    this.fit = { scale, dx: -scale * (x0 + x1) / 2, dy: -scale * (y0 + y1) / 2 };
  }

  /** Screen position (CSS px, relative to the canvas) of a point in metres. */
  screenOf(p) {
    const [x, y] = this._projector()(p);
    return { x, y };
  }

  /** Screen position of lattice node (first axis index i, second j) of a sheet. */
  screenOfNode(half, i, j) {
    return this.screenOf(this.ws[half][i][j]);
  }

  // -- drawing -----------------------------------------------------------------------------

  _resize() {
    const parent = this.canvas.parentElement;
    const w = parent.clientWidth, h = parent.clientHeight;
    if (!w || !h) return;
    const dpr = window.devicePixelRatio || 1;
    this.size = { w, h, dpr };
    this.canvas.width = Math.round(w * dpr);
    this.canvas.height = Math.round(h * dpr);
    this.canvas.style.width = `${w}px`;
    this.canvas.style.height = `${h}px`;
    this._fit();
    this.draw();
  }

  redraw() {
    if (this._pending) return;
    this._pending = true;
    requestAnimationFrame(() => { this._pending = false; this.draw(); });
  }

  draw() {
    const { w: W, h: H, dpr } = this.size;
    if (!W || !H) return;
    const ctx = this.ctx;
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.clearRect(0, 0, W, H);
    const P = this._projector();
    this.hits = [];
    this._drawAxes(ctx, P);
    this._drawLattice(ctx, P);
    this._drawBackbone(ctx, P);
    this._drawPath(ctx, P);
    this._drawSamples(ctx, P);
    this._drawWaypoints(ctx, P);
    this.canvas.dataset.drawn = String((Number(this.canvas.dataset.drawn) || 0) + 1);
  }

  _line(ctx, P, a, b) {
    const pa = P(a), pb = P(b);
    ctx.moveTo(pa[0], pa[1]);
    ctx.lineTo(pb[0], pb[1]);
  }

  _drawAxes(ctx, P) {
    const L = 0.1;
    const axes = [["x", [L, 0, 0], "#dc2626"], ["y", [0, L, 0], "#16a34a"], ["z", [0, 0, L], "#2563eb"]];
    ctx.lineWidth = 1.5;
    ctx.font = "12px system-ui, sans-serif";
    for (const [name, end, colour] of axes) {
      ctx.strokeStyle = colour;
      ctx.beginPath();
      this._line(ctx, P, [0, 0, 0], end);
      ctx.stroke();
      const e = P(end);
      ctx.fillStyle = colour;
      ctx.fillText(name, e[0] + 3, e[1] - 3);
    }
    const o = P([0, 0, 0]);
    ctx.fillStyle = "#111";
    ctx.fillRect(o[0] - 4, o[1] - 4, 8, 8);
    ctx.fillText("base", o[0] + 6, o[1] + 14);
    this.hits.push({ x: o[0], y: o[1], r: 6, text: "the arm's base (0, 0, 0); axes 10 cm" });
  }

  _drawLattice(ctx, P) {
    this.nodes = {};
    if (!this.ws) return;
    for (const [k, half] of this.ws.sheets.entries()) {
      const grid = this.ws[half];
      const ni = grid.length, nj = grid[0].length;
      const xy = new Float32Array(ni * nj * 2);
      for (let i = 0; i < ni; i++) {
        for (let j = 0; j < nj; j++) {
          const q = P(grid[i][j]);
          xy[2 * (i * nj + j)] = q[0];
          xy[2 * (i * nj + j) + 1] = q[1];
        }
      }
      this.nodes[half] = { xy, ni, nj };
      if (this.show[half] === false) continue;
      ctx.strokeStyle = `rgba(${sheetColour(k)}, ${k % 2 ? 0.3 : 0.22})`;
      ctx.lineWidth = 1;
      ctx.beginPath();
      for (let i = 0; i < ni; i++) {           // lines of constant first-axis pressure
        for (let j = 0; j < nj; j++) {
          const k = 2 * (i * nj + j);
          if (j === 0) ctx.moveTo(xy[k], xy[k + 1]); else ctx.lineTo(xy[k], xy[k + 1]);
        }
      }
      for (let j = 0; j < nj; j += 2) {         // lines of constant second-axis pressure (every other)
        for (let i = 0; i < ni; i++) {
          const k = 2 * (i * nj + j);
          if (i === 0) ctx.moveTo(xy[k], xy[k + 1]); else ctx.lineTo(xy[k], xy[k + 1]);
        }
      }
      ctx.stroke();
    }
  }

  /** The backbone's points split into the arm's segments (GET /arm's lengths, scaled to the
   *  backbone's own length: an arm that stretches is longer than its description). */
  _segments(points) {
    const arm = this.arm || state.arm;
    const segments = (arm && arm.segments) || [];
    const along = [0];
    for (let k = 1; k < points.length; k++) along.push(along[k - 1] + dist(points[k - 1], points[k]));
    const total = segments.reduce((a, seg) => a + seg.length_m, 0);
    if (segments.length < 2 || !total) return [{ name: "", points }];
    const scale = along[along.length - 1] / total;
    const out = [];
    let end = 0, k = 0;
    for (const seg of segments) {
      end += seg.length_m * scale;
      const pts = k ? [points[k - 1]] : [];
      while (k < points.length && (along[k] <= end + 1e-9 || seg === segments[segments.length - 1])) pts.push(points[k++]);
      out.push({ name: seg.name, points: pts });
    }
    return out;
  }

  _drawBackbone(ctx, P) {
    const b = this.layers.backbone;
    if (!b || !b.points.length) return;
    const parts = this._segments(b.points);
    this.canvas.dataset.segments = String(parts.length);
    ctx.lineWidth = 5;
    ctx.lineCap = "round";
    ctx.lineJoin = "round";
    parts.forEach((part, n) => {
      ctx.strokeStyle = SEGMENT_COLOUR[n % SEGMENT_COLOUR.length];
      ctx.beginPath();
      part.points.forEach((p, k) => {
        const q = P(p);
        if (k === 0) ctx.moveTo(q[0], q[1]); else ctx.lineTo(q[0], q[1]);
      });
      ctx.stroke();
      if (n && part.points.length) {            // the joint to the segment below
        const q = P(part.points[0]);
        this.hits.push({ x: q[0], y: q[1], r: 6, text: `joint of ${parts[n - 1].name} and ${part.name}: ${fmtCm(part.points[0])}` });
      }
    });
    ctx.lineCap = "butt";
    const tip = P(b.points[b.points.length - 1]);
    ctx.fillStyle = SEGMENT_COLOUR[(parts.length - 1) % SEGMENT_COLOUR.length];
    ctx.beginPath();
    ctx.arc(tip[0], tip[1], 5, 0, 2 * Math.PI);
    ctx.fill();
    for (const [k, p] of b.points.entries()) {
      const q = P(p);
      if (k % 4 === 0 || k === b.points.length - 1) {
        this.hits.push({ x: q[0], y: q[1], r: 5, text: `${b.label || "the arm"}: ${fmtCm(p)}` });
      }
    }
  }

  _drawPath(ctx, P) {
    const path = this.layers.path;
    if (!path.length) return;
    const start = this.ws ? this.ws[this.ws.sheets[0]][0][0] : null;   // the vented arm's tip
    let prev = start ? P(start) : null;
    ctx.lineWidth = 2;
    for (const s of path) {
      const q = P(s.tip);
      if (prev) {
        ctx.strokeStyle = s.kind === "vent" ? "rgba(100, 100, 100, 0.9)" : "rgba(124, 58, 237, 0.95)";
        ctx.setLineDash(s.kind === "vent" ? [4, 3] : []);
        ctx.beginPath();
        ctx.moveTo(prev[0], prev[1]);
        ctx.lineTo(q[0], q[1]);
        ctx.stroke();
      }
      prev = q;
    }
    ctx.setLineDash([]);
    ctx.fillStyle = "rgba(124, 58, 237, 0.95)";
    for (const s of path) {
      const q = P(s.tip);
      ctx.beginPath();
      ctx.arc(q[0], q[1], 2.2, 0, 2 * Math.PI);
      ctx.fill();
      this.hits.push({ x: q[0], y: q[1], r: 4, text: `step ${s.step + 1} (waypoint ${s.waypoint + 1}, ${s.kind}): `
        + `predicted tip ${fmtCm(s.tip)}` + (s.kpa ? `; ${s.kpa}` : "") });
    }
    if (this.layers.current) {
      const q = P(this.layers.current);
      ctx.strokeStyle = "#db2777";
      ctx.lineWidth = 2.5;
      ctx.beginPath();
      ctx.arc(q[0], q[1], 9, 0, 2 * Math.PI);
      ctx.stroke();
    }
  }

  _drawSamples(ctx, P) {
    for (const s of this.layers.samples) {
      const q = P(s.tip);
      if (s.predicted) {
        const r = P(s.predicted);
        ctx.strokeStyle = "rgba(5, 150, 105, 0.7)";
        ctx.lineWidth = 1;
        ctx.beginPath();
        ctx.moveTo(q[0], q[1]);
        ctx.lineTo(r[0], r[1]);
        ctx.stroke();
      }
      ctx.fillStyle = "#059669";
      ctx.beginPath();
      ctx.arc(q[0], q[1], s.last ? 5 : 3, 0, 2 * Math.PI);
      ctx.fill();
      this.hits.push({ x: q[0], y: q[1], r: 5, text: `sample at step ${s.step + 1}: measured ${fmtCm(s.tip)}`
        + (s.predicted ? `, ${(100 * dist(s.tip, s.predicted)).toFixed(2)} cm from predicted` : "") });
    }
  }

  _drawWaypoints(ctx, P) {
    ctx.font = "bold 12px system-ui, sans-serif";
    for (const [k, p] of this.layers.pending.entries()) {
      const q = P(p);
      ctx.strokeStyle = "#111";
      ctx.lineWidth = 1.5;
      ctx.setLineDash([3, 2]);
      ctx.beginPath();
      ctx.arc(q[0], q[1], 6, 0, 2 * Math.PI);
      ctx.stroke();
      ctx.setLineDash([]);
      ctx.fillStyle = "#111";
      ctx.fillText(String(k + 1), q[0] + 8, q[1] - 6);
      this.hits.push({ x: q[0], y: q[1], r: 7, text: `waypoint ${k + 1} (not planned yet): ${fmtCm(p)}` });
    }
    for (const w of this.layers.waypoints) {
      const q = P(w.target);
      if (!w.reachable) {
        const n = P(w.nearest);
        ctx.strokeStyle = "#dc2626";
        ctx.lineWidth = 1.5;
        ctx.setLineDash([5, 3]);
        ctx.beginPath();
        ctx.moveTo(q[0], q[1]);
        ctx.lineTo(n[0], n[1]);
        ctx.stroke();
        ctx.setLineDash([]);
        ctx.fillStyle = "#dc2626";
        ctx.beginPath();                          // the nearest reachable point: a diamond
        ctx.moveTo(n[0], n[1] - 6); ctx.lineTo(n[0] + 6, n[1]); ctx.lineTo(n[0], n[1] + 6);
        ctx.lineTo(n[0] - 6, n[1]); ctx.closePath();
        ctx.fill();
        this.hits.push({ x: n[0], y: n[1], r: 7, text: `nearest reachable point to waypoint ${w.index + 1}: `
          + `${fmtCm(w.nearest)}, ${(100 * w.distance).toFixed(2)} cm away` });
        ctx.strokeStyle = "#dc2626";              // the unreachable target: a cross
        ctx.lineWidth = 2.5;
        ctx.beginPath();
        ctx.moveTo(q[0] - 6, q[1] - 6); ctx.lineTo(q[0] + 6, q[1] + 6);
        ctx.moveTo(q[0] + 6, q[1] - 6); ctx.lineTo(q[0] - 6, q[1] + 6);
        ctx.stroke();
      } else {
        ctx.strokeStyle = w.onTarget === false ? "#dc2626" : "#111";
        ctx.lineWidth = 2;
        ctx.beginPath();
        ctx.arc(q[0], q[1], 7, 0, 2 * Math.PI);
        ctx.stroke();
      }
      if (w.predicted) {
        const r = P(w.predicted);
        ctx.fillStyle = "#7c3aed";
        ctx.beginPath();
        ctx.arc(r[0], r[1], 3.5, 0, 2 * Math.PI);
        ctx.fill();
      }
      ctx.fillStyle = w.reachable && w.onTarget !== false ? "#111" : "#dc2626";
      ctx.fillText(String(w.index + 1), q[0] + 9, q[1] - 7);
      this.hits.push({ x: q[0], y: q[1], r: 8, text: `waypoint ${w.index + 1}: target ${fmtCm(w.target)}`
        + (w.predicted ? `; predicted ${fmtCm(w.predicted)}` : "")
        + (w.onTarget === false && w.reachable && w.predicted ? `; misses by ${(100 * dist(w.target, w.predicted)).toFixed(2)} cm` : "")
        + (w.reachable ? "" : `; unreachable, nearest reachable ${(100 * w.distance).toFixed(2)} cm away`) });
    }
  }

  /** Zoom by `factor` about the screen point (x, y) (CSS px): what is under it stays there.
   *  A screen point is W/2 + panX + zoom * a, with a fixed by the orientation: keep a. */
  zoomAt(x, y, factor) {
    const { w: W, h: H } = this.size;
    const zoom = Math.max(ZOOM.min, Math.min(ZOOM.max, this.cam.zoom * factor));
    const ax = (x - W / 2 - this.cam.panX) / this.cam.zoom, ay = (y - H / 2 - this.cam.panY) / this.cam.zoom;
    this.cam.panX = x - W / 2 - zoom * ax;
    this.cam.panY = y - H / 2 - zoom * ay;
    this.cam.zoom = zoom;
    this.redraw();
  }

  // -- picking and hovering ----------------------------------------------------------------

  /** The lattice node nearest to a screen point (CSS px), within `radius`, of a shown sheet. */
  nodeAt(x, y, radius = 10) {
    let best = null, bestD = radius * radius;
    for (const half of this.ws ? this.ws.sheets : []) {
      const n = this.nodes && this.nodes[half];
      if (!n || this.show[half] === false) continue;
      for (let k = 0; k < n.ni * n.nj; k++) {
        const dx = n.xy[2 * k] - x, dy = n.xy[2 * k + 1] - y;
        const d = dx * dx + dy * dy;
        if (d < bestD) { bestD = d; best = { half, i: Math.floor(k / n.nj), j: k % n.nj }; }
      }
    }
    if (!best) return null;
    const tip = this.ws[best.half][best.i][best.j];
    const [first, second] = this.ws.axes;
    return { ...best, tip, first, kpa: [this.ws[`${first}_kpa`][best.i], this.ws[`${second}_kpa`][best.j]] };
  }

  _hover(x, y) {
    let text = null;
    for (let k = this.hits.length - 1; k >= 0; k--) {
      const h = this.hits[k];
      if ((h.x - x) ** 2 + (h.y - y) ** 2 <= h.r * h.r) { text = h.text; break; }
    }
    if (!text) {
      const n = this.nodeAt(x, y, 8);
      if (n) {
        text = `${n.half} half: ${fmtCm(n.tip)} at ${n.first} ${n.kpa[0].toFixed(1)} kPa, `
          + `${n.half} ${n.kpa[1].toFixed(1)} kPa` + (this.canPick() ? " (click to add)" : "");
      }
    }
    this.canvas.style.cursor = this.canPick() && text ? "crosshair" : "grab";
    if (!this.tooltip) return;
    if (!text) { this.tooltip.hidden = true; return; }
    this.tooltip.textContent = text;
    this.tooltip.hidden = false;
    const left = Math.min(x + 14, this.size.w - this.tooltip.offsetWidth - 4);
    this.tooltip.style.left = `${Math.max(0, left)}px`;
    this.tooltip.style.top = `${Math.max(0, y + 14)}px`;
  }

  _bindEvents() {
    const c = this.canvas;
    let drag = null;
    const local = (e) => {
      const r = c.getBoundingClientRect();
      return [e.clientX - r.left, e.clientY - r.top];
    };
    c.addEventListener("contextmenu", (e) => e.preventDefault());
    c.addEventListener("pointerdown", (e) => {
      const [x, y] = local(e);
      drag = { x, y, x0: x, y0: y, pan: e.shiftKey || e.button === 2 || e.ctrlKey, moved: false };
      c.setPointerCapture(e.pointerId);
    });
    c.addEventListener("pointermove", (e) => {
      const [x, y] = local(e);
      if (!drag) { this._hover(x, y); return; }
      const dx = x - drag.x, dy = y - drag.y;
      drag.x = x; drag.y = y;
      if (Math.abs(x - drag.x0) + Math.abs(y - drag.y0) > 4) drag.moved = true;
      if (!drag.moved) return;
      if (this.tooltip) this.tooltip.hidden = true;
      if (drag.pan) {
        this.cam.panX += dx; this.cam.panY += dy;
      } else {
        this.cam.az -= dx * 0.01;
        this.cam.el = Math.max(-Math.PI / 2, Math.min(Math.PI / 2, this.cam.el + dy * 0.01));
      }
      this.redraw();
    });
    c.addEventListener("pointerup", (e) => {
      const d = drag;
      drag = null;
      if (!d || d.moved) return;
      const [x, y] = local(e);
      if (this.canPick() && this.onPick) {
        const n = this.nodeAt(x, y, 10);
        if (n) this.onPick(n.tip, n);
      }
    });
    c.addEventListener("pointerleave", () => { if (this.tooltip) this.tooltip.hidden = true; });
    c.addEventListener("wheel", (e) => {
      e.preventDefault();
      const [x, y] = local(e);
      this.zoomAt(x, y, Math.exp(-e.deltaY * 0.0015));
    }, { passive: false });
    c.addEventListener("dblclick", () => this.preset("iso"));
    c.addEventListener("keydown", (e) => {
      const step = 5 * DEG;
      const keys = {
        ArrowLeft: () => { this.cam.az += step; }, ArrowRight: () => { this.cam.az -= step; },
        ArrowUp: () => { this.cam.el = Math.min(Math.PI / 2, this.cam.el + step); },
        ArrowDown: () => { this.cam.el = Math.max(-Math.PI / 2, this.cam.el - step); },
        "+": () => this.zoomAt(this.size.w / 2, this.size.h / 2, 1.15),
        "=": () => this.zoomAt(this.size.w / 2, this.size.h / 2, 1.15),
        "-": () => this.zoomAt(this.size.w / 2, this.size.h / 2, 1 / 1.15),
        0: () => { Object.assign(this.cam, PRESETS.iso, { zoom: 1, panX: 0, panY: 0 }); this._fit(); },
      };
      if (keys[e.key]) { e.preventDefault(); keys[e.key](); this.redraw(); }
    });
  }
}
