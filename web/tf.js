// The tfUI transfer-function editor (seed §3.5.1): the scene's log 2D histogram (value ×
// gradient magnitude) as background, rectangular widgets edited directly on it, a 1D control-
// point editor, presets, and save/load through /api/tf. Every edit is sent as a `set-tf` scene
// event while dragging, so every viewer attached to the scene updates. The histogram comes from
// the scene (/api/scenes/{id}/histogram): of the whole dataset, or of the scene's lens region
// when "histogram follows lens" is on (refetched whenever the lens moves), with a chosen
// gradient-magnitude range on the vertical axis.
// `window.voltileTest` (lib/testhook.js, documented in web/README.md) gives scripts and the
// browser tests a few views of the editor and one action.

import { api, apiJson, openScene, pageLink, param, rememberScene, scenePath } from "./lib/api.js";
import { $, devicePos, fitCanvas } from "./lib/dom.js";
import { newestWins } from "./lib/newest.js";
import { evalPoints } from "./lib/tf.js";
import { SceneSocket } from "./lib/socket.js";
import { exposeTestHook } from "./lib/testhook.js";

const hist = $("hist");
const one = $("tf1d");
const bar = $("tfbar");
const statusEl = $("tf-status");

let socket = null;
let state = null;
let tf = null; // the edited transfer function (the scene's, plus local edits)
let axes = { value: [], gradient: [] }; // the histogram's ticks, as drawn
let histo = null; // {vmin, vmax, gmin, gmax, vbins, gbins, log: Float32Array, source, region, level}
let histoKey = ""; // what the shown (or loading) histogram is of
let gradFull = null; // the data's largest gradient magnitude (from an automatic-range histogram)
let sceneId = null;
let histLoads = 0;
let selected = -1; // selected widget
let selectedPoint = -1;
let drag = null; // current drag on the histogram or the 1D editor
let sent = 0;

exposeTestHook({
  /** The edited transfer function (the scene's, plus local edits), or null. */
  tf: () => tf,
  /** How many `set-tf` events the editor has sent. */
  sent: () => sent,
  /** The histogram shown: {vmin, vmax, gmin, gmax, vbins, gbins, log, source, region, level}. */
  histogram: () => histo,
  /** Whether the editor has the scene's transfer function and an open socket. */
  ready: () => !!tf && !!socket && socket.open,
  /** Histograms loaded so far. */
  histLoads: () => histLoads,
  /** The gradient range the vertical axis shows: [min, max]. */
  gradAxis: () => [gradMin(), gradMax()],
  /** The histogram's tick values as drawn: {value: [...], gradient: [...]}. */
  axes: () => axes,
  /** Widget `i`'s rectangle on the histogram canvas, CSS pixels from its top-left corner. */
  widgetBox(i) {
    const w = tf && tf.widgets[i];
    if (!w) return null;
    const dpr = window.devicePixelRatio || 1;
    const r = widgetRect(w, hist.width, hist.height);
    return { x0: r.x0 / dpr, x1: r.x1 / dpr, y0: r.y0 / dpr, y1: r.y1 / dpr, w: hist.clientWidth, h: hist.clientHeight };
  },
  /** Adds a widget (fields as in the wire format; missing ones defaulted) and sends the TF. */
  addWidget: (w) => addWidget(w),
});

// ---------------------------------------------------------------- colour helpers

function rgbToHsl([r, g, b]) {
  const max = Math.max(r, g, b);
  const min = Math.min(r, g, b);
  const l = (max + min) / 2;
  if (max === min) return [0, 0, l];
  const d = max - min;
  const s = l > 0.5 ? d / (2 - max - min) : d / (max + min);
  let h;
  if (max === r) h = (g - b) / d + (g < b ? 6 : 0);
  else if (max === g) h = (b - r) / d + 2;
  else h = (r - g) / d + 4;
  return [h / 6, s, l];
}

