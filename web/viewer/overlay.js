// What is drawn over the 3D view (the overlay canvas): the outline of each clip plane where it
// cuts the volume box (the selected one highlighted while the clip panel is open, planes that
// are off dashed) and the probe's marker (pink when pinned). Projected through the scene's
// camera onto the virtual frame (view.js) and cropped to this canvas's part of it.

import { basis, cross, dot, norm, project, sub3 } from "../lib/camera.js";
import { fitCanvas } from "../lib/dom.js";
import { planeGeom, volumeBox } from "./clip.js";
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

export function setupOverlay(store, overlay) {
  function draw() {
    const [W, H, dpr] = fitCanvas(overlay);
    const g = overlay.getContext("2d");
    g.clearRect(0, 0, W, H);
    const { scene: st, view, clip, probe } = store.get();
    if (!st || !view) return;
    const b = basis(st.camera);
    if (!b) return;
    const aspect = frameAspect(view, W / Math.max(1, H));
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
  store.subscribe(["scene", "view", "clip", "probe", "frame"], draw);
  new ResizeObserver(draw).observe(overlay);
}
