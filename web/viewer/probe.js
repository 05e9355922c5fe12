// The probe (GET /api/scenes/{id}/probe): hovering the 3D view probes what the pixel's ray
// reaches through the scene (a click or tap pins it, Esc unpins); hovering a slice panel probes
// the voxel under the pointer. The box shows the level-0 voxel, the physical position, the
// value and which volume and level the ray hit; "iso from probe" (or I) switches to an
// isosurface at the probed value. One request in flight, the newest one waiting (lib/newest.js). Store part
// `probe`: {result, count, marker ([fx, fy] on the canvas of the last 3D hit), pinned}.

import { apiJson, scenePath } from "../lib/api.js";
import { $, boxFraction } from "../lib/dom.js";
import { newestWins } from "../lib/newest.js";
import { frameSize, toFrame } from "./view.js";

function num(v) {
  if (!Number.isFinite(v)) return String(v);
  const a = Math.abs(v);
  return a !== 0 && (a >= 1e5 || a < 1e-3) ? v.toExponential(3) : +v.toPrecision(5) + "";
}

/** `setIsosurface(value)` switches the scene to an isosurface (controls.js). Returns the probe
 * feature: at(pointerEvent, pin), voxel([x, y, z]), unpin(), isoFromProbe(). */
export function setupProbe(store, canvas, setIsosurface) {
  store.set({ probe: { result: null, count: 0, marker: null, pinned: false } });
  const update = (patch) => store.set({ probe: { ...store.get().probe, ...patch } });
  const request = newestWins(async (q) => {
    try {
      const j = await apiJson(`${scenePath(store.get().sceneId, "probe")}?${q.query}`);
      const p = store.get().probe;
      update({ result: j, count: p.count + 1, marker: j.hit ? q.marker : null });
      show(j);
    } catch (e) {
      store.set({ error: e.message });
    }
  });

  function show(j) {
    $("probe-box").hidden = false;
    const pin = store.get().probe.pinned ? "pinned · " : "";
    const text = $("probe-text");
    if (!j.hit) {
      text.textContent = pin + "probe: nothing under the pointer";
      $("iso-from-probe").disabled = true;
      return;
    }
    const where = j.source === "voxel" ? "slice" : `${j.source}, level ${j.level}`;
    text.innerHTML = "";
    for (const l of [`${pin}voxel (${j.voxel.join(", ")})`, `position (${j.world.map(num).join(", ")})`, `value ${num(j.value)}  [${where}]`]) {
      const d = document.createElement("div");
      d.textContent = l;
      text.appendChild(d);
    }
    $("iso-from-probe").disabled = false;
  }

  function isoFromProbe() {
    const p = store.get().probe.result;
    if (p && p.hit && Number.isFinite(p.value)) setIsosurface(p.value);
  }
  $("iso-from-probe").addEventListener("click", isoFromProbe);

  return {
    /** Probes the 3D view under a pointer event (pinning the probe when `pin`). The pixel is
     * the virtual frame's: a wall tile probes the ray of its part of the frame. */
    at(e, pin = false) {
      if (pin) update({ pinned: true });
      const { sceneId, view } = store.get();
      if (!sceneId || !view) return;
      const [fx, fy] = boxFraction(e, canvas);
      if (fx < 0 || fy < 0 || fx > 1 || fy > 1) return;
      const [gx, gy] = toFrame(view, fx, fy);
      const [w, h] = frameSize(view);
      request({ query: `x=${(gx * w).toFixed(1)}&y=${(gy * h).toFixed(1)}&width=${w}&height=${h}`, marker: [fx, fy] });
    },
    /** Probes a level-0 voxel (a slice panel). */
    voxel(p) {
      if (store.get().sceneId) request({ query: `voxel=${p.join(",")}`, marker: null });
    },
    unpin() {
      if (store.get().probe.pinned) update({ pinned: false });
    },
    isoFromProbe,
  };
}