function hslToRgb([h, s, l]) {
  if (s === 0) return [l, l, l];
  const f = (p, q, t) => {
    t = ((t % 1) + 1) % 1;
    if (t < 1 / 6) return p + (q - p) * 6 * t;
    if (t < 1 / 2) return q;
    if (t < 2 / 3) return p + (q - p) * (2 / 3 - t) * 6;
    return p;
  };
  const q = l < 0.5 ? l * (1 + s) : l + s - l * s;
  const p = 2 * l - q;
  return [f(p, q, h + 1 / 3), f(p, q, h), f(p, q, h - 1 / 3)];
}

const clamp01 = (x) => Math.max(0, Math.min(1, x));
const hex = (c) => "#" + c.slice(0, 3).map((v) => Math.round(clamp01(v) * 255).toString(16).padStart(2, "0")).join("");
const unhex = (s) => [1, 3, 5].map((i) => parseInt(s.slice(i, i + 2), 16) / 255);
const css = (c, a) => `rgba(${c.slice(0, 3).map((v) => Math.round(clamp01(v) * 255)).join(",")},${a})`;

// ---------------------------------------------------------------- sending

let sendScheduled = false;
// The built-in presets' names: an edited preset is no longer that preset (the viewer's preset
// menu then shows "custom").
const PRESET_NAMES = new Set([...document.querySelectorAll("#preset option")].map((o) => o.value).filter(Boolean));
/** Sends the function after an edit; `keepName` for one loaded as it is (a saved function). */
function sendTf(keepName = false) {
  if (tf && !keepName && PRESET_NAMES.has(tf.name)) tf.name = "custom";
  if (sendScheduled) return;
  sendScheduled = true;
  const go = () => {
    if (!sendScheduled) return;
    sendScheduled = false;
    if (!socket || !tf) return;
    if (tf.widgets.length) tf.gradient_max = Math.max(gradLimit(), 1e-9);
    socket.send({ type: "set-tf", tf });
    sent += 1;
  };
  requestAnimationFrame(go);
  setTimeout(go, 40);
}

// ---------------------------------------------------------------- geometry

function domain() {
  return tf ? tf.domain : [0, 1];
}
function gradMax() {
  return histo ? histo.gmax : tf ? tf.gradient_max : 1;
}
function gradMin() {
  return histo ? histo.gmin : 0;
}
/** The largest gradient a widget may reach: the data's, or the axis's when that is larger. */
function gradLimit() {
  return Math.max(gradFull || 0, gradMax());
}
const vToX = (v, W) => ((v - domain()[0]) / (domain()[1] - domain()[0] || 1)) * W;
const xToV = (x, W) => domain()[0] + (x / W) * (domain()[1] - domain()[0]);
const gSpan = () => gradMax() - gradMin() || 1;
const gToY = (g, H) => H - ((g - gradMin()) / gSpan()) * H;
const yToG = (y, H) => gradMin() + ((H - y) / H) * gSpan();

function widgetRect(w, W, H) {
  const x0 = vToX(w.value_range[0], W);
  const x1 = vToX(w.value_range[1], W);
  const y0 = gToY(w.gradient_range[1], H);
  const y1 = gToY(w.gradient_range[0], H);
  return { x0, x1, y0, y1 };
}

// ---------------------------------------------------------------- drawing

let histImage = null; // offscreen canvas with the histogram
function buildHistImage() {
  if (!histo) return;
  const { vbins, gbins, log } = histo;
  const off = document.createElement("canvas");
  off.width = vbins;
  off.height = gbins;
  const img = new ImageData(vbins, gbins);
  let max = 0;
  for (const v of log) max = Math.max(max, v);
  for (let g = 0; g < gbins; g++) {
    for (let v = 0; v < vbins; v++) {
      const t = max > 0 ? log[g * vbins + v] / max : 0;
      const o = ((gbins - 1 - g) * vbins + v) * 4;
      img.data[o] = 255 * Math.pow(t, 0.9) * 0.75;
      img.data[o + 1] = 255 * Math.pow(t, 0.7) * 0.85;
      img.data[o + 2] = 255 * Math.pow(t, 0.5);
      img.data[o + 3] = 255;
    }
  }
  off.getContext("2d").putImageData(img, 0, 0);
  histImage = off;
}

