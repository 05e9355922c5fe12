// The slice panels (axial, coronal, sagittal; GET /api/scenes/{id}/slice): rendered by the
// server at the scene's time step and level, through the scene's transfer function or a gray
// window/level, at the panel's pixel size. One request per panel in flight; a newer wish
// replaces an older one (stale requests are never sent); while the 3D view is behind the scene
// (a roam refining) the panels wait for its refined frame, or 400 ms. Crosshair and lens
// footprint drawn on top; click/drag moves the shared slice point (and probes the voxel), hover
// probes, the wheel steps the panel's own slice (fast steps add up here, ahead of the scene).
// Each panel is laid out by orient.js: for anatomical data in the radiological or neurological
// convention (the select under the slice tools), named by its anatomical plane and lettered
// A/P, L/R, S/I at its edges; the server's image is turned into that layout when drawn.

import { api, scenePath } from "../lib/api.js";
import { $, devicePos, fitCanvas } from "../lib/dom.js";
import { newestWins } from "../lib/newest.js";
import { CONVENTIONS, IMAGE, fromPanel, imageTransform, panelLayout, rasDirections, toPanel } from "./orient.js";

const AXES = { x: 0, y: 1, z: 2 };
const ORDER = ["z", "y", "x"];
const dimsOf = (info) => [info.dims.x, info.dims.y, info.dims.z];
const CONVENTION_KEY = "voltile.slice-convention";

/** `probe` is the probe feature (probe.js). Returns the counters {loads, requests,
 * maxInFlight, inFlight: {x, y, z}} (live). */
