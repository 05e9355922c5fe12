// The colour legend over the 3D view (bottom right, above the scale bar): the scene's transfer
// function along its value domain — colour composited by opacity over dark grey, with the
// opacity as a curve — the value span of each 2D widget as a band in its colour above it, and
// value labels in data units at both ends and the middle. Redrawn whenever the scene's
// transfer function changes (a widget dragged in the editor moves it here).
// Store part `legend`: {domain, labels, widgets: [[lo, hi]]} for the tests.

import { $, fitCanvas } from "../lib/dom.js";
import { evalPoints } from "../lib/tf.js";

/** A label for a data value: up to 4 significant digits. */
function label(v) {
  if (!Number.isFinite(v)) return "—";
  const a = Math.abs(v);
  if (a !== 0 && (a >= 1e5 || a < 1e-3)) return v.toExponential(2);
  return String(Number(v.toPrecision(4)));
}

export function setupLegend(store) {
  const canvas = $("legend");
  let last = null;
  function draw() {
    const { scene: st, view } = store.get();
    // A wall's tiles show the picture alone.
    canvas.hidden = !!(view && view.tile);
    if (!st || canvas.hidden) return;
    const tf = st.tf;
    const key = JSON.stringify(tf);
    if (key === last && canvas.width === Math.round(canvas.clientWidth * (window.devicePixelRatio || 1))) return;
    last = key;
    const [W, H, dpr] = fitCanvas(canvas);
    const g = canvas.getContext("2d");
    g.clearRect(0, 0, W, H);
    const [lo, hi] = tf.domain;
    const span = hi - lo || 1;
    const band = 5 * dpr; // widget bands
    const barTop = band + 2 * dpr;
    const barH = 12 * dpr;
    const img = g.createImageData(W, barH);
    for (let x = 0; x < W; x++) {
      const c = evalPoints(tf, lo + ((x + 0.5) / W) * span);
      for (let y = 0; y < barH; y++) {
        const o = (y * W + x) * 4;
        for (let k = 0; k < 3; k++) img.data[o + k] = c[k] * 255 * c[3] + 40 * (1 - c[3]);
        img.data[o + 3] = 255;
      }
    }
    g.putImageData(img, 0, barTop);
    // The opacity curve over the bar.
    g.strokeStyle = "rgba(255, 255, 255, 0.85)";
    g.lineWidth = 1 * dpr;
    g.beginPath();
    for (let x = 0; x < W; x++) {
      const a = evalPoints(tf, lo + ((x + 0.5) / W) * span)[3];
      const y = barTop + barH - a * barH;
      if (x) g.lineTo(x, y);
      else g.moveTo(x, y);
    }
    g.stroke();
    const widgets = (tf.widgets || []).map((w) => [w.value_range[0], w.value_range[1]]);
    (tf.widgets || []).forEach((w) => {
      const x0 = ((w.value_range[0] - lo) / span) * W;
      const x1 = ((w.value_range[1] - lo) / span) * W;
      g.fillStyle = `rgb(${w.color.map((v) => Math.round(v * 255)).join(",")})`;
      g.fillRect(Math.max(0, x0), 0, Math.max(1, Math.min(W, x1) - Math.max(0, x0)), band);
    });
    const labels = [lo, (lo + hi) / 2, hi].map(label);
    g.fillStyle = "rgba(255, 255, 255, 0.9)";
    g.font = `${10 * dpr}px ui-monospace, monospace`;
    const ty = barTop + barH + 11 * dpr;
    g.fillText(labels[0], 0, ty);
    g.fillText(labels[1], W / 2 - g.measureText(labels[1]).width / 2, ty);
    g.fillText(labels[2], W - g.measureText(labels[2]).width, ty);
    canvas.title = `transfer function ${tf.name || ""} over ${labels[0]} … ${labels[2]} (data units); bands: 2D widgets`;
    store.set({ legend: { domain: [lo, hi], labels, widgets } });
  }
  store.subscribe(["scene", "view"], draw);
  new ResizeObserver(draw).observe(canvas);
}