function drawHist() {
  const [W, H, dpr] = fitCanvas(hist);
  const g = hist.getContext("2d");
  g.fillStyle = "#000";
  g.fillRect(0, 0, W, H);
  if (histImage && histo) {
    // The histogram spans [vmin, vmax] × [gmin, gmax]; place it in the editor's axes.
    const x0 = vToX(histo.vmin, W);
    const x1 = vToX(histo.vmax, W);
    const y0 = gToY(histo.gmax, H);
    const y1 = gToY(histo.gmin, H);
    g.imageSmoothingEnabled = true;
    g.drawImage(histImage, x0, y0, x1 - x0, y1 - y0);
  }
  if (!tf) return;
  tf.widgets.forEach((w, i) => {
    const r = widgetRect(w, W, H);
    const grad = g.createLinearGradient(r.x0, 0, r.x1, 0);
    const a = w.opacity * 0.7;
    const stops = {
      constant: [a, a, a],
      "ramp-up": [0, a / 2, a],
      "ramp-down": [a, a / 2, 0],
      tent: [0, a, 0],
    }[w.profile || "constant"];
    grad.addColorStop(0, css(w.color, stops[0]));
    grad.addColorStop(0.5, css(w.color, stops[1]));
    grad.addColorStop(1, css(w.color, stops[2]));
    g.fillStyle = grad;
    g.fillRect(r.x0, r.y0, r.x1 - r.x0, r.y1 - r.y0);
    g.lineWidth = (i === selected ? 2 : 1) * dpr;
    g.strokeStyle = i === selected ? "#fff" : "rgba(255,255,255,0.6)";
    g.strokeRect(r.x0, r.y0, r.x1 - r.x0, r.y1 - r.y0);
    // Top bar (move) and corner ball (resize).
    g.fillStyle = css(w.color, 0.9);
    g.fillRect(r.x0, r.y0, r.x1 - r.x0, 8 * dpr);
    g.beginPath();
    g.arc(r.x1, r.y1, 6 * dpr, 0, 2 * Math.PI);
    g.fillStyle = "#fff";
    g.fill();
    g.strokeStyle = "#000";
    g.stroke();
  });
  drawAxes(g, W, H, dpr);
}

/** Round tick values covering [lo, hi]: about `n` of them at 1, 2 or 5 × 10^k apart. */
export function ticks(lo, hi, n) {
  const span = hi - lo;
  if (!(span > 0) || !Number.isFinite(span)) return [lo];
  const p = 10 ** Math.floor(Math.log10(span / n));
  // The 1-2-5 step whose tick count is nearest `n`.
  const steps = [1, 2, 5, 10, 20].map((m) => m * p);
  const step = steps.reduce((a, b) => (Math.abs(span / b - n) < Math.abs(span / a - n) ? b : a));
  const out = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi + step * 1e-9; v += step) out.push(Number(v.toPrecision(12)));
  return out;
}

/** The histogram's axes: value ticks along the bottom, gradient-magnitude ticks up the left,
 * labelled in data units (the test hook's `axes()` lists them). */
function drawAxes(g, W, H, dpr) {
  const [d0, d1] = domain();
  const vt = ticks(d0, d1, 6);
  const gt = ticks(gradMin(), gradMax(), 4);
  g.font = `${10 * dpr}px ui-monospace, monospace`;
  g.fillStyle = "rgba(255, 255, 255, 0.85)";
  g.strokeStyle = "rgba(255, 255, 255, 0.5)";
  g.lineWidth = 1 * dpr;
  const lab = (v) => String(Number(v.toPrecision(4)));
  for (const v of vt) {
    const x = vToX(v, W);
    g.beginPath();
    g.moveTo(x, H);
    g.lineTo(x, H - 5 * dpr);
    g.stroke();
    const t = lab(v);
    const tw = g.measureText(t).width;
    g.fillText(t, Math.min(W - tw, Math.max(0, x - tw / 2)), H - 7 * dpr);
  }
  for (const v of gt) {
    const y = gToY(v, H);
    g.beginPath();
    g.moveTo(0, y);
    g.lineTo(5 * dpr, y);
    g.stroke();
    g.fillText(lab(v), 7 * dpr, Math.max(10 * dpr, Math.min(H - 18 * dpr, y + 4 * dpr)));
  }
  axes = { value: vt, gradient: gt };
}