export function setupSlices(store, outbox, probe) {
  const canvases = { z: $("slice-z"), y: $("slice-y"), x: $("slice-x") };
  // Per panel: the image shown (bitmap + its key and levels), the key of the request in flight
  // and the panel's request queue (one in flight, the newest waiting).
  const panels = {};
  for (const a of ORDER) panels[a] = { img: null, have: null, inflight: null, level: null, lensLevel: null, submit: newestWins((k) => fetchSlice(a, k)) };
  // How each panel was last laid out (orient.js, plus its rectangle in canvas pixels).
  const layouts = {};
  const counters = { loads: 0, requests: 0, maxInFlight: 0, inFlight: { x: 0, y: 0, z: 0 }, layouts };
  let deferred = false;
  let fallback = null;
  // The slice point as this page last set it (ahead of the scene while its events travel).
  let slicePos = null;
  const ready = () => {
    const { scene, info } = store.get();
    return scene && info && info.name === scene.dataset ? { st: scene, info } : null;
  };

  function current() {
    const s = store.get().scene.slices;
    return slicePos ? slicePos.slice() : [s.x, s.y, s.z];
  }
  function sendSlices(p) {
    slicePos = p.slice();
    outbox.send({ type: "set-slices", slices: { x: p[0], y: p[1], z: p[2], show_in_3d: store.get().scene.slices.show_in_3d } });
  }

  /** Whether the scene's transfer function colours nothing by value alone (only 2D widgets,
   * which need a gradient a slice does not show): its slices would be empty. */
  function twoDOnly(st) {
    const tf = st && st.tf;
    return !!tf && tf.widgets.length > 0 && tf.points.every((p) => p.rgba[3] === 0);
  }

  function colorQuery() {
    const st = store.get().scene;
    const grayForced = $("slice-color").value !== "gray" && twoDOnly(st);
    $("slice-note").hidden = !grayForced;
    if (grayForced) return "color=gray";
    if ($("slice-color").value !== "gray") return "color=tf";
    const w = parseFloat($("wl-window").value);
    const c = parseFloat($("wl-center").value);
    let q = "color=gray";
    if (Number.isFinite(w) && w > 0) q += `&window=${w}`;
    if (Number.isFinite(c)) q += `&center=${c}`;
    return q;
  }

  /** The display convention for anatomical data (the select, kept in localStorage). */
  const conventionSelect = $("slice-convention");
  conventionSelect.value = CONVENTIONS.includes(localStorage.getItem(CONVENTION_KEY)) ? localStorage.getItem(CONVENTION_KEY) : "radiological";

  /** Where a panel draws its slice: the largest rectangle of the slice's physical aspect, and
   * the panel's layout (`L`). */
  function panelRect(axis, info) {
    const c = canvases[axis];
    fitCanvas(c);
    const L = panelLayout(AXES[axis], info.space, conventionSelect.value);
    const d = dimsOf(info);
    const s = [info.spacing.x, info.spacing.y, info.spacing.z];
    const pw = d[L.right.axis] * s[L.right.axis];
    const ph = d[L.down.axis] * s[L.down.axis];
    const k = Math.min(c.width / pw, c.height / ph);
    const w = pw * k;
    const h = ph * k;
    return { x: (c.width - w) / 2, y: (c.height - h) / 2, w, h, L };
  }

  /** What a panel should show now: a key (the image changes when it changes) and the query. */
  function wanted(axis) {
    const r0 = ready();
    if (!r0) return null;
    const { st, info } = r0;
    const r = panelRect(axis, info);
    // The server's image is in the data's own layout (orient.js IMAGE): its columns may be
    // the panel's rows.
    const across = r.L.right.axis === IMAGE[AXES[axis]].u;
    const w = Math.max(1, Math.min(1024, Math.round(across ? r.w : r.h)));
    const h = Math.max(1, Math.min(1024, Math.round(across ? r.h : r.w)));
    const index = st.slices[axis];
    const color = colorQuery();
    const tfPart = color === "color=tf" ? st.tf : null;
    const key = JSON.stringify([st.dataset, st.t, index, color, tfPart, st.lens, st.context_level, st.lens_level, w, h]);
    return { key, query: `axis=${axis}&index=${index}&${color}&width=${w}&height=${h}` };
  }

  function load(axis) {
    const k = wanted(axis);
    const s = panels[axis];
    if (k && s.have !== k.key && s.inflight !== k.key) s.submit(k);
  }

  /** Fetches one panel's image (the newest wish of that panel, lib/newest.js). */
  async function fetchSlice(axis, k) {
    const s = panels[axis];
    if (k.key === s.have) return;
    s.inflight = k.key;
    counters.inFlight[axis] += 1;
    counters.maxInFlight = Math.max(counters.maxInFlight, counters.inFlight[axis]);
    counters.requests += 1;
    try {
      const r = await api(`${scenePath(store.get().sceneId, "slice")}?${k.query}`);
      const bmp = await createImageBitmap(await r.blob());
      s.img?.close?.();
      s.img = bmp;
      s.have = k.key;
      s.level = r.headers.get("x-voltile-level");
      s.lensLevel = r.headers.get("x-voltile-lens-level");
      counters.loads += 1;
      draw(axis);
    } catch (e) {
      store.set({ error: e.message });
    } finally {
      counters.inFlight[axis] -= 1;
      s.inflight = null;
    }
  }

  function draw(axis) {
    const c = canvases[axis];
    const [W, H, dpr] = fitCanvas(c);
    const g = c.getContext("2d");
    g.fillStyle = "#000";
    g.fillRect(0, 0, W, H);
    const r0 = ready();
    if (!r0) return;
    const { st, info } = r0;
    const r = panelRect(axis, info);
    const L = r.L;
    const s = panels[axis];
    if (s.img) {
      g.save();
      g.setTransform(...imageTransform(AXES[axis], L, r, s.img.width, s.img.height));
      g.imageSmoothingEnabled = false;
      g.drawImage(s.img, 0, 0);
      g.restore();
    }
    const d = dimsOf(info);
    const onPanel = (f) => {
      const [X, Y] = toPanel(L, f);
      return [r.x + X * r.w, r.y + Y * r.h];
    };
    // Crosshair at the other two slice positions.
    const p = [st.slices.x, st.slices.y, st.slices.z];
    const [cx, cy] = onPanel(p.map((v, i) => (v + 0.5) / d[i]));
    g.strokeStyle = "rgba(255, 200, 0, 0.85)";
    g.lineWidth = Math.max(1, dpr);
    g.beginPath();
    g.moveTo(cx, r.y);
    g.lineTo(cx, r.y + r.h);
    g.moveTo(r.x, cy);
    g.lineTo(r.x + r.w, cy);
    g.stroke();
    // The lens footprint.
    if (st.lens) {
      const a0 = onPanel(st.lens.min.map((v, i) => v / d[i]));
      const a1 = onPanel(st.lens.max.map((v, i) => v / d[i]));
      g.strokeStyle = "rgba(80, 160, 255, 0.8)";
      g.strokeRect(Math.min(a0[0], a1[0]), Math.min(a0[1], a1[1]), Math.abs(a1[0] - a0[0]), Math.abs(a1[1] - a0[1]));
    }
    // The anatomical letters at the edges of the slice.
    if (L.labels) {
      g.font = `bold ${11 * dpr}px ui-sans-serif, sans-serif`;
      g.fillStyle = "#ffd75e";
      g.shadowColor = "#000";
      g.shadowBlur = 3 * dpr;
      const m = 3 * dpr;
      const mid = [r.x + r.w / 2, r.y + r.h / 2];
      const put = (text, x, y, align, base) => {
        g.textAlign = align;
        g.textBaseline = base;
        g.fillText(text, x, y);
      };
      put(L.labels.top, mid[0], Math.max(0, r.y) + m, "center", "top");
      put(L.labels.bottom, mid[0], Math.min(H, r.y + r.h) - m, "center", "bottom");
      put(L.labels.left, Math.max(0, r.x) + m, mid[1], "left", "middle");
      put(L.labels.right, Math.min(W, r.x + r.w) - m, mid[1], "right", "middle");
      g.shadowBlur = 0;
    }
    layouts[axis] = { ...L, rect: { x: r.x, y: r.y, w: r.w, h: r.h } };
    $("plane-" + axis).textContent = L.plane;
    c.setAttribute("aria-label", `${L.plane} slice: click to move the other slices, wheel to step`);
    const lv = s.level != null ? ` · L${s.level}${s.lensLevel != null ? "/" + s.lensLevel : ""}` : "";
    const pos = $("pos-" + axis);
    pos.textContent = `${axis} = ${p[AXES[axis]]}${lv}`;
    pos.title = "slice index (level-0 voxels) · resolution level shown (context/lens)";
  }

  /** Reloads what changed. While the 3D view is behind the scene, waits for its refined frame
   * (or 400 ms) so that slices never compete with a roam. */
  function refresh() {
    for (const axis of ORDER) draw(axis);
    const { frame, rev, view } = store.get();
    const behind = frame && (frame.rev < rev || !frame.refined) && view && view.width > 0;
    if (behind && counters.loads >= 3) {
      // The first deferral starts the clock: continuous changes (playback, drags) still update
      // the panels at least every 400 ms.
      if (!deferred) {
        deferred = true;
        clearTimeout(fallback);
        fallback = setTimeout(() => {
          if (deferred) refreshNow();
        }, 400);
      }
      return;
    }
    refreshNow();
  }

  function refreshNow() {
    deferred = false;
    clearTimeout(fallback);
    for (const axis of ORDER) load(axis);
  }

  store.subscribe(["scene"], ({ change }) => {
    // Another client's slice move (or a new dataset) wins over this page's pending ones.
    if (!(change.mine && change.cause === "set-slices")) slicePos = null;
    if (ready()) refresh();
  });
  store.subscribe(["info"], ({ info }) => {
    // The convention matters only where there is an anatomy to orient.
    $("convention-label").hidden = !rasDirections(info && info.space);
    for (const a of ORDER) {
      panels[a].img = null;
      panels[a].have = null;
    }
    if (ready()) refresh();
  });
  store.subscribe(["frame"], ({ frame: h, rev }) => {
    if (deferred && h && h.refined && h.rev >= rev) refresh();
  });

  $("slice-color").addEventListener("change", () => {
    $("wl").hidden = $("slice-color").value !== "gray";
    const st = store.get().scene;
    if ($("slice-color").value === "gray" && st && !$("wl-window").value) {
      const [lo, hi] = st.tf.domain;
      $("wl-window").value = +(hi - lo).toPrecision(6);
      $("wl-center").value = +((lo + hi) / 2).toPrecision(6);
    }
    refreshNow();
  });
  for (const id of ["wl-window", "wl-center"]) $(id).addEventListener("change", refreshNow);
  conventionSelect.addEventListener("change", () => {
    localStorage.setItem(CONVENTION_KEY, conventionSelect.value);
    refresh();
  });

  /** The level-0 voxel under a pointer in a slice panel, or null off the slice. */
  function voxelAt(axis, e) {
    const r0 = ready();
    if (!r0) return null;
    const [x, y] = devicePos(e, canvases[axis]);
    const r = panelRect(axis, r0.info);
    const X = (x - r.x) / r.w;
    const Y = (y - r.y) / r.h;
    if (X < 0 || X > 1 || Y < 0 || Y > 1) return null;
    const { L } = r;
    const d = dimsOf(r0.info);
    const p = current();
    const f = fromPanel(L, X, Y, [0, 0, 0]);
    for (const b of [L.right.axis, L.down.axis]) p[b] = Math.min(d[b] - 1, Math.floor(f[b] * d[b]));
    return p;
  }

  let dragging = null;
  for (const axis of ORDER) {
    const c = canvases[axis];
    const moveTo = (e) => {
      const p = voxelAt(axis, e);
      if (!p) return;
      sendSlices(p);
      probe.voxel(p);
    };
    c.addEventListener("pointerdown", (e) => {
      c.setPointerCapture(e.pointerId);
      dragging = axis;
      moveTo(e);
    });
    c.addEventListener("pointermove", (e) => {
      if (dragging === axis) moveTo(e);
      else if (e.pointerType === "mouse" && !store.get().probe.pinned) {
        const p = voxelAt(axis, e);
        if (p) probe.voxel(p);
      }
    });
    c.addEventListener("pointerup", () => (dragging = null));
    c.addEventListener("pointercancel", () => (dragging = null));
    c.addEventListener(
      "wheel",
      (e) => {
        // Wheel steps through this panel's own slice.
        e.preventDefault();
        const r0 = ready();
        if (!r0) return;
        const a = AXES[axis];
        const d = dimsOf(r0.info);
        const p = current();
        p[a] = Math.max(0, Math.min(d[a] - 1, p[a] + (e.deltaY < 0 ? 1 : -1)));
        sendSlices(p);
      },
      { passive: false },
    );
    new ResizeObserver(() => {
      draw(axis);
      load(axis);
    }).observe(c);
  }
  // The column is as wide as its three square panels can be in the height there is (the bars
  // above wrap in a narrow window): every panel stays on screen, from 1024×640 up.
  const column = document.querySelector(".slices");
  function fitColumn() {
    const cs = getComputedStyle(column);
    const gap = parseFloat(cs.rowGap) || 0;
    const pad = parseFloat(cs.paddingTop) + parseFloat(cs.paddingBottom);
    const tools = column.querySelector(".slice-tools").offsetHeight;
    const caption = column.querySelector("figcaption").offsetHeight;
    const side = Math.floor((column.clientHeight - pad - tools - 3 * caption - 3 * gap) / 3);
    const extra = parseFloat(cs.paddingLeft) + parseFloat(cs.paddingRight) + parseFloat(cs.borderLeftWidth);
    column.style.width = `${Math.max(120, Math.min(320, side + extra))}px`;
  }
  new ResizeObserver(fitColumn).observe(column.parentElement);
  fitColumn();
  return counters;
}
