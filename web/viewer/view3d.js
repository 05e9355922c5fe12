// The 3D view's mouse and touch input: drag = trackball rotate, right / middle / shift-drag =
// pan, ctrl- or alt-drag = move the lens (it follows the pointer in the view plane through its
// centre), wheel or two-finger pinch = zoom (a pinch also pans), hover = probe, click or tap =
// pin the probe. Rotations, pans and zooms accumulate between flushes of the outbox (one event of
// each per animation frame). Positions are taken in the virtual frame (view.js), so a wall
// tile's drag turns the whole frame's camera as the same drag on the whole frame would.

import { basis, dot, sub3 } from "../lib/camera.js";
import { boxFraction } from "../lib/dom.js";
import { frameAspect, frameSize, toFrame } from "./view.js";

/** `probe` is the probe feature (probe.js). */
export function setupView3d(store, outbox, canvas, probe) {
  const pending = { rotate: null, pan: null, zoom: 1, lens: [0, 0, 0] }; // lens: level-0 voxels
  const view = () => store.get().view || { width: 1, height: 1 };
  outbox.addProducer(() => {
    const out = [];
    if (pending.rotate) {
      const { from, to } = pending.rotate;
      if (from[0] !== to[0] || from[1] !== to[1]) out.push({ type: "rotate", from, to });
      pending.rotate = null;
    }
    if (pending.pan) {
      const aspect = frameAspect(view(), canvas.clientWidth / Math.max(1, canvas.clientHeight));
      out.push({ type: "pan", dx: pending.pan[0], dy: pending.pan[1], aspect });
      pending.pan = null;
    }
    if (pending.zoom !== 1) {
      out.push({ type: "zoom", factor: pending.zoom });
      pending.zoom = 1;
    }
    // Whole voxels go; the fractions stay for the next flush (a slow drag still moves it).
    const delta = pending.lens.map(Math.trunc);
    if (delta.some((v) => v !== 0)) {
      out.push({ type: "move-lens", delta });
      pending.lens = pending.lens.map((v, a) => v - delta[a]);
    }
    return out;
  });

  /** Normalized window coordinates of the virtual frame: x right, y up, [-1, 1]. */
  function ndc(e) {
    const [gx, gy] = toFrame(view(), ...boxFraction(e, canvas));
    return [gx * 2 - 1, 1 - gy * 2];
  }

  /** Adds a pan of (dx, dy) fractions of the canvas (y up), as fractions of the virtual frame. */
  function addPan(dx, dy) {
    const v = view();
    const [fw, fh] = frameSize(v);
    if (!pending.pan) pending.pan = [0, 0];
    pending.pan[0] += (dx * v.width) / fw;
    pending.pan[1] += (dy * v.height) / fh;
  }

  /** Adds the lens move that takes its centre from under `from` to under `to` (normalized
   * frame coordinates), in the plane through the centre facing the camera. */
  function addLensMove(from, to) {
    const st = store.get().scene;
    const b = st && st.lens && basis(st.camera);
    if (!b) return;
    const s = [st.spacing.x, st.spacing.y, st.spacing.z];
    const centre = [0, 1, 2].map((a) => ((st.lens.min[a] + st.lens.max[a]) / 2) * s[a]);
    const proj = st.camera.projection || { kind: "perspective", fovy_degrees: 45 };
    // Half the frame's height in world units at the centre's depth.
    const half =
      proj.kind === "orthographic"
        ? proj.height / 2
        : Math.max(1e-9, dot(sub3(centre, st.camera.eye), b.forward)) * Math.tan(((proj.fovy_degrees || 45) * Math.PI) / 360);
    const aspect = frameAspect(view(), canvas.clientWidth / Math.max(1, canvas.clientHeight));
    const right = (to[0] - from[0]) * half * aspect;
    const up = (to[1] - from[1]) * half;
    for (let a = 0; a < 3; a++) pending.lens[a] += (b.right[a] * right + b.up[a] * up) / s[a];
  }
  const wantsLens = (e) => (e.ctrlKey || e.altKey) && !!(store.get().scene && store.get().scene.lens);

  const pointers = new Map(); // pointerId -> {x, y}
  let dragMode = null; // "rotate" | "pan" | "lens" | "pinch"
  let last = null;
  let pinch = null; // {dist, cx, cy}
  let downAt = null; // where the pointer went down (a click probes)

  function pinchGeom() {
    const [a, b] = [...pointers.values()];
    return { dist: Math.hypot(a.x - b.x, a.y - b.y), cx: (a.x + b.x) / 2, cy: (a.y + b.y) / 2 };
  }

  canvas.addEventListener("contextmenu", (e) => e.preventDefault());
  canvas.addEventListener("pointerdown", (e) => {
    canvas.focus();
    canvas.setPointerCapture(e.pointerId);
    pointers.set(e.pointerId, { x: e.clientX, y: e.clientY });
    if (pointers.size === 1) {
      dragMode = e.button === 2 || e.button === 1 || e.shiftKey ? "pan" : wantsLens(e) ? "lens" : "rotate";
      last = e;
      downAt = { x: e.clientX, y: e.clientY, moved: false };
    } else if (pointers.size === 2) {
      dragMode = "pinch";
      pinch = pinchGeom();
      downAt = null;
    }
    canvas.style.cursor = dragMode === "lens" ? "move" : "grabbing";
  });

  canvas.addEventListener("pointermove", (e) => {
    if (!pointers.has(e.pointerId)) {
      // Hovering: probe what is under the pointer (unless a click pinned a probe).
      if (e.pointerType === "mouse" && !store.get().probe.pinned) probe.at(e);
      canvas.style.cursor = wantsLens(e) ? "move" : "";
      return;
    }
    pointers.set(e.pointerId, { x: e.clientX, y: e.clientY });
    if (downAt && Math.hypot(e.clientX - downAt.x, e.clientY - downAt.y) > 4) downAt.moved = true;
    const r = canvas.getBoundingClientRect();
    if (dragMode === "pinch" && pointers.size >= 2) {
      const g = pinchGeom();
      if (pinch.dist > 0 && g.dist > 0) pending.zoom *= g.dist / pinch.dist;
      addPan((g.cx - pinch.cx) / r.width, -(g.cy - pinch.cy) / r.height);
      pinch = g;
      outbox.schedule();
      return;
    }
    if (!last || (downAt && !downAt.moved)) return;
    if (dragMode === "rotate") {
      const from = pending.rotate ? pending.rotate.from : ndc(last);
      pending.rotate = { from, to: ndc(e) };
    } else if (dragMode === "pan") {
      addPan((e.clientX - last.clientX) / r.width, -(e.clientY - last.clientY) / r.height);
    } else if (dragMode === "lens") {
      addLensMove(ndc(last), ndc(e));
    }
    last = e;
    outbox.schedule();
  });

  function endPointer(e) {
    pointers.delete(e.pointerId);
    if (pointers.size === 0) {
      if (e.type === "pointerup" && downAt && !downAt.moved && e.button === 0) probe.at(e, true); // a click (or tap) pins a probe there
      dragMode = null;
      last = null;
      pinch = null;
      downAt = null;
      canvas.style.cursor = "";
      outbox.flush();
    } else if (pointers.size === 1) {
      // From pinch back to one finger: continue as a rotation from here.
      dragMode = "rotate";
      const p = [...pointers.values()][0];
      last = { clientX: p.x, clientY: p.y };
    }
  }
  canvas.addEventListener("pointerup", endPointer);
  canvas.addEventListener("pointercancel", endPointer);

  canvas.addEventListener(
    "wheel",
    (e) => {
      e.preventDefault();
      const unit = e.deltaMode === 1 ? 16 : e.deltaMode === 2 ? 400 : 1;
      pending.zoom *= Math.exp(-(e.deltaY * unit) / 500);
      outbox.schedule();
    },
    { passive: false },
  );
}