function drawBar() {
  const [W, H] = fitCanvas(bar);
  const g = bar.getContext("2d");
  const img = g.createImageData(W, H);
  for (let x = 0; x < W; x++) {
    const c = eval1d(xToV(x + 0.5, W));
    // Composited over a checker-free dark background.
    for (let y = 0; y < H; y++) {
      const o = (y * W + x) * 4;
      const bg = ((Math.floor(x / 8) + Math.floor(y / 8)) % 2) * 40 + 30;
      for (let k = 0; k < 3; k++) img.data[o + k] = c[k] * 255 * c[3] + bg * (1 - c[3]);
      img.data[o + 3] = 255;
    }
  }
  g.putImageData(img, 0, 0);
}

const eval1d = (v) => evalPoints(tf, v);

function draw1d() {
  const [W, H, dpr] = fitCanvas(one);
  const g = one.getContext("2d");
  g.fillStyle = "#000";
  g.fillRect(0, 0, W, H);
  if (histo) {
    // The value histogram (sum of the 2D rows), log scaled, as a faint background.
    const col = new Float64Array(histo.vbins);
    let max = 0;
    for (let gb = 0; gb < histo.gbins; gb++)
      for (let v = 0; v < histo.vbins; v++) col[v] += Math.expm1(histo.log[gb * histo.vbins + v]);
    for (let v = 0; v < histo.vbins; v++) max = Math.max(max, Math.log1p(col[v]));
    g.fillStyle = "rgba(120,140,170,0.35)";
    const bw = (vToX(histo.vmax, W) - vToX(histo.vmin, W)) / histo.vbins;
    for (let v = 0; v < histo.vbins; v++) {
      const h = max > 0 ? (Math.log1p(col[v]) / max) * H : 0;
      g.fillRect(vToX(histo.vmin, W) + v * bw, H - h, Math.ceil(bw), h);
    }
  }
  if (!tf) return;
  const p = tf.points;
  g.strokeStyle = "#fff";
  g.lineWidth = dpr;
  g.beginPath();
  p.forEach((c, i) => {
    const x = vToX(c.value, W);
    const y = H - c.rgba[3] * H;
    if (i === 0) g.moveTo(x, y);
    else g.lineTo(x, y);
  });
  g.stroke();
  p.forEach((c, i) => {
    g.beginPath();
    g.arc(vToX(c.value, W), H - c.rgba[3] * H, (i === selectedPoint ? 6 : 4.5) * dpr, 0, 2 * Math.PI);
    g.fillStyle = css(c.rgba, 1);
    g.fill();
    g.strokeStyle = i === selectedPoint ? "#fff" : "#888";
    g.stroke();
  });
}

function redraw() {
  drawHist();
  drawBar();
  draw1d();
  reflectSelection();
}

function reflectSelection() {
  const w = tf && tf.widgets[selected];
  $("widget-info").textContent = w
    ? `#${selected + 1}: values ${w.value_range[0].toPrecision(4)}–${w.value_range[1].toPrecision(4)}, ` +
      `gradients ${w.gradient_range[0].toPrecision(3)}–${w.gradient_range[1].toPrecision(3)}`
    : "none selected";
  if (w) {
    $("w-color").value = hex(w.color);
    $("w-opacity").value = w.opacity;
    $("w-opacity-out").value = Number(w.opacity).toFixed(2);
    $("w-profile").value = w.profile || "constant";
  }
  const p = tf && tf.points[selectedPoint];
  if (p) $("p-color").value = hex(p.rgba);
}

