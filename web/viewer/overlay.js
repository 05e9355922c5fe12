// What is drawn over the 3D view (the overlay canvas): the outline of each clip plane where it
// cuts the volume box (the selected one highlighted while the clip panel is open, planes that
// are off dashed), the probe's marker (pink when pinned), the axes marker (bottom left: the
// data axes x, y, z as the camera sees them, each labelled with the anatomical or world
// direction its positive end points to when the dataset says) and the scale bar (bottom right:
// a round length in the dataset's units at the depth of the camera's target); both above the
// time bar when it shows. Projected through
// the scene's camera onto the virtual frame (view.js) and cropped to this canvas's part of it.
// Store part `marks`: {scale: {length, unit, px}, axes: [{axis, label, dx, dy}]} for the tests.

import { basis, cross, dot, norm, project, sub3 } from "../lib/camera.js";
import { fitCanvas } from "../lib/dom.js";
import { planeGeom, volumeBox } from "./clip.js";
import { axisRuns, shortUnit } from "./info.js";
import { fromFrame, frameAspect } from "./view.js";

/** The polygon where a plane {point, normal} cuts the box [0, size] (world points, in order), or []. */
function planePolygon(g, size) {
  const pts = [];
  const corner = (i) => [i & 1 ? size[0] : 0, i & 2 ? size[1] : 0, i & 4 ? size[2] : 0];
  const f = (p) => dot(sub3(p, g.point), g.normal);
  for (let i = 0; i < 8; i++)
    for (const bit of [1, 2, 4]) {
      if (i & bit) continue;
      const a = corner(i);
      const b = corner(i | bit);
      const fa = f(a);
      const fb = f(b);
      if ((fa < 0) !== (fb < 0) && fa !== fb) {
        const t = fa / (fa - fb);
        pts.push([0, 1, 2].map((k) => a[k] + (b[k] - a[k]) * t));
      }
    }
  if (pts.length < 3) return [];
  const c = [0, 1, 2].map((k) => pts.reduce((s, p) => s + p[k], 0) / pts.length);
  const n = norm(g.normal);
  const e1 = norm(sub3(pts[0], c)) || [1, 0, 0];
  const e2 = cross(n, e1);
  return pts
    .map((p) => ({ p, a: Math.atan2(dot(sub3(p, c), e2), dot(sub3(p, c), e1)) }))
    .sort((x, y) => x.a - y.a)
    .map((x) => x.p);
}

/** The largest 1, 2 or 5 × 10^k not above `v`. */
function roundLength(v) {
  const p = 10 ** Math.floor(Math.log10(v));
  return [5, 2, 1].map((m) => m * p).find((x) => x <= v) || p;
}

/** The scale bar: a round length whose bar is at most `maxPx` long, at the target's depth. */
function scaleBar(st, b, info, toPx, maxPx) {
  const t = st.camera.target;
  const { half } = volumeBox(st);
  const p0 = toPx(t);
  const p1 = toPx(t.map((v, k) => v + b.right[k] * half));
  if (!p0 || !p1) return null;
  const perUnit = Math.hypot(p1[0] - p0[0], p1[1] - p0[1]) / half;
  if (!(perUnit > 0) || !Number.isFinite(perUnit)) return null;
  const length = roundLength(maxPx / perUnit);
  const units = (info && info.space && info.space.units) || [];
  const u = units[0];
  return { length, unit: shortUnit(u) || "units", px: length * perUnit };
}

/** The data axes as the camera sees them: screen directions (y down), longest 1. */
function axesMarker(b, info) {
  const sp = info && info.space;
  const frame = (sp && sp.frame) || "unspecified";
  const dirs = (sp && sp.directions) || [[1, 0, 0], [0, 1, 0], [0, 0, 1]];
  return [0, 1, 2].map((a) => {
    const e = [0, 0, 0];
    e[a] = 1;
    const runs = axisRuns(dirs[a], frame).replace(" (oblique)", "");
    const end = frame === "unspecified" ? "" : runs.slice(-1);
    return { axis: "xyz"[a], label: end ? `${"xyz"[a]} ${end}` : "xyz"[a], dx: dot(e, b.right), dy: -dot(e, b.up) };
  });
}