// ---------------------------------------------------------------- widgets

function addWidget(w = {}) {
  if (!tf) return;
  const [d0, d1] = domain();
  const nw = {
    value_range: w.value_range || [d0 + (d1 - d0) * 0.4, d0 + (d1 - d0) * 0.6],
    gradient_range: w.gradient_range || [gradMin(), gradMax()],
    color: w.color || [1, 0.3, 0.1],
    opacity: w.opacity ?? 0.5,
    profile: w.profile || "constant",
  };
  tf.widgets.push(nw);
  selected = tf.widgets.length - 1;
  redraw();
  sendTf();
}

function hitWidget(x, y, W, H, dpr) {
  for (let i = tf.widgets.length - 1; i >= 0; i--) {
    const r = widgetRect(tf.widgets[i], W, H);
    if (Math.hypot(x - r.x1, y - r.y1) <= 9 * dpr) return [i, "resize"];
    if (x >= r.x0 && x <= r.x1 && y >= r.y0 && y <= r.y0 + 8 * dpr) return [i, "move"];
    if (x >= r.x0 && x <= r.x1 && y >= r.y0 && y <= r.y1) return [i, "color"];
  }
  return [-1, null];
}

hist.addEventListener("pointerdown", (e) => {
  if (!tf) return;
  const [x, y, dpr] = devicePos(e, hist);
  const [W, H] = [hist.width, hist.height];
  const [i, what] = hitWidget(x, y, W, H, dpr);
  selected = i;
  if (i >= 0) {
    hist.setPointerCapture(e.pointerId);
    const w = tf.widgets[i];
    drag = { kind: what, i, x, y, w: JSON.parse(JSON.stringify(w)), hsl: rgbToHsl(w.color) };
  }
  redraw();
});

hist.addEventListener("pointermove", (e) => {
  if (!drag || !tf || drag.kind === "point") return;
  const [x, y] = devicePos(e, hist);
  const [W, H] = [hist.width, hist.height];
  const w = tf.widgets[drag.i];
  if (!w) return;
  const dv = xToV(x, W) - xToV(drag.x, W);
  const dg = yToG(y, H) - yToG(drag.y, H);
  const o = drag.w;
  const [d0, d1] = domain();
  const G = gradLimit();
  if (drag.kind === "move") {
    const wv = o.value_range[1] - o.value_range[0];
    const wg = o.gradient_range[1] - o.gradient_range[0];
    const v0 = Math.max(d0, Math.min(d1 - wv, o.value_range[0] + dv));
    const g0 = Math.max(0, Math.min(G - wg, o.gradient_range[0] + dg));
    w.value_range = [v0, v0 + wv];
    w.gradient_range = [g0, g0 + wg];
  } else if (drag.kind === "resize") {
    // The ball is the high-value, low-gradient corner.
    const minW = (d1 - d0) / 256;
    w.value_range = [o.value_range[0], Math.max(o.value_range[0] + minW, Math.min(d1, o.value_range[1] + dv))];
    w.gradient_range = [Math.max(0, Math.min(o.gradient_range[1] - G / 256, o.gradient_range[0] + dg)), o.gradient_range[1]];
  } else {
    const fx = (x - drag.x) / W;
    const fy = -(y - drag.y) / H;
    let [h, s, l] = drag.hsl;
    if (e.altKey) {
      w.opacity = clamp01(o.opacity + fy);
    } else if (e.shiftKey) {
      s = clamp01(s + fy);
      w.color = hslToRgb([h, s, l]);
    } else {
      h = (((h + fx) % 1) + 1) % 1;
      l = clamp01(l + fy);
      // A grey widget has no hue to turn: give it full saturation when dragged sideways.
      if (s === 0 && Math.abs(fx) > 0.01) s = 1;
      w.color = hslToRgb([h, s, l]);
    }
  }
  redraw();
  sendTf();
});

const endDrag = () => {
  if (drag) sendTf();
  drag = null;
};
hist.addEventListener("pointerup", endDrag);
hist.addEventListener("pointercancel", endDrag);
hist.addEventListener("dblclick", (e) => {
  if (!tf) return;
  const [x, y, dpr] = devicePos(e, hist);
  const [W, H] = [hist.width, hist.height];
  if (hitWidget(x, y, W, H, dpr)[0] >= 0) return;
  const [d0, d1] = domain();
  const v = xToV(x, W);
  const g = yToG(y, H);
  const hw = (d1 - d0) / 20;
  const hg = gSpan() / 6;
  addWidget({ value_range: [Math.max(d0, v - hw), Math.min(d1, v + hw)], gradient_range: [Math.max(0, g - hg), Math.min(gradLimit(), g + hg)] });
});

$("add-widget").addEventListener("click", () => addWidget());
$("del-widget").addEventListener("click", () => {
  if (!tf || selected < 0) return;
  tf.widgets.splice(selected, 1);
  selected = -1;
  redraw();
  sendTf();
});
// The selected widget's colour, opacity and profile controls.
for (const [id, event, set] of [
  ["w-color", "input", (w, v) => (w.color = unhex(v))],
  ["w-opacity", "input", (w, v) => (w.opacity = parseFloat(v))],
  ["w-profile", "change", (w, v) => (w.profile = v)],
]) {
  $(id).addEventListener(event, () => {
    const w = tf && tf.widgets[selected];
    if (!w) return;
    set(w, $(id).value);
    $("w-opacity-out").value = Number(w.opacity).toFixed(2);
    redraw();
    sendTf();
  });
}

// ---------------------------------------------------------------- 1D editor

function hitPoint(x, y, W, H, dpr) {
  if (!tf) return -1;
  for (let i = tf.points.length - 1; i >= 0; i--) {
    const c = tf.points[i];
    if (Math.hypot(x - vToX(c.value, W), y - (H - c.rgba[3] * H)) <= 8 * dpr) return i;
  }
  return -1;
}

function sortPoints() {
  const p = tf.points[selectedPoint];
  tf.points.sort((a, b) => a.value - b.value);
  selectedPoint = tf.points.indexOf(p);
}

one.addEventListener("pointerdown", (e) => {
  if (!tf) return;
  const [x, y, dpr] = devicePos(e, one);
  const [W, H] = [one.width, one.height];
  let i = hitPoint(x, y, W, H, dpr);
  if (i < 0) {
    const v = xToV(x, W);
    const c = eval1d(v);
    const rgba = tf.points.length ? [c[0], c[1], c[2], clamp01(1 - y / H)] : [1, 1, 1, clamp01(1 - y / H)];
    tf.points.push({ value: v, rgba });
    selectedPoint = tf.points.length - 1;
    sortPoints();
    i = selectedPoint;
    sendTf();
  }
  selectedPoint = i;
  one.setPointerCapture(e.pointerId);
  drag = { kind: "point" };
  redraw();
});
one.addEventListener("pointermove", (e) => {
  if (!drag || drag.kind !== "point" || !tf) return;
  const p = tf.points[selectedPoint];
  if (!p) return;
  const [x, y] = devicePos(e, one);
  const [W, H] = [one.width, one.height];
  const [d0, d1] = domain();
  p.value = Math.max(d0, Math.min(d1, xToV(x, W)));
  p.rgba[3] = clamp01(1 - y / H);
  sortPoints();
  redraw();
  sendTf();
});
one.addEventListener("pointerup", endDrag);
one.addEventListener("dblclick", (e) => {
  if (!tf) return;
  const [x, y, dpr] = devicePos(e, one);
  const i = hitPoint(x, y, one.width, one.height, dpr);
  if (i >= 0) {
    tf.points.splice(i, 1);
    selectedPoint = -1;
    redraw();
    sendTf();
  }
});
$("p-color").addEventListener("input", () => {
  const p = tf && tf.points[selectedPoint];
  if (!p) return;
  const c = unhex($("p-color").value);
  p.rgba = [c[0], c[1], c[2], p.rgba[3]];
  redraw();
  sendTf();
});
$("clear-1d").addEventListener("click", () => {
  if (!tf) return;
  tf.points = [];
  selectedPoint = -1;
  redraw();
  sendTf();
});