export function setupOverlay(store, overlay) {
  function drawMarks(g, st, b, W, H0, dpr, toPx) {
    const info = store.get().info;
    // Above the time bar when it shows (it floats at the bottom of the 3D view; playback.js).
    const lift = parseFloat(getComputedStyle(overlay).getPropertyValue("--below-time-bar")) || 0;
    const H = H0 - lift * dpr;
    const axes = axesMarker(b, info);
    const scale = scaleBar(st, b, info, toPx, 140 * dpr);
    const font = `${11 * dpr}px ui-monospace, monospace`;
    g.font = font;
    g.lineWidth = 2 * dpr;
    // Axes marker: from a centre 44 px in from the bottom-left corner, 30 px long.
    const cx = 44 * dpr;
    const cy = H - 44 * dpr;
    const len = 30 * dpr;
    const colours = { x: "#ff6b6b", y: "#6bdc6b", z: "#6ba8ff" };
    // The axis pointing most away from the viewer is drawn first.
    const order = [...axes].sort((p, q) => Math.hypot(p.dx, p.dy) - Math.hypot(q.dx, q.dy));
    for (const a of order) {
      g.strokeStyle = colours[a.axis];
      g.fillStyle = colours[a.axis];
      g.beginPath();
      g.moveTo(cx, cy);
      g.lineTo(cx + a.dx * len, cy + a.dy * len);
      g.stroke();
      g.fillText(a.label, cx + a.dx * (len + 6 * dpr) - 4 * dpr, cy + a.dy * (len + 6 * dpr) + 4 * dpr);
    }
    if (scale) {
      const x1 = W - 16 * dpr;
      const x0 = x1 - scale.px;
      const y = H - 18 * dpr;
      g.strokeStyle = "rgba(255, 255, 255, 0.9)";
      g.fillStyle = "rgba(255, 255, 255, 0.9)";
      g.beginPath();
      g.moveTo(x0, y - 5 * dpr);
      g.lineTo(x0, y);
      g.lineTo(x1, y);
      g.lineTo(x1, y - 5 * dpr);
      g.stroke();
      const text = `${scale.length} ${scale.unit}`;
      g.fillText(text, (x0 + x1) / 2 - g.measureText(text).width / 2, y - 7 * dpr);
    }
    const marks = { scale, axes };
    if (JSON.stringify(marks) !== JSON.stringify(store.get().marks)) store.set({ marks });
  }

  function draw() {
    const [W, H, dpr] = fitCanvas(overlay);
    const g = overlay.getContext("2d");
    g.clearRect(0, 0, W, H);
    const { scene: st, view, clip, probe } = store.get();
    if (!st || !view) return;
    const b = basis(st.camera);
    if (!b) return;
    const aspect = frameAspect(view, W / Math.max(1, H));
    const toPx = (p) => {
      const f = project(st.camera, b, aspect, p);
      if (!f) return null;
      const [x, y] = fromFrame(view, ...f);
      return [x * W, y * H];
    };
    // A wall's tiles show the picture alone (one marker per tile would repeat it).
    if (!view.tile) drawMarks(g, st, b, W, H, dpr, toPx);
    const { size } = volumeBox(st);
    (clip ? clip.planes : []).forEach((pl, i) => {
      if (!pl.on && i !== clip.sel) return;
      const poly = planePolygon(planeGeom(st, pl), size);
      if (!poly.length) return;
      const pts = poly.map((p) => project(st.camera, b, aspect, p));
      if (pts.some((p) => !p)) return;
      g.beginPath();
      pts.forEach((p, k) => {
        const [x, y] = fromFrame(view, ...p);
        if (k) g.lineTo(x * W, y * H);
        else g.moveTo(x * W, y * H);
      });
      g.closePath();
      const selected = i === clip.sel && clip.panelOpen;
      g.fillStyle = selected ? "rgba(255, 204, 51, 0.10)" : "rgba(120, 200, 255, 0.06)";
      g.fill();
      g.setLineDash(pl.on ? [] : [6 * dpr, 4 * dpr]);
      g.lineWidth = (selected ? 2 : 1.25) * dpr;
      g.strokeStyle = selected ? "rgba(255, 204, 51, 0.95)" : "rgba(120, 200, 255, 0.8)";
      g.stroke();
      g.setLineDash([]);
    });
    if (probe && probe.marker && probe.result && probe.result.hit) {
      const [fx, fy] = probe.marker;
      g.strokeStyle = probe.pinned ? "#ff5c8a" : "rgba(255,255,255,0.9)";
      g.lineWidth = 1.5 * dpr;
      g.beginPath();
      g.arc(fx * W, fy * H, 6 * dpr, 0, 2 * Math.PI);
      g.moveTo(fx * W - 10 * dpr, fy * H);
      g.lineTo(fx * W - 3 * dpr, fy * H);
      g.moveTo(fx * W + 3 * dpr, fy * H);
      g.lineTo(fx * W + 10 * dpr, fy * H);
      g.stroke();
    }
  }
  store.subscribe(["scene", "view", "clip", "probe", "frame", "info"], draw);
  new ResizeObserver(draw).observe(overlay);
}