// ---------------------------------------------------------------- presets, save, load

$("preset").addEventListener("change", () => {
  const p = $("preset").value;
  $("preset").value = "";
  if (p && socket) socket.send({ type: "set-preset", preset: p });
});

async function refreshSaved() {
  try {
    const j = await apiJson("/api/tf");
    const sel = $("load-name");
    sel.innerHTML = "";
    for (const n of j.saved || []) {
      const o = document.createElement("option");
      o.value = o.textContent = n;
      sel.appendChild(o);
    }
  } catch (e) {
    statusEl.textContent = e.message;
  }
}

$("save").addEventListener("click", async () => {
  const name = $("save-name").value.trim();
  if (!name || !tf) return;
  try {
    await api(`/api/tf/${encodeURIComponent(name)}`, {
      method: "PUT",
      headers: { "Content-Type": "application/json" },
      body: JSON.stringify({ ...tf, name }),
    });
    statusEl.textContent = `saved ${name}`;
    refreshSaved();
  } catch (e) {
    statusEl.textContent = e.message;
  }
});

$("load").addEventListener("click", async () => {
  const name = $("load-name").value;
  if (!name || !state) return;
  try {
    const t = await apiJson(`/api/tf/${encodeURIComponent(name)}?dataset=${encodeURIComponent(state.dataset)}`);
    tf = t;
    selected = selectedPoint = -1;
    redraw();
    sendTf(true);
    statusEl.textContent = `loaded ${name}`;
  } catch (e) {
    statusEl.textContent = e.message;
  }
});

$("follow-lens").addEventListener("change", () => {
  socket?.send({ type: "set-histogram-follows-lens", enabled: $("follow-lens").checked });
});

// ---------------------------------------------------------------- histogram

/** The gradient range asked for in the axis controls, or null for the data's whole range. */
function gradRange() {
  const lo = parseFloat($("g-min").value);
  const hi = parseFloat($("g-max").value);
  if (!Number.isFinite(hi) || hi <= (Number.isFinite(lo) ? lo : 0)) return null;
  return [Number.isFinite(lo) && lo > 0 ? lo : 0, hi];
}

/** Loads the histogram the editor should show now (one request in flight, the newest waiting). */
function loadHistogram() {
  if (!state || !sceneId) return;
  const follow = state.histogram_follows_lens && !!state.lens;
  const g = gradRange();
  const [d0, d1] = state.tf.domain;
  const key = JSON.stringify([state.dataset, state.t, d0, d1, follow ? state.lens : null, g]);
  if (key === histoKey) return;
  histoKey = key;
  let q = `bins=256&gbins=128&source=${follow ? "lens" : "dataset"}`;
  if (g) q += `&gmin=${g[0]}&gmax=${g[1]}`;
  fetchHistogram({ key, q, ranged: !!g });
}

/** Fetches one histogram (the newest request: one in flight, the newest waiting). */
const fetchHistogram = newestWins(async (w) => {
  try {
    const h = await apiJson(`${scenePath(sceneId, "histogram")}?${w.q}`);
    const log = new Float32Array(h.counts.length);
    for (let i = 0; i < log.length; i++) log[i] = Math.log1p(h.counts[i]);
    histo = {
      vmin: h.value_min, vmax: h.value_max, gmin: h.grad_min, gmax: h.grad_max,
      vbins: h.value_bins, gbins: h.grad_bins, log,
      source: h.selection.source, region: h.selection.region, level: h.selection.level, lens: h.selection.lens,
      time: h.selection.time,
    };
    if (!w.ranged) gradFull = h.grad_max;
    histLoads += 1;
    showHistSource();
    buildHistImage();
    redraw();
  } catch (e) {
    if (histoKey === w.key) histoKey = "";
    statusEl.textContent = e.message;
  }
});

function showHistSource() {
  if (!histo) return;
  // The scene's time step, for a series (the histogram follows it).
  const t = state && state.time_steps > 1 && histo.time != null ? ` · t ${histo.time}` : "";
  $("hist-source").textContent =
    histo.source === "lens" ? `lens ${histo.region}${t} · level ${histo.level}` : `dataset${t} · level ${histo.level}`;
}

for (const id of ["g-min", "g-max"]) $(id).addEventListener("change", loadHistogram);
$("g-auto").addEventListener("click", () => {
  $("g-min").value = "";
  $("g-max").value = "";
  loadHistogram();
});

function onLensHistogram(m) {
  // Pushed by the server to a viewer's socket; the editor fetches its own (with its axis range).
  if (!state || !state.histogram_follows_lens || gradRange()) return;
  histo = {
    vmin: m.value_range[0], vmax: m.value_range[1], gmin: m.grad_range[0], gmax: m.grad_range[1],
    vbins: m.value_bins, gbins: m.grad_bins, log: Float32Array.from(m.log_counts),
    source: "lens", region: `${m.region.min.join(",")}:${m.region.max.join(",")}`, level: histo ? histo.level : "?",
  };
  buildHistImage();
  redraw();
}

// ---------------------------------------------------------------- scene

function onState(st, msg) {
  state = st;
  $("follow-lens").checked = st.histogram_follows_lens;
  // Our own edits come back as state: keep the local copy while dragging.
  const mine = socket.mine(msg) && msg.cause === "set-tf";
  if (!drag && !mine) {
    tf = JSON.parse(JSON.stringify(st.tf));
    tf.points = tf.points || [];
    tf.widgets = tf.widgets || [];
    if (selected >= tf.widgets.length) selected = -1;
    if (selectedPoint >= tf.points.length) selectedPoint = -1;
  }
  loadHistogram();
  redraw();
}

/** Without a scene in the link: the scenes to attach to (the newest first), or a new scene when
 * there is none. Resolves to the chosen scene's id. */
async function chooseScene() {
  const scenes = await apiJson("/api/scenes");
  if (!scenes.length) return (await openScene()).id;
  const sel = $("scene-choice");
  sel.innerHTML = "";
  for (const sc of [...scenes].reverse()) {
    const o = document.createElement("option");
    o.value = sc.id;
    o.textContent = `${sc.id}: ${sc.dataset}${sc.clients ? ` (${sc.clients} attached)` : ""}`;
    sel.appendChild(o);
  }
  const o = document.createElement("option");
  o.value = "";
  o.textContent = "a new scene";
  sel.appendChild(o);
  $("scene-pick").hidden = false;
  statusEl.textContent = "choose the scene whose transfer function to edit";
  return new Promise((resolve) => {
    $("scene-attach").addEventListener("click", async () => {
      $("scene-pick").hidden = true;
      statusEl.textContent = "";
      if (sel.value) {
        rememberScene(sel.value);
        resolve(sel.value);
      } else resolve((await openScene()).id);
    }, { once: true });
  });
}

async function main() {
  try {
    let id;
    if (param("scene") || param("copy")) {
      const opened = await openScene();
      id = opened.id;
      if (opened.notice) statusEl.textContent = opened.notice;
    } else {
      id = await chooseScene();
    }
    sceneId = id;
    $("scene-id").textContent = "scene " + id;
    $("open-viewer").href = pageLink("index.html");
    socket = new SceneSocket(id, {
      onState,
      onLensHistogram,
      onError: (m) => (statusEl.textContent = m),
    });
    refreshSaved();
  } catch (e) {
    statusEl.textContent = e.message;
  }
}

for (const c of [hist, one, bar]) new ResizeObserver(redraw).observe(c);
main();
